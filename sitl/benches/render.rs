//! Renderer speed: one dark-room frame of a paper-scenario camera with the five pattern lights
//! and the drone's (moving) light, full sensor noise, on one core.
//!
//! `cargo bench -p fisheye-mocap-sitl --bench render` times, in this one run, rendering at
//! 800 x 800 (the tracking frames; target <= 8 ms so that two cameras at 30 Hz run in real
//! time), at 2400 x 2400 (the pattern frames), and, as the floor, filling an 800 x 800 frame
//! with noise from the same generator. It prints a Markdown table for BENCHMARKS.md.

#[path = "../../benches/common/timing.rs"]
mod timing;
use timing::median_secs;

use std::hint::black_box;

use fisheye_mocap::detect::Frame;
use fisheye_mocap_sitl::measure::flight_pattern_lights;
use fisheye_mocap_sitl::render::{LightInstance, Renderer};
use fisheye_mocap_sitl::scenario::Scenario;
use nalgebra::Vector3;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

fn main() {
    let sc = Scenario::load(std::path::Path::new(concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/scenarios/paper.toml"
    )))
    .expect("the paper scenario");
    let mut rng = ChaCha8Rng::seed_from_u64(7);
    let mut renderer = Renderer::new(sc.sensor, &mut rng);
    let mut lights = flight_pattern_lights(&sc);
    // The drone's light at the spiral's start, moving at 0.16 m/s during a 2 ms exposure.
    let p = Vector3::new(0.5, 0.0, 0.53);
    let half = Vector3::new(0.0, 0.16, 0.0) * 0.001;
    lights.push(LightInstance {
        start: p - half,
        end: p + half,
        radius: sc.vehicle.light_radius_m,
        flux_e_at_1m: sc.vehicle.light_flux_e_at_1m,
    });
    let spec = &sc.cameras[0];
    let mut frame = Frame::new();
    let mut rows = Vec::new();
    for side in [800u32, 2400] {
        let cam = spec.camera_at(side);
        let t = median_secs(0.05, 15, || {
            renderer.render(&cam, &lights, &mut rng, &mut frame);
            black_box(&frame);
        });
        rows.push((format!("render {side} x {side}, 6 lights, full noise"), t));
    }
    // The floor: one noise draw per pixel of an 800 x 800 frame, written to a buffer.
    let mut buf = vec![0u8; 800 * 800];
    let floor = median_secs(0.05, 15, || {
        for v in buf.iter_mut() {
            *v = rng.random::<u8>() >> 4;
        }
        black_box(&buf);
    });
    rows.push(("floor: fill 800 x 800 with random bytes".into(), floor));
    println!("| case | ms per frame | x floor |");
    println!("|---|---|---|");
    for (name, t) in &rows {
        println!("| {name} | {:.3} | {:.1} |", t * 1e3, t / floor);
    }
    let t800 = rows[0].1;
    println!(
        "\nTarget <= 8 ms at 800 x 800: {} ({:.1} frames/s on one core; two cameras at 30 Hz need 60).",
        if t800 <= 8e-3 { "met" } else { "NOT met" },
        1.0 / t800
    );
}

//! The fusion thread's own work per group: four single-light vehicles, and one vehicle with four
//! LEDs, against one light.
//!
//! `cargo bench --bench fusion` builds the fusion of `config/four-camera.toml` three times, as
//! the daemon does (`Vehicles` from the config's pipeline setup): with its one light, with the
//! four single-light vehicles of `benches/latency.rs` (`[[vehicles]]` at the corners of a
//! 0.6 m square), and with that bench's vehicle of four LEDs (paper-6dof's constellation,
//! issue 27's 1.2x latency target). Each group is four cameras' observations, the rays of the lights' pixels
//! through each camera's lens with a 0.05 px blob sigma, lights moving 2 cm back and forth as
//! in that bench. It times, in this one thread, what the daemon's fusion thread does between
//! the group's last observation and each vehicle's estimate (issue 28's latency budget is
//! spent there, `BENCHMARKS.md`), and the whole group's work, the two kinds interleaved in
//! rounds so that a drift of the machine falls on all. No sockets, no other threads: the
//! figure is the computation's, apart from the scheduling that `latency` measures.

#[path = "common/fleet.rs"]
mod bench_fleet;

use std::time::Instant;

use fisheye_mocap::config::Config;
use fisheye_mocap::fusion::associate::Observation;
use fisheye_mocap::geometry::RoomPoint;
use fisheye_mocap::pipeline::{CameraStage, Vehicles};
use nalgebra::Vector3;

const RATE_HZ: f64 = 120.0;
const GROUPS: usize = 3000;
const ROUNDS: usize = 5;
const WARM: usize = 200;

fn main() {
    let base = std::fs::read_to_string("config/four-camera.toml").expect("config/four-camera.toml");
    let cfg = Config::parse(&base, std::path::Path::new("config/four-camera.toml"))
        .expect("config/four-camera.toml must load");
    // The latency bench's four vehicles (links unused here).
    let fleet = bench_fleet::four_vehicles(&cfg, [14600, 14601, 14602, 14603]);
    let one = [(0.0, 0.0)];

    // The latency bench's vehicle with four LEDs (paper-6dof's constellation, level, heading
    // 0.3 rad): every blob's ray, the labelling, the pose and the attitude filter.
    let mut body = cfg.clone();
    body.vehicle.light_offset_frd_m = None;
    body.vehicle.lights_frd_m = Some(LEDS.to_vec());

    let mut single = Vec::new();
    let mut four = Vec::new();
    let mut leds = Vec::new();
    for _ in 0..ROUNDS {
        single.push(run(&cfg, &one, Kind::OneLight));
        four.push(run(&fleet, &bench_fleet::CORNERS, Kind::Fleet));
        leds.push(run(&body, &one, Kind::Leds));
    }
    let pool = |v: &[Figures]| Figures {
        last: v.iter().flat_map(|f| f.last.clone()).collect(),
        group: v.iter().flat_map(|f| f.group.clone()).collect(),
        estimates: v.iter().map(|f| f.estimates).sum(),
    };
    let (s, f, l) = (pool(&single), pool(&four), pool(&leds));
    println!("\nfusion per group, {ROUNDS} rounds of {GROUPS} groups each, interleaved:");
    for (name, x) in [
        ("one light", &s),
        ("four single-light vehicles", &f),
        ("one vehicle with four LEDs", &l),
    ] {
        println!(
            "  {name}: last observation -> its last estimate p50 {:.1} us, p99 {:.1} us; whole group (4 observations) mean {:.1} us, p99 {:.1} us; {} estimates",
            pct(&x.last, 0.5),
            pct(&x.last, 0.99),
            mean(&x.group),
            pct(&x.group, 0.99),
            x.estimates
        );
    }
    println!(
        "  four vehicles over one light: +{:.1} us p50, +{:.1} us p99 (last observation -> last estimate), {:.2}x the whole group's mean",
        pct(&f.last, 0.5) - pct(&s.last, 0.5),
        pct(&f.last, 0.99) - pct(&s.last, 0.99),
        mean(&f.group) / mean(&s.group)
    );
    println!(
        "  four LEDs over one light: +{:.1} us p50, +{:.1} us p99 (last observation -> estimate), {:.2}x the whole group's mean",
        pct(&l.last, 0.5) - pct(&s.last, 0.5),
        pct(&l.last, 0.99) - pct(&s.last, 0.99),
        mean(&l.group) / mean(&s.group)
    );
}

const LEDS: [[f64; 3]; 4] = [
    [0.224, 0.0, -0.032],
    [-0.112, 0.16, 0.096],
    [-0.144, -0.16, -0.064],
    [0.032, 0.048, -0.224],
];

#[derive(Clone, Copy, PartialEq)]
enum Kind {
    OneLight,
    Fleet,
    Leds,
}

struct Figures {
    /// Microseconds from pushing a group's last observation to its last estimate.
    last: Vec<f64>,
    /// Microseconds of the group's four pushes.
    group: Vec<f64>,
    estimates: usize,
}

fn pct(v: &[f64], p: f64) -> f64 {
    let mut v = v.to_vec();
    v.sort_by(|a, b| a.total_cmp(b));
    v.get(((v.len() as f64 - 1.0) * p).round() as usize)
        .copied()
        .unwrap_or(f64::NAN)
}

fn mean(v: &[f64]) -> f64 {
    v.iter().sum::<f64>() / v.len().max(1) as f64
}

fn run(cfg: &Config, lights: &[(f64, f64)], kind: Kind) -> Figures {
    let fleet = kind == Kind::Fleet;
    // Every blob's rays, as the camera stage hands a constellation's or a fleet's.
    let many = kind != Kind::OneLight;
    let setup = cfg.pipeline_setup().expect("the pipeline setup");
    let stages = CameraStage::all(&setup);
    let members = if fleet {
        cfg.fleet_members().expect("the fleet")
    } else {
        Vec::new()
    };
    let mut fusion = Vehicles::new(&setup, members).expect("the fusion");
    let cams = cfg.cameras().expect("the cameras");
    let (mut last, mut group, mut estimates) = (Vec::new(), Vec::new(), 0);
    for k in 0..GROUPS + WARM {
        // 2 cm back and forth in 0.2 s, as benches/latency.rs.
        let phase = (k % 46) as f64 / 23.0;
        let f = if phase <= 1.0 { phase } else { 2.0 - phase };
        let t_us = 1_000_000 + (k as f64 * 1e6 / RATE_HZ) as u64;
        let mut points: Vec<Vector3<f64>> = lights
            .iter()
            .map(|(x, y)| Vector3::new(x - 0.01 + 0.02 * f, y + 0.1, 1.0))
            .collect();
        if kind == Kind::Leds {
            let flu_to_frd = nalgebra::Matrix3::from_diagonal(&Vector3::new(1.0, -1.0, -1.0));
            let r = nalgebra::Rotation3::from_euler_angles(0.0, 0.0, 0.3 + 0.035 * f).matrix()
                * flu_to_frd;
            let p = points[0];
            points = LEDS.iter().map(|b| p + r * Vector3::from(*b)).collect();
        }
        let obs: Vec<Observation> = cams
            .iter()
            .zip(&stages)
            .enumerate()
            .map(|(c, (cam, stage))| {
                let rays: Vec<_> = points
                    .iter()
                    .filter_map(|p| cam.project_room(&RoomPoint(*p)))
                    .filter_map(|px| stage.ray(px, 0.05))
                    .collect();
                Observation {
                    camera: c,
                    capture_us: t_us,
                    arrival_us: t_us,
                    ray: (!many).then(|| rays.first().copied()).flatten(),
                    light_flux: vec![1000.0; if many { rays.len() } else { 0 }],
                    lights: if many { rays } else { Vec::new() },
                }
            })
            .collect();
        let n = obs.len();
        let start = Instant::now();
        let mut at_last = start;
        let mut done = start;
        for (i, o) in obs.into_iter().enumerate() {
            if i + 1 == n {
                at_last = Instant::now();
            }
            fusion.push_each(o, t_us + 200, &mut |_, _| {
                estimates += 1;
                done = Instant::now();
            });
        }
        if k >= WARM {
            last.push((done - at_last).as_secs_f64() * 1e6);
            group.push(start.elapsed().as_secs_f64() * 1e6);
        }
    }
    Figures {
        last,
        group,
        estimates,
    }
}

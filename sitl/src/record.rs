//! `fisheye-mocap-sitl record`: the offline dataset that `fisheye-mocap replay` reads.
//!
//! Takes the calibration of [`Setup`] (as the run does), then renders every camera's frames along the
//! reference trajectory and writes `DIR/index.csv` (camera, seq, timestamp_us, file),
//! `DIR/cam<N>/<seq>.png`, `DIR/truth.csv` (capture time, centre of gravity, the light (one
//! light) and the attitude `qw, qx, qy, qz`, body FRD -> room) and `DIR/daemon.toml` (the
//! config the calibration gives, stream and link on loopback). A constellation's LEDs are all
//! rendered, as the 6-DoF run renders them. A scenario with `[[more_vehicles]]` is recorded
//! with every vehicle in the frames, a truth CSV per vehicle (`truth-NAME.csv`, the names
//! `replay` gives their estimates) and a `[[vehicles]]` config (each single light found first
//! on its pad, each vehicle a link of its own).

use std::fmt::Write as _;
use std::path::{Path, PathBuf};

use anyhow::Context;
use fisheye_mocap::config::LinkConfig;
use fisheye_mocap::detect::Frame;
use fisheye_mocap::report::inputs::per_vehicle_path;
use fisheye_mocap::source::sequence::{write_index, IndexEntry};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;

use crate::daemon_config::{daemon_config, fleet_of, light_on_trajectory};
use crate::measure::body::body_to_room;
use crate::measure::{flight_pattern_lights, scene_lights_of, seen_by, Setup};
use crate::render::Renderer;
use crate::scenario::Scenario;

/// What was written.
#[derive(Debug, Clone)]
pub struct Recorded {
    pub frames: usize,
    pub dir: PathBuf,
    /// Each vehicle's name and truth CSV.
    pub truths: Vec<(String, PathBuf)>,
}

/// Records `duration` seconds (default: the whole trajectory) of the scenario into `dir`.
pub fn record(
    sc: &Scenario,
    dir: &Path,
    duration: Option<f64>,
    lenses: &[fisheye_mocap::camera::Lens],
    setup: &Setup,
) -> anyhow::Result<Recorded> {
    std::fs::create_dir_all(dir).with_context(|| format!("{}: cannot create", dir.display()))?;
    let mut rng = ChaCha8Rng::seed_from_u64(sc.seed ^ 0x0000_7ec0);
    let mut renderer = Renderer::new(sc.sensor, &mut rng);
    let cams: Vec<_> = sc.tracking_cameras();
    let pattern = flight_pattern_lights(sc);
    let vehicles = sc.flown_vehicles();
    let fleet = vehicles.len() > 1;
    let one = daemon_config(sc, lenses, &setup.calibrated.ours, &setup.statics, 14550);
    let mut cfg = if fleet {
        // Each vehicle its own link (an autopilot each: 14550, 14560, ...), found first on its pad.
        let link = one.link.clone();
        fleet_of(one, &vehicles, |k, v| {
            Ok((
                Some(light_on_trajectory(v, 0.0)),
                LinkConfig {
                    address: format!("udpout:127.0.0.1:{}", 14550 + 10 * k),
                    ..link.clone()
                },
            ))
        })?
    } else {
        one
    };
    cfg.stream.ack = false;
    cfg.stream.listen = "127.0.0.1:5600".into();
    std::fs::write(dir.join("daemon.toml"), toml::to_string(&cfg)?).context("daemon.toml")?;

    let rate = sc.cameras[0].rate_hz;
    let exposure = sc.cameras[0].exposure_ms * 1e-3;
    let duration = sc.trajectory.flown(duration);
    let n = (duration * rate).floor() as usize;
    let mut index = Vec::new();
    // A truth CSV per vehicle: `truth.csv`, or with several `truth-NAME.csv`.
    let mut truths: Vec<(PathBuf, String)> = vehicles
        .iter()
        .map(|v| {
            let path = if fleet {
                per_vehicle_path(&dir.join("truth.csv"), &v.name)
            } else {
                dir.join("truth.csv")
            };
            let header = if v.lights_frd_m.is_some() {
                "timestamp_us,x_m,y_m,z_m,qw,qx,qy,qz\n"
            } else {
                "timestamp_us,x_m,y_m,z_m,light_x_m,light_y_m,light_z_m,qw,qx,qy,qz\n"
            };
            (path, header.to_owned())
        })
        .collect();
    let mut frame = Frame::new();
    for (i, _) in cams.iter().enumerate() {
        std::fs::create_dir_all(dir.join(format!("cam{i}")))?;
    }
    for k in 0..n {
        let t = k as f64 / rate;
        let t_us = (t * 1e6).round() as u64;
        let mut drone = Vec::new();
        for (v, (_, truth)) in vehicles.iter().zip(truths.iter_mut()) {
            let st = v.trajectory.state(t);
            let (s0, s1) = (
                v.trajectory.state(t - exposure / 2.0),
                v.trajectory.state(t + exposure / 2.0),
            );
            drone.extend(
                v.leds_flu
                    .iter()
                    .map(|b| (s0.pos + s0.att * b, s1.pos + s1.att * b)),
            );
            let _ = write!(
                truth,
                "{t_us},{:.6},{:.6},{:.6}",
                st.pos.x, st.pos.y, st.pos.z
            );
            if v.lights_frd_m.is_none() {
                let lp = st.pos + st.att * v.light_flu;
                let _ = write!(truth, ",{:.6},{:.6},{:.6}", lp.x, lp.y, lp.z);
            }
            let q = nalgebra::UnitQuaternion::from_rotation_matrix(&body_to_room(&st));
            let _ = writeln!(truth, ",{:.9},{:.9},{:.9},{:.9}", q.w, q.i, q.j, q.k);
        }
        let lights = scene_lights_of(sc, &pattern, &drone);
        for (i, cam) in cams.iter().enumerate() {
            renderer.render(cam, seen_by(sc, i, t, &lights), &mut rng, &mut frame);
            let file = dir.join(format!("cam{i}/{k:06}.png"));
            fisheye_mocap::source::save_frame(&file, &frame)?;
            index.push(IndexEntry {
                camera: i as u32,
                seq: k as u64,
                timestamp_us: t_us,
                file,
            });
        }
    }
    write_index(dir, &index)?;
    for (path, text) in &truths {
        std::fs::write(path, text).with_context(|| format!("{}", path.display()))?;
    }
    Ok(Recorded {
        frames: index.len(),
        dir: dir.to_owned(),
        truths: vehicles
            .iter()
            .zip(truths)
            .map(|(v, (path, _))| (v.name.clone(), path))
            .collect(),
    })
}

//! The open-loop measurement of several vehicles in one room (`[[more_vehicles]]`: single
//! lights in `sitl/scenarios/pads.toml`, LED constellations in `crossing.toml`; issue 28):
//! every vehicle's light or LEDs rendered in every camera, the
//! daemon's pipeline with every blob reported and shared out among the vehicles
//! (`pipeline::Fleet`), and each vehicle's estimates against its own truth and the others':
//! identity swaps (an estimate nearer another vehicle's light, or centre of gravity, than its
//! own), the frames each was withheld in a camera and how far the nearest other vehicle was
//! then in that camera's image, with a constellation the attitude's error too, and each
//! vehicle's accuracy against the same vehicle flown alone (only its lights rendered, the
//! one-vehicle pipeline as it ships).

use std::fmt::Write as _;
use std::time::Instant;

use anyhow::Context;
use fisheye_mocap::camera::{Camera, Lens};
use fisheye_mocap::detect::Frame;
use fisheye_mocap::fusion::{Constellation, OutgoingEstimate};
use fisheye_mocap::geometry::math::wrap_angle;
use fisheye_mocap::geometry::RoomPoint;
use fisheye_mocap::geometry::RoomToNed;
use fisheye_mocap::pipeline::{CameraStage, Fleet, FleetMember, Fuser};
use fisheye_mocap::report::metrics::ErrorTable;
use nalgebra::Vector3;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use serde::Serialize;

use super::{flight_pattern_lights, scene_lights_of, seen_by, RunOptions, Setup};
use crate::daemon_config::daemon_config;
use crate::render::Renderer;
use crate::scenario::{FlownVehicle, Scenario};
use crate::trajectory::State;

pub use crate::daemon_config::PAD_SIGMA_M;

/// One vehicle's figures.
#[derive(Debug, Clone, Serialize)]
pub struct VehicleResult {
    pub name: String,
    /// Its light's estimates (the filter's, as the link would send them) against its light.
    pub together: ErrorTable,
    /// Frames with no estimate of it.
    pub missing: usize,
    /// Estimates nearer another vehicle's light than its own.
    pub swaps: usize,
    /// Camera frames in which it was withheld, and frames in which it got no estimate while
    /// withheld in some camera.
    pub withheld_camera_frames: u64,
    pub withheld_frames: usize,
    /// Over the camera frames it was withheld in: the largest distance in that camera's image
    /// between its light and the nearest other vehicle's, pixels.
    pub withheld_max_separation_px: f64,
    /// The nearest another vehicle's light came, metres (3D), over the flight.
    pub closest_m: f64,
    /// Times its identity was lost (its light lost while another was within its gate), and
    /// given back on its pad; its estimates withheld meanwhile.
    pub identity_losses: u64,
    pub reseated: u64,
    pub identity_withheld: u64,
    /// The same vehicle flown alone, one-vehicle pipeline.
    pub alone: ErrorTable,
    pub alone_missing: usize,
    /// With a constellation: the attitude's roll, pitch and yaw error RMS (NED), degrees,
    /// together and alone.
    pub attitude_rms_deg: Option<[f64; 3]>,
    pub alone_attitude_rms_deg: Option<[f64; 3]>,
}

/// Roll, pitch and yaw errors (NED, radians) of the estimates' attitudes.
#[derive(Default)]
struct AttitudeErrors(Vec<Vector3<f64>>);

impl AttitudeErrors {
    fn add(&mut self, e: &OutgoingEstimate, v: &FlownVehicle, t: f64) {
        let Some(a) = &e.attitude else { return };
        let ned = RoomToNed::new(0.0);
        let truth = super::body::body_to_room(&v.trajectory.state(t));
        let d =
            super::body::euler_ned(&ned, &a.body_to_room) - super::body::euler_ned(&ned, &truth);
        self.0.push(d.map(wrap_angle));
    }

    fn rms_deg(&self) -> Option<[f64; 3]> {
        if self.0.is_empty() {
            return None;
        }
        let n = self.0.len() as f64;
        let r = |k: usize| (self.0.iter().map(|e| e[k] * e[k]).sum::<f64>() / n).sqrt();
        Some([r(0).to_degrees(), r(1).to_degrees(), r(2).to_degrees()])
    }
}

/// Everything the run measured.
#[derive(Debug, Clone, Serialize)]
pub struct FleetRunSummary {
    pub scenario: String,
    pub notes: Vec<String>,
    pub flight_s: f64,
    pub frames: usize,
    pub vehicles: Vec<VehicleResult>,
    pub wall_s: f64,
}

/// Whether the link would send `e`: its largest position sigma within `max_sigma_m`.
fn sendable(e: &fisheye_mocap::fusion::OutgoingEstimate, max_sigma: f64) -> bool {
    let sigma = e
        .covariance
        .symmetric_eigen()
        .eigenvalues
        .max()
        .max(0.0)
        .sqrt();
    sigma <= max_sigma
}

/// The point vehicle `v` is tracked by at `t` (its light, or its centre of gravity), room
/// frame.
fn light_at(v: &FlownVehicle, t: f64) -> Vector3<f64> {
    let s: State = v.trajectory.state(t);
    s.pos + s.att * v.light_flu
}

/// Every light vehicle `v` carries at `t`, room frame.
fn leds_at(v: &FlownVehicle, t: f64) -> Vec<Vector3<f64>> {
    let s: State = v.trajectory.state(t);
    v.leds_flu.iter().map(|b| s.pos + s.att * b).collect()
}

/// Vehicle `v`'s constellation, if it carries one.
fn constellation_of(v: &FlownVehicle) -> anyhow::Result<Option<Constellation>> {
    v.lights_frd_m
        .as_ref()
        .map(|l| Constellation::new(l).with_context(|| format!("vehicle {}: lights_frd_m", v.name)))
        .transpose()
}

/// Renders every frame with the lights of `vehicles` (indices into `all`) and hands each camera
/// frame to `each(frame index, camera index, frame)`.
struct Flight<'a> {
    sc: &'a Scenario,
    all: &'a [FlownVehicle],
    cams: Vec<Camera>,
    n_frames: usize,
    rate: f64,
    exposure: f64,
}

impl Flight<'_> {
    fn fly(&self, vehicles: &[usize], seed: u64, mut each: impl FnMut(usize, usize, &Frame)) {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let mut renderer = Renderer::new(self.sc.sensor, &mut rng);
        let fixed = flight_pattern_lights(self.sc);
        let mut frame = Frame::new();
        for k in 0..self.n_frames {
            let t = k as f64 / self.rate;
            let drone: Vec<(Vector3<f64>, Vector3<f64>)> = vehicles
                .iter()
                .flat_map(|&i| {
                    let v = &self.all[i];
                    let a = leds_at(v, t - self.exposure / 2.0);
                    let b = leds_at(v, t + self.exposure / 2.0);
                    a.into_iter().zip(b)
                })
                .collect();
            let lights = scene_lights_of(self.sc, &fixed, &drone);
            for (ci, cam) in self.cams.iter().enumerate() {
                renderer.render(cam, seen_by(self.sc, ci, t, &lights), &mut rng, &mut frame);
                frame.seq = k as u64;
                frame.timestamp_us = (t * 1e6).round() as u64;
                each(k, ci, &frame);
            }
        }
    }
}

/// Runs the scenario's vehicles open loop, together and each alone, and writes the run
/// directory (`summary.md`, `summary.json`, `fleet.csv`, `daemon.toml`).
pub fn run(
    sc: &Scenario,
    opts: &RunOptions,
    lenses: &[Lens],
    setup: &Setup,
    intrinsics_note: &str,
) -> anyhow::Result<FleetRunSummary> {
    let wall = Instant::now();
    let all = sc.flown_vehicles();
    anyhow::ensure!(
        all.len() >= 2,
        "scenario {}: fewer than two vehicles",
        sc.name
    );
    std::fs::create_dir_all(&opts.out)
        .with_context(|| format!("{}: cannot create", opts.out.display()))?;
    let cfg = daemon_config(sc, lenses, &setup.calibrated.ours, &setup.statics, 14550);
    let one = cfg
        .pipeline_setup()
        .context("the daemon config of the calibrated poses")?;
    let mut every = one.clone();
    every.every_blob = true;
    let rate = sc.cameras[0].rate_hz;
    let duration = sc.trajectory.flown(opts.duration);
    let flight = Flight {
        sc,
        all: &all,
        cams: sc.tracking_cameras(),
        n_frames: (duration * rate).floor() as usize,
        rate,
        exposure: sc.cameras[0].exposure_ms * 1e-3,
    };
    let n = all.len();
    let members: Vec<FleetMember> = all
        .iter()
        .map(|v| {
            Ok(FleetMember {
                name: v.name.clone(),
                start_m: light_at(v, 0.0),
                start_sigma_m: PAD_SIGMA_M,
                constellation: constellation_of(v)?,
            })
        })
        .collect::<anyhow::Result<_>>()?;
    let mut fleet = Fleet::new(&every, &members)?;
    let max_sigma = cfg.link.max_sigma_m;
    let mut stages = CameraStage::all(&every);
    // Per vehicle: its errors, frames without an estimate, swaps, withheld figures.
    let mut errors: Vec<Vec<Vector3<f64>>> = vec![Vec::new(); n];
    let mut got = vec![false; n];
    let mut withheld_in_frame = vec![false; n];
    let mut missing = vec![0usize; n];
    let mut swaps = vec![0usize; n];
    let mut withheld_frames = vec![0usize; n];
    let mut withheld_sep = vec![0.0f64; n];
    let mut closest = vec![f64::INFINITY; n];
    let mut attitude: Vec<AttitudeErrors> = (0..n).map(|_| AttitudeErrors::default()).collect();
    let mut csv = String::from(
        "t_s,vehicle,x_m,y_m,z_m,true_x_m,true_y_m,true_z_m,error_m,nearest_other_m\n",
    );
    let mut progress =
        crate::progress::Progress::new("open loop (several vehicles)", duration, opts.progress);
    let cams = flight.cams.clone();
    let ids: Vec<usize> = (0..n).collect();
    flight.fly(&ids, sc.seed, |k, ci, frame| {
        let t = k as f64 / rate;
        let t_us = frame.timestamp_us;
        let truth: Vec<Vector3<f64>> = all.iter().map(|v| light_at(v, t)).collect();
        if ci == 0 {
            got.iter_mut().for_each(|g| *g = false);
            withheld_in_frame.iter_mut().for_each(|w| *w = false);
        }
        let o = stages[ci].process(frame, t_us);
        let out = fleet.push(o, t_us);
        // Each ray withheld: how far was the nearest other light in that camera's image?
        for (capture_us, i, c) in fleet.take_withheld() {
            let tw = capture_us as f64 * 1e-6;
            let at: Vec<Vector3<f64>> = all.iter().map(|v| light_at(v, tw)).collect();
            let px = |p: &Vector3<f64>| cams[c].project_room(&RoomPoint(*p));
            if capture_us == t_us {
                withheld_in_frame[i] = true;
            }
            let sep = (0..n)
                .filter(|j| *j != i)
                .filter_map(|j| Some((px(&at[i])?, px(&at[j])?)))
                .map(|(a, b)| a.distance(&b))
                .fold(f64::INFINITY, f64::min);
            if sep.is_finite() {
                withheld_sep[i] = withheld_sep[i].max(sep);
            }
        }
        for (i, e) in out {
            // What the link would send: not an estimate more uncertain than max_sigma_m.
            if e.estimate.capture_us != t_us || !sendable(&e.estimate, max_sigma) {
                continue;
            }
            got[i] = true;
            let p = e.estimate.position.0;
            let err = p - truth[i];
            let nearest_other = (0..n)
                .filter(|j| *j != i)
                .map(|j| (p - truth[j]).norm())
                .fold(f64::INFINITY, f64::min);
            if nearest_other < err.norm() {
                swaps[i] += 1;
            }
            errors[i].push(err);
            attitude[i].add(&e.estimate, &all[i], t);
            let _ = writeln!(
                csv,
                "{t:.6},{},{:.6},{:.6},{:.6},{:.6},{:.6},{:.6},{:.6},{:.6}",
                all[i].name,
                p.x,
                p.y,
                p.z,
                truth[i].x,
                truth[i].y,
                truth[i].z,
                err.norm(),
                nearest_other
            );
        }
        if ci + 1 == cams.len() {
            for i in 0..n {
                for j in 0..n {
                    if i != j {
                        closest[i] = closest[i].min((truth[i] - truth[j]).norm());
                    }
                }
                if !got[i] {
                    missing[i] += 1;
                    if withheld_in_frame[i] {
                        withheld_frames[i] += 1;
                    }
                }
            }
            if k % 15 == 0 {
                progress.update(t, "frames", k as f64);
            }
        }
    });
    progress.finish();
    // Each vehicle alone: only its lights, the one-vehicle pipeline.
    let mut vehicles = Vec::with_capacity(n);
    for i in 0..n {
        let own = fisheye_mocap::pipeline::PipelineSetup {
            constellation: constellation_of(&all[i])?,
            ..one.clone()
        };
        let mut stages = CameraStage::all(&own);
        let mut fuser = Fuser::new(&own);
        let mut alone = Vec::new();
        let mut alone_attitude = AttitudeErrors::default();
        let mut alone_got = vec![false; flight.n_frames];
        flight.fly(&[i], sc.seed ^ (i as u64 + 1), |k, ci, frame| {
            let t_us = frame.timestamp_us;
            let o = stages[ci].process(frame, t_us);
            for e in fuser.push(o, t_us) {
                if e.estimate.capture_us == t_us && sendable(&e.estimate, max_sigma) {
                    let t = k as f64 / rate;
                    alone_got[k] = true;
                    alone.push(e.estimate.position.0 - light_at(&all[i], t));
                    alone_attitude.add(&e.estimate, &all[i], t);
                }
            }
        });
        let stats = fleet.stats(i).cloned().unwrap_or_default();
        vehicles.push(VehicleResult {
            name: all[i].name.clone(),
            together: ErrorTable::of(&errors[i]),
            missing: missing[i],
            swaps: swaps[i],
            withheld_camera_frames: stats.withheld,
            withheld_frames: withheld_frames[i],
            withheld_max_separation_px: withheld_sep[i],
            closest_m: closest[i],
            identity_losses: stats.identity_losses,
            reseated: stats.reseated,
            identity_withheld: stats.identity_withheld,
            alone: ErrorTable::of(&alone),
            alone_missing: alone_got.iter().filter(|g| !**g).count(),
            attitude_rms_deg: attitude[i].rms_deg(),
            alone_attitude_rms_deg: alone_attitude.rms_deg(),
        });
    }
    let summary = FleetRunSummary {
        scenario: sc.name.clone(),
        notes: vec![
            intrinsics_note.to_string(),
            format!("Open loop: every vehicle follows its reference trajectory exactly and its light is rendered in every camera; the daemon's pipeline reports every blob of each frame and shares them out among the vehicles (pipeline::Fleet, each found first within {PAD_SIGMA_M} m of its pad); \"alone\" renders one vehicle's light or LEDs only and runs the one-vehicle pipeline as it ships."),
        ],
        flight_s: duration,
        frames: flight.n_frames,
        vehicles,
        wall_s: wall.elapsed().as_secs_f64(),
    };
    let w = |name: &str, text: &str| -> anyhow::Result<()> {
        let p = opts.out.join(name);
        std::fs::write(&p, text).with_context(|| format!("{}: cannot write", p.display()))
    };
    w("fleet.csv", &csv)?;
    w("summary.json", &serde_json::to_string_pretty(&summary)?)?;
    w("summary.md", &markdown(&summary))?;
    w("daemon.toml", &toml::to_string(&cfg)?)?;
    Ok(summary)
}

/// The summary as Markdown.
pub fn markdown(s: &FleetRunSummary) -> String {
    let mut m = String::new();
    for n in &s.notes {
        let _ = writeln!(m, "> {n}");
    }
    let _ = writeln!(
        m,
        "\n# Scenario `{}`: {} vehicles, {} frames over {:.2} s\n",
        s.scenario,
        s.vehicles.len(),
        s.frames,
        s.flight_s
    );
    let _ = writeln!(m, "| vehicle | estimates | position RMS together mm | alone mm | together / alone | identity swaps | withheld camera frames | frames withheld with no estimate | nearest other light when withheld, px (largest) | closest approach m | identity lost / back on its pad | no estimate together / alone |");
    let _ = writeln!(m, "|---|---|---|---|---|---|---|---|---|---|---|---|");
    for v in &s.vehicles {
        let (a, b) = (v.together.total.rms * 1e3, v.alone.total.rms * 1e3);
        let _ = writeln!(
            m,
            "| {} | {} | {:.3} | {:.3} | {:.2}x | {} | {} | {} | {:.2} | {:.3} | {} / {} | {} / {} |",
            v.name,
            v.together.n,
            a,
            b,
            a / b,
            v.swaps,
            v.withheld_camera_frames,
            v.withheld_frames,
            v.withheld_max_separation_px,
            v.closest_m,
            v.identity_losses,
            v.reseated,
            v.missing,
            v.alone_missing
        );
    }
    if s.vehicles.iter().any(|v| v.attitude_rms_deg.is_some()) {
        let _ = writeln!(m, "\n| vehicle (constellation) | roll / pitch / yaw RMS together, deg | alone, deg |\n|---|---|---|");
        let f = |a: Option<[f64; 3]>| {
            a.map_or("-".to_string(), |a| {
                format!("{:.3} / {:.3} / {:.3}", a[0], a[1], a[2])
            })
        };
        for v in s.vehicles.iter().filter(|v| v.attitude_rms_deg.is_some()) {
            let _ = writeln!(
                m,
                "| {} | {} | {} |",
                v.name,
                f(v.attitude_rms_deg),
                f(v.alone_attitude_rms_deg)
            );
        }
    }
    let _ = writeln!(m, "\nWall clock {:.1} s.", s.wall_s);
    m
}

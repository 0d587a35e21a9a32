//! The closed loop with several vehicles, single lights or LED constellations (issue 28): each vehicle of the
//! scenario (`[vehicle]` and `[[more_vehicles]]`) flies its own trajectory on its own built-in
//! autopilot, whose only position source is the daemon's VISION_POSITION_ESTIMATE on that
//! autopilot's own MAVLink port; the daemon runs the scenario as `[[vehicles]]` (a link per
//! vehicle, each camera's blobs shared out among them, `pipeline::Fleet`), each looked for
//! first on its take-off pad.
//!
//! Lockstep as [`crate::closed_loop`]: physics at 600 Hz; at each camera frame every camera
//! renders every vehicle's lights, the harness streams the frames, waits for their
//! acknowledgements and then for each vehicle's estimate of that capture time (or the timeout
//! when one has none, e.g. while two lights are too close to tell apart and both are
//! withheld). A heading from a compass (the true heading with noise), as with one light.
//! An estimate counts as an identity swap when it lies nearer another vehicle's true centre
//! of gravity than its own.

use std::fmt::Write as _;
use std::time::{Duration, Instant};

use anyhow::Context;
use fisheye_mocap::camera::Lens;
use fisheye_mocap::config::LinkConfig;
use fisheye_mocap::detect::Frame;
use fisheye_mocap::geometry::RoomToNed;
use fisheye_mocap::report::metrics::ErrorTable;
use nalgebra::Vector3;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, StandardNormal};
use serde::Serialize;

use crate::autopilot::ahrs::Ahrs;
use crate::autopilot::control::Controller;
use crate::autopilot::endpoint::{Endpoint, Vision};
use crate::autopilot::estimator::Estimator;
use crate::closed_loop::{
    connect_stream, read_ack, send_frame, start_daemon, vision_columns, ESTIMATE_TIMEOUT,
    HEADING_NOISE, PHYSICS_HZ,
};
use crate::daemon_config::{daemon_config, fleet_of, light_on_trajectory};
use crate::measure::{flight_pattern_lights, scene_lights_of, seen_by, Setup};
use crate::render::Renderer;
use crate::scenario::{FlownVehicle, Scenario};
use crate::vehicle::{imu_sample, ImuParams, Quad, QuadParams};

/// One vehicle's closed loop.
#[derive(Debug, Clone, Serialize)]
pub struct FleetVehicleSummary {
    pub name: String,
    pub estimates_received: u64,
    /// Frames (after the first second) whose estimate arrived.
    pub frames_with_estimate: usize,
    pub tracking: ErrorTable,
    pub autopilot_estimate: ErrorTable,
    pub daemon_estimate: ErrorTable,
    /// The daemon's worst estimate against the truth, metres.
    pub daemon_estimate_max_m: f64,
    /// Estimates nearer another vehicle's true centre of gravity than this one's.
    pub identity_swaps: usize,
    pub failsafe_s: f64,
    /// Every interval of frames without its estimate (after the first second): start and end
    /// (the first frame with one again), seconds, and the nearest other vehicle's light over
    /// it, metres.
    pub withheld: Vec<Withheld>,
}

/// Frames without a vehicle's estimate.
#[derive(Debug, Clone, Copy, Serialize)]
pub struct Withheld {
    pub start_s: f64,
    pub end_s: f64,
    pub nearest_other_m: f64,
}

#[derive(Debug, Clone, Serialize)]
pub struct FleetClosedLoopSummary {
    pub flight_s: f64,
    pub frames: u64,
    /// Frames after the first second.
    pub judged_frames: usize,
    pub vehicles: Vec<FleetVehicleSummary>,
    pub wall_s: f64,
    pub real_time_factor: f64,
}

/// One vehicle in the air: its simulated quadrotor and built-in autopilot.
struct Flyer {
    v: FlownVehicle,
    quad: Quad,
    ahrs: Ahrs,
    est: Estimator,
    ctl: Controller,
    endpoint: Endpoint,
    vision_now: Option<Vision>,
    received: u64,
    failsafe_steps: u64,
    track_err: Vec<Vector3<f64>>,
    est_err: Vec<Vector3<f64>>,
    vis_err: Vec<Vector3<f64>>,
    swaps: usize,
    withheld: Vec<Withheld>,
    /// The open interval without an estimate, if any.
    gap: Option<Withheld>,
    csv: String,
}

impl Flyer {
    fn new(v: FlownVehicle, room: RoomToNed) -> anyhow::Result<Self> {
        let start = v.trajectory.state(0.0);
        let quad = Quad::hovering(QuadParams::default(), start.pos, v.trajectory.yaw(0.0));
        let est = Estimator::new(start.pos, 0);
        Ok(Self {
            ahrs: Ahrs::new(quad.s.att),
            est,
            quad,
            v,
            ctl: Controller::default(),
            endpoint: Endpoint::bind(room).context("autopilot UDP socket")?,
            vision_now: None,
            received: 0,
            failsafe_steps: 0,
            track_err: Vec::new(),
            est_err: Vec::new(),
            vis_err: Vec::new(),
            swaps: 0,
            withheld: Vec::new(),
            gap: None,
            csv: String::from("capture_us,x_m,y_m,z_m,cxx,cxy,cxz,cyy,cyz,czz,reset_counter,true_x,true_y,true_z,nearest_other_m\n"),
        })
    }

    /// Fuses what its endpoint received; `truths`: every vehicle's true centre of gravity at
    /// the frame times still in flight (capture time, positions), for the swap count.
    fn poll(&mut self, t_us: u64, me: usize, truths: &[(u64, Vec<Vector3<f64>>)]) {
        for v in self.endpoint.poll(t_us) {
            self.received += 1;
            if v.usec == t_us {
                self.vision_now = Some(v);
            }
            if let Some((_, at)) = truths.iter().find(|(t, _)| *t == v.usec) {
                let own = (v.pos_room - at[me]).norm();
                let other = at
                    .iter()
                    .enumerate()
                    .filter(|(j, _)| *j != me)
                    .map(|(_, p)| (v.pos_room - p).norm())
                    .fold(f64::INFINITY, f64::min);
                if other < own {
                    self.swaps += 1;
                }
                let _ = writeln!(
                    self.csv,
                    "{},{:.6},{:.6},{:.6},{:.6}",
                    vision_columns(&v),
                    at[me].x,
                    at[me].y,
                    at[me].z,
                    other
                );
            }
            self.est.fuse_position(v.usec, &v.pos_room, &v.cov_room);
        }
    }
}

/// The scenario's vehicles as the daemon's `[[vehicles]]`, each linked to its autopilot's
/// port and looked for first on its pad.
fn fleet_config(
    sc: &Scenario,
    lenses: &[Lens],
    setup: &Setup,
    flyers: &[Flyer],
) -> anyhow::Result<fisheye_mocap::config::Config> {
    let port0 = flyers[0].endpoint.port()?;
    let cfg = daemon_config(sc, lenses, &setup.calibrated.ours, &setup.statics, port0);
    let link = cfg.link.clone();
    let vehicles: Vec<FlownVehicle> = flyers.iter().map(|f| f.v.clone()).collect();
    fleet_of(cfg, &vehicles, |k, v| {
        Ok((
            Some(light_on_trajectory(v, 0.0)),
            LinkConfig {
                address: format!("udpout:127.0.0.1:{}", flyers[k].endpoint.port()?),
                ..link.clone()
            },
        ))
    })
}

/// Flies every vehicle of the scenario in closed loop, together; with `vrpn` (a loopback
/// address) the daemon also serves VRPN there, a tracker per vehicle, for a lab's own tools to
/// watch the simulated fleet.
#[allow(clippy::too_many_arguments)]
pub fn run(
    sc: &Scenario,
    duration: Option<f64>,
    out: &std::path::Path,
    progress: bool,
    lenses: &[Lens],
    setup: &Setup,
    vrpn: Option<&str>,
) -> anyhow::Result<FleetClosedLoopSummary> {
    let wall = Instant::now();
    std::fs::create_dir_all(out).with_context(|| format!("{}: cannot create", out.display()))?;
    let mut rng = ChaCha8Rng::seed_from_u64(sc.seed ^ 0x5eed_f1ee);
    let mut renderer = Renderer::new(sc.sensor, &mut rng);
    let track_cams: Vec<_> = sc.tracking_cameras();
    let pattern_lights = flight_pattern_lights(sc);
    let room = RoomToNed::new(0.0);
    let mut flyers = sc
        .flown_vehicles()
        .into_iter()
        .map(|v| Flyer::new(v, room))
        .collect::<anyhow::Result<Vec<_>>>()?;
    anyhow::ensure!(
        flyers.len() >= 2,
        "scenario {}: fewer than two vehicles",
        sc.name
    );
    let mut cfg = fleet_config(sc, lenses, setup, &flyers)?;
    std::fs::write(out.join("daemon.toml"), toml::to_string(&cfg)?).context("daemon.toml")?;
    cfg.vrpn = vrpn.map(|listen| fisheye_mocap::vrpn::VrpnSettings {
        listen: listen.to_owned(),
        allow_remote: false,
    });
    // Each vehicle's estimates as the daemon made them: estimates-NAME.csv.
    let (rt, daemon) = start_daemon(&cfg, &out.join("estimates.csv"))?;
    let address = daemon
        .listening
        .tcp()
        .context("the SITL streams frames over TCP")?;
    let mut sock = connect_stream(address)?;

    let flight_s = sc.trajectory.flown(duration);
    let rate = sc.cameras[0].rate_hz;
    let steps_per_frame = ((PHYSICS_HZ as f64 / rate).round() as u64).max(1);
    let dt = 1.0 / PHYSICS_HZ as f64;
    let exposure = sc.cameras[0].exposure_ms * 1e-3;
    let imu = ImuParams::default();
    let mut frame = Frame::new();
    let mut wire = Vec::new();
    let n_steps = (flight_s * PHYSICS_HZ as f64).round() as u64;
    let mut truths: std::collections::VecDeque<(u64, Vec<Vector3<f64>>)> =
        std::collections::VecDeque::with_capacity(64);
    let (mut frames, mut judged) = (0u64, 0usize);
    let mut progress =
        crate::progress::Progress::new("closed loop (several vehicles)", flight_s, progress);
    for k in 0..n_steps {
        let t_us = k * 1_000_000 / PHYSICS_HZ;
        let t = t_us as f64 * 1e-6;
        let mut imus = Vec::with_capacity(flyers.len());
        for f in &mut flyers {
            let s = imu_sample(&f.quad, &imu, &mut rng);
            let (_, _, true_yaw) = f.quad.s.att.euler_angles();
            let noise: f64 = StandardNormal.sample(&mut rng);
            f.ahrs.update(
                &s.gyro,
                &s.accel,
                &f.est.velocity(),
                true_yaw + HEADING_NOISE * noise,
                dt,
            );
            f.est
                .predict(t_us, &s.accel, &f.ahrs.q.to_rotation_matrix());
            f.vision_now = None;
            imus.push(s);
        }
        if k % steps_per_frame == 0 {
            let drone: Vec<(Vector3<f64>, Vector3<f64>)> = flyers
                .iter()
                .flat_map(|f| {
                    f.v.leds_flu.iter().map(|b| {
                        let light = f.quad.s.pos + f.quad.s.att * b;
                        let v = f.quad.s.vel + f.quad.s.att * f.quad.s.rates.cross(b);
                        let half = v * (exposure / 2.0);
                        (light - half, light + half)
                    })
                })
                .collect();
            let lights = scene_lights_of(sc, &pattern_lights, &drone);
            for (i, cam) in track_cams.iter().enumerate() {
                renderer.render(cam, seen_by(sc, i, t, &lights), &mut rng, &mut frame);
                frame.seq = frames;
                frame.timestamp_us = t_us;
                send_frame(&mut sock, i as u32, &frame, &mut wire)
                    .context("sending a frame to the daemon")?;
            }
            for _ in &track_cams {
                read_ack(&mut sock).context("waiting for the daemon's acknowledgement")?;
            }
            if truths.len() == 64 {
                truths.pop_front();
            }
            truths.push_back((t_us, flyers.iter().map(|f| f.quad.s.pos).collect()));
            let truths = truths.make_contiguous();
            frames += 1;
            // Wait for every vehicle's estimate of this capture time (or the timeout).
            let w = Instant::now();
            while w.elapsed() < ESTIMATE_TIMEOUT {
                for (me, f) in flyers.iter_mut().enumerate() {
                    f.poll(t_us, me, truths);
                }
                if flyers.iter().all(|f| f.vision_now.is_some()) {
                    break;
                }
                std::thread::sleep(Duration::from_micros(200));
            }
        } else {
            let truths = truths.make_contiguous();
            for (me, f) in flyers.iter_mut().enumerate() {
                f.poll(t_us, me, truths);
            }
        }
        let lights_now: Vec<Vector3<f64>> = flyers
            .iter()
            .map(|f| f.quad.s.pos + f.quad.s.att * f.v.light_flu)
            .collect();
        for (me, (f, s)) in flyers.iter_mut().zip(&imus).enumerate() {
            if k % 12 == 0 {
                f.endpoint
                    .send_attitude(&f.ahrs.q, &(s.gyro - f.ahrs.gyro_bias), t_us);
            }
            if k % PHYSICS_HZ == 0 {
                f.endpoint.send_heartbeat();
            }
            let age = match f.est.last_vision_us {
                Some(tv) => t_us.saturating_sub(tv),
                None if t < 1.0 => 0,
                None => t_us,
            };
            let reference = f.v.trajectory.state(t);
            let cmd = f.ctl.update(
                &f.quad,
                &reference,
                f.v.trajectory.yaw(t),
                &f.est.position(),
                &f.est.velocity(),
                &f.ahrs.q,
                &(s.gyro - f.ahrs.gyro_bias),
                age,
                dt,
            );
            f.failsafe_steps += u64::from(f.ctl.failsafe);
            if k % steps_per_frame == 0 && t >= 1.0 {
                let p = f.quad.s.pos;
                f.track_err.push(p - reference.pos);
                f.est_err.push(f.est.position() - p);
                if let Some(v) = &f.vision_now {
                    f.vis_err.push(v.pos_room - p);
                }
                let nearest = lights_now
                    .iter()
                    .enumerate()
                    .filter(|(j, _)| *j != me)
                    .map(|(_, l)| (l - lights_now[me]).norm())
                    .fold(f64::INFINITY, f64::min);
                match (f.vision_now.is_some(), f.gap.as_mut()) {
                    (false, Some(g)) => g.nearest_other_m = g.nearest_other_m.min(nearest),
                    (false, None) => {
                        f.gap = Some(Withheld {
                            start_s: t,
                            end_s: t,
                            nearest_other_m: nearest,
                        })
                    }
                    (true, Some(_)) => {
                        if let Some(mut g) = f.gap.take() {
                            g.end_s = t;
                            f.withheld.push(g);
                        }
                    }
                    (true, None) => {}
                }
            }
            f.quad.step(&cmd, dt);
        }
        if k % steps_per_frame == 0 && t >= 1.0 {
            judged += 1;
            if judged % 15 == 0 {
                let worst = flyers
                    .iter()
                    .map(|f| ErrorTable::of(&f.track_err).total.rms)
                    .fold(0.0, f64::max);
                progress.update(t, "worst tracking RMS", worst);
            }
        }
    }
    progress.finish();
    drop(sock);
    rt.block_on(daemon.stop());
    rt.shutdown_timeout(Duration::from_secs(1));
    let mut vehicles = Vec::new();
    for f in &mut flyers {
        if let Some(mut g) = f.gap.take() {
            g.end_s = flight_s;
            f.withheld.push(g);
        }
        std::fs::write(out.join(format!("vision-{}.csv", f.v.name)), &f.csv)
            .with_context(|| format!("vision-{}.csv", f.v.name))?;
        vehicles.push(FleetVehicleSummary {
            name: f.v.name.clone(),
            estimates_received: f.received,
            frames_with_estimate: f.vis_err.len(),
            tracking: ErrorTable::of(&f.track_err),
            autopilot_estimate: ErrorTable::of(&f.est_err),
            daemon_estimate: ErrorTable::of(&f.vis_err),
            daemon_estimate_max_m: f.vis_err.iter().map(|e| e.norm()).fold(0.0, f64::max),
            identity_swaps: f.swaps,
            failsafe_s: f.failsafe_steps as f64 / PHYSICS_HZ as f64,
            withheld: f.withheld.clone(),
        });
    }
    let wall_s = wall.elapsed().as_secs_f64();
    Ok(FleetClosedLoopSummary {
        flight_s,
        frames,
        judged_frames: judged,
        vehicles,
        wall_s,
        real_time_factor: flight_s / wall_s.max(1e-9),
    })
}

/// The summary as Markdown: per vehicle its tracking, its autopilot's estimate, the daemon's
/// estimates against the truth, identity swaps and failsafe time.
pub fn markdown(s: &FleetClosedLoopSummary) -> String {
    let mut m = String::new();
    let _ = writeln!(
        m,
        "\n## Closed loop, several vehicles (each on its own built-in autopilot and link, flying on the daemon's VISION_POSITION_ESTIMATE)\n\n{:.1} s of flight, {} frames per camera, {:.1} s wall clock (real-time factor {:.2}); the rows cover the {} frames after the first second.\n",
        s.flight_s, s.frames, s.wall_s, s.real_time_factor, s.judged_frames
    );
    let _ = writeln!(m, "| vehicle | estimates received | frames with its estimate | tracking RMS mm | autopilot estimate vs truth RMS mm | daemon estimate vs truth RMS mm (max) | identity swaps | failsafe s |\n|---|---|---|---|---|---|---|---|");
    for v in &s.vehicles {
        let _ = writeln!(
            m,
            "| {} | {} | {} | {:.2} | {:.2} | {:.2} ({:.2}) | {} | {:.2} |",
            v.name,
            v.estimates_received,
            v.frames_with_estimate,
            v.tracking.total.rms * 1e3,
            v.autopilot_estimate.total.rms * 1e3,
            v.daemon_estimate.total.rms * 1e3,
            v.daemon_estimate_max_m * 1e3,
            v.identity_swaps,
            v.failsafe_s
        );
    }
    let _ = writeln!(
        m,
        "\nFrames without a vehicle's estimate, each interval (start - end s, the nearest other light over it):\n"
    );
    for v in &s.vehicles {
        let list: Vec<String> = v
            .withheld
            .iter()
            .map(|w| {
                format!(
                    "{:.2}-{:.2} ({:.2} m)",
                    w.start_s, w.end_s, w.nearest_other_m
                )
            })
            .collect();
        let _ = writeln!(
            m,
            "- {}: {} intervals{}{}",
            v.name,
            list.len(),
            if list.is_empty() { "" } else { ": " },
            list.join(", ")
        );
    }
    m
}

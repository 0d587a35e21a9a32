//! One flight beside a real autopilot: the simulator's truth, the vision feed (our daemon on
//! rendered frames, or messages made from the truth for the baseline), our pilot, and the
//! recorder that writes what each of them saw.

use std::net::TcpStream;
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{mpsc, Arc};
use std::time::{Duration, Instant};

use anyhow::Context;
use fisheye_mocap::camera::Lens;
use fisheye_mocap::clock;
use fisheye_mocap::config::{OriginConfig, TimestampSource};
use fisheye_mocap::daemon::{Daemon, DaemonOptions};
use fisheye_mocap::detect::Frame;
use fisheye_mocap::fusion::OutgoingEstimate;
use fisheye_mocap::geometry::RoomToNed;
use fisheye_mocap::link::{LinkTask, SentVision};
use nalgebra::{Matrix3, Vector3};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;

use super::analysis::{self, FlightRecord, TruthSample};
use super::pilot::{Mission, MissionOutcome, Phase, PhaseCell, Pilot};
use super::truth::start_truth;
use super::{body_flu_to_room, Simulator};
use crate::closed_loop::{read_ack, send_frame};
use crate::daemon_config::daemon_config;
use crate::measure::{flight_pattern_lights, scene_lights_of, seen_by, Setup};
use crate::render::Renderer;
use crate::scenario::Scenario;
use crate::trajectory::frd_to_flu;

/// Where the vision messages come from.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize)]
#[serde(rename_all = "lowercase")]
pub enum Feed {
    /// Our daemon on the rendered frames.
    Ours,
    /// Made from the simulator's truth (the best the autopilot can do with perfect vision).
    Truth,
}

impl Feed {
    pub fn name(self) -> &'static str {
        match self {
            Feed::Ours => "ours",
            Feed::Truth => "truth",
        }
    }
}

#[derive(Debug, Clone)]
pub struct ExternalOptions {
    pub simulator: Simulator,
    /// The simulator's truth, e.g. `udpin:127.0.0.1:14550` (PX4) or `tcpout:127.0.0.1:5760`.
    pub truth_address: String,
    /// The autopilot's port for the vision link.
    pub link_address: String,
    /// The pilot's own connection; no pilot (the vehicle stays where it is) when `None`.
    pub pilot_address: Option<String>,
    /// `(lat_deg, lon_deg, alt_m)`; the first truth sample when `None`.
    pub origin: Option<(f64, f64, f64)>,
    pub heading_deg: f64,
    /// Seconds to run without a mission, or at most with one.
    pub duration: f64,
    pub truth_rate_hz: f64,
    pub mission: Option<Mission>,
    pub feed: Feed,
    /// Where this flight's files go.
    pub out: PathBuf,
    /// Serve the daemon's live view on this loopback address (`--ui`).
    pub ui: Option<String>,
}

/// Flies once and writes the flight's files to `opts.out`.
pub fn run(
    sc: &Scenario,
    opts: &ExternalOptions,
    lenses: &[Lens],
    setup: &Setup,
) -> anyhow::Result<FlightRecord> {
    let wall = Instant::now();
    let out = &opts.out;
    std::fs::create_dir_all(out).with_context(|| format!("{}: cannot create", out.display()))?;
    let room = RoomToNed::new(opts.heading_deg);
    let offset_frd = Vector3::from(sc.vehicle.light_offset_frd_m);

    // Truth.
    // Set when this flight is over: its threads connect nowhere again.
    let flight_over = Arc::new(AtomicBool::new(false));
    let (truth, origin) = start_truth(
        opts.simulator,
        &opts.truth_address,
        opts.truth_rate_hz,
        opts.origin,
        offset_frd,
        &out.join("truth.tlog"),
        &flight_over,
    )?;

    // The vision feed's config: the daemon's, talking to the real autopilot.
    let mut cfg = daemon_config(sc, lenses, &setup.calibrated.ours, &setup.statics, 0);
    cfg.link.address = opts.link_address.clone();
    cfg.link.timestamps = TimestampSource::Timesync;
    cfg.link.rate_hz = 30.0;
    cfg.room.heading_deg = opts.heading_deg;
    cfg.room.origin = Some(OriginConfig {
        lat_deg: origin.0,
        lon_deg: origin.1,
        alt_m: 0.0,
    });
    std::fs::write(out.join("daemon.toml"), toml::to_string(&cfg)?).context("daemon.toml")?;
    cfg.ui = opts
        .ui
        .as_deref()
        .map(fisheye_mocap::ui::UiSettings::loopback);
    let rt = tokio::runtime::Builder::new_multi_thread()
        .worker_threads(2)
        .enable_all()
        .build()?;
    let (tap_tx, tap_rx) = mpsc::channel::<SentVision>();
    let (stop_tx, stop_rx) = tokio::sync::watch::channel(false);
    let (est_tx, est_rx) = tokio::sync::watch::channel::<Option<OutgoingEstimate>>(None);
    let mut daemon = None;
    let mut truth_link = None;
    let mut sock = None;
    let link_stats = match opts.feed {
        Feed::Ours => {
            let d = rt.block_on(Daemon::start(
                &cfg,
                &DaemonOptions {
                    sent_taps: vec![tap_tx],
                    // Every fix with the cameras in it and its residual, beside the messages
                    // (vision.csv), to tell a poor fix from a filter's lag.
                    estimates_csv: Some(out.join("estimates.csv")),
                    ..DaemonOptions::default()
                },
            ))?;
            let s = TcpStream::connect(
                d.listening
                    .tcp()
                    .context("the harness streams frames over TCP")?,
            )
            .context("daemon frame stream")?;
            s.set_nodelay(true)?;
            s.set_read_timeout(Some(Duration::from_secs(5)))?;
            sock = Some(s);
            let stats = d.link.clone();
            daemon = Some(d);
            stats
        }
        Feed::Truth => {
            let task = LinkTask::new(&cfg.link_setup(), false)?.with_tap(tap_tx);
            let stats = task.stats.clone();
            truth_link = Some(rt.spawn(task.run(est_rx, stop_rx)));
            stats
        }
    };

    // The pilot.
    let phase = PhaseCell::default();
    let pilot_thread = match (&opts.pilot_address, &opts.mission) {
        (Some(addr), Some(mission)) => {
            let pilot = Pilot::connect(opts.simulator, addr, phase.clone())?;
            let observed = pilot.observed.clone();
            let mission = mission.clone();
            let h = std::thread::Builder::new()
                .name("pilot".into())
                // Home where the vehicle stands, at the altitude of the origin the daemon
                // sends (0: the EKF's heights are the room's).
                .spawn(move || pilot.fly(&mission, Some((origin.0, origin.1, 0.0))))?;
            Some((h, observed))
        }
        _ => None,
    };

    let mut rng = ChaCha8Rng::seed_from_u64(sc.seed ^ 0xe7e4);
    let mut renderer = Renderer::new(sc.sensor, &mut rng);
    let cams: Vec<_> = sc.tracking_cameras();
    let fixed = flight_pattern_lights(sc);
    let offset_flu = frd_to_flu(&offset_frd);
    let lights_flu = sc.vehicle.lights_flu();
    let period = Duration::from_secs_f64(1.0 / sc.cameras[0].rate_hz);
    let exposure = sc.cameras[0].exposure_ms * 1e-3;
    let start = Instant::now();
    let start_us = clock::now_us();
    let mut frame = Frame::new();
    let mut wire = Vec::new();
    let mut frames = 0u64;
    let mut sent: Vec<(SentVision, Phase)> = Vec::new();
    let mut seq = 0u64;
    let mut rendered: Vec<TruthSample> = Vec::new();
    loop {
        let elapsed = start.elapsed().as_secs_f64();
        let pilot_done = pilot_thread.as_ref().is_some_and(|(h, _)| h.is_finished());
        if elapsed >= opts.duration || pilot_done {
            break;
        }
        let due = start + period * frames as u32;
        if let Some(w) = due.checked_duration_since(Instant::now()) {
            std::thread::sleep(w);
        }
        while let Ok(m) = tap_rx.try_recv() {
            sent.push((m, phase.get()));
        }
        let Some((g, ned_at, at_us)) = truth.lock().ok().and_then(|t| t.latest) else {
            continue;
        };
        // The state now: the latest sample moved on by its velocity. Capture times on our
        // clock, the one the link's TIMESYNC answers describe.
        let now_us = clock::now_us();
        let dt = now_us.saturating_sub(at_us) as f64 * 1e-6;
        let ned = ned_at + g.vel_ned * dt;
        let pos = room.vector_from_ned(&ned);
        let vel = room.vector_from_ned(&g.vel_ned);
        let r = body_flu_to_room(&room, &g.att);
        let light = pos + r * offset_flu;
        match opts.feed {
            Feed::Ours => {
                let Some(sock) = sock.as_mut() else { break };
                let half = vel * (exposure / 2.0);
                let drone: Vec<(Vector3<f64>, Vector3<f64>)> = lights_flu
                    .iter()
                    .map(|b| {
                        let p = pos + r * b;
                        (p - half, p + half)
                    })
                    .collect();
                let lights = scene_lights_of(sc, &fixed, &drone);
                let t = elapsed;
                for (i, cam) in cams.iter().enumerate() {
                    renderer.render(cam, seen_by(sc, i, t, &lights), &mut rng, &mut frame);
                    frame.seq = frames;
                    frame.timestamp_us = now_us;
                    send_frame(sock, i as u32, &frame, &mut wire)
                        .context("sending a frame to the daemon")?;
                }
                rendered.push(TruthSample {
                    t_us: now_us,
                    cog_ned: ned,
                    light_ned: room.vector_to_ned(&light),
                    vel_ned: g.vel_ned,
                    yaw_ned: g.att.euler_angles().2,
                });
                for _ in 0..cams.len() {
                    read_ack(sock).context("waiting for the daemon's acknowledgement")?;
                }
            }
            Feed::Truth => {
                seq += 1;
                est_tx.send_replace(Some(OutgoingEstimate {
                    seq,
                    capture_us: now_us,
                    made_us: now_us,
                    arrival_us: now_us,
                    position: fisheye_mocap::geometry::RoomPoint(light),
                    covariance: Matrix3::identity() * TRUTH_FEED_SIGMA_M.powi(2),
                    velocity: fisheye_mocap::geometry::RoomVelocity(vel),
                    velocity_covariance: Matrix3::identity() * 0.01,
                    reset_epoch: 0,
                    cameras: 2,
                    attitude: None,
                    kind: fisheye_mocap::fusion::FixKind::Light,
                }));
            }
        }
        frames += 1;
    }
    let outcome: Option<MissionOutcome>;
    let observed;
    match pilot_thread {
        Some((h, obs)) => {
            outcome = Some(
                h.join()
                    .map_err(|_| anyhow::anyhow!("the pilot thread panicked"))?,
            );
            observed = Some(obs);
        }
        None => {
            outcome = None;
            observed = None;
        }
    }
    flight_over.store(true, Ordering::Relaxed);
    drop(sock);
    if let Some(d) = daemon {
        rt.block_on(d.stop());
    }
    let _ = stop_tx.send(true);
    if let Some(h) = truth_link {
        let _ = rt.block_on(async { tokio::time::timeout(Duration::from_secs(2), h).await });
    }
    rt.shutdown_timeout(Duration::from_secs(1));
    while let Ok(m) = tap_rx.try_recv() {
        sent.push((m, phase.get()));
    }
    let (samples, under_floor_m) = truth
        .lock()
        .map(|mut t| (std::mem::take(&mut t.samples), t.under_floor_m))
        .unwrap_or_default();
    let obs = observed
        .and_then(|o| o.lock().ok().map(|mut o| std::mem::take(&mut *o)))
        .unwrap_or_default();
    let record = FlightRecord {
        simulator: Some(opts.simulator),
        feed: Some(opts.feed),
        start_us,
        origin,
        frames,
        wall_s: wall.elapsed().as_secs_f64(),
        truth: samples,
        rendered,
        sent,
        autopilot: obs.local,
        estimator: obs.estimator,
        events: obs.events,
        outcome,
        reboots: obs.reboots,
        under_floor_m,
        origins_sent: link_stats
            .origins_sent
            .load(std::sync::atomic::Ordering::Relaxed),
        withheld_uncertain: link_stats
            .withheld_uncertain
            .load(std::sync::atomic::Ordering::Relaxed),
        withheld_future: link_stats
            .withheld_future
            .load(std::sync::atomic::Ordering::Relaxed),
        attitude: obs.attitude,
        yaw_from_vision: sc.vehicle.lights_frd_m.is_some(),
    };
    analysis::write_csvs(&record, out)?;
    Ok(record)
}

/// The covariance sent with the truth-made messages (1 mm, about what ours claims), metres.
const TRUTH_FEED_SIGMA_M: f64 = 0.001;

/// `out/<autopilot>-<feed>/`.
pub fn flight_dir(out: &Path, sim: Simulator, feed: Feed) -> PathBuf {
    out.join(format!(
        "{}-{}",
        match sim {
            Simulator::Px4 => "px4",
            Simulator::ArduPilot => "ardupilot",
        },
        feed.name()
    ))
}

//! Several vehicles beside real autopilots (issue 28): one ArduPilot SITL instance per vehicle
//! of the scenario (`-I0`, `-I1`, ... from the same archive, each on ports 10 higher, each
//! with its home 1 m further east), each flown by its own pilot on its own crossing mission,
//! while one daemon with `[[vehicles]]` tracks them all on the frames rendered from both
//! simulators' truths and sends each autopilot its own vehicle's estimates on its own link.
//!
//! Each vehicle's flight is recorded and judged as a single flight is ([`super::analysis`]):
//! its messages against its truth, its autopilot's estimate against its truth, its mission.
//! The crossing: vehicle `k` takes off from its home to `1 + 0.5 k` metres, holds, flies
//! east (even `k`) or west (odd `k`) by the homes' spacing and back, so that two neighbours
//! pass over each other 0.5 m apart, twice.

use std::net::TcpStream;
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{mpsc, Arc};
use std::time::{Duration, Instant};

use anyhow::Context;
use fisheye_mocap::camera::Lens;
use fisheye_mocap::clock;
use fisheye_mocap::config::{LinkConfig, OriginConfig, TimestampSource};
use fisheye_mocap::daemon::{Daemon, DaemonOptions};
use fisheye_mocap::detect::Frame;
use fisheye_mocap::geometry::RoomToNed;
use fisheye_mocap::link::SentVision;
use nalgebra::Vector3;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;

use super::analysis::{self, FlightRecord, TruthSample};
use super::flight::Feed;
use super::pilot::{Mission, MissionOutcome, Phase, PhaseCell, Pilot};
use super::truth::{start_truth, SharedTruth};
use super::{body_flu_to_room, launch, Simulator};
use crate::closed_loop::{read_ack, send_frame};
use crate::daemon_config::{daemon_config, fleet_of};
use crate::measure::{flight_pattern_lights, scene_lights_of, seen_by, Setup};
use crate::render::Renderer;
use crate::scenario::{FlownVehicle, Scenario};
use crate::trajectory::flu_to_frd;

/// How far east of the previous one each vehicle's home is, metres.
pub const HOME_SPACING_M: f64 = 1.0;

/// Metres per 1e-7 degree of latitude, as ArduPilot's `Location` has it.
const M_PER_DEG_E7: f64 = 0.011_131_884_502_145_034;

/// ArduPilot's default home ([`launch::ARDUPILOT_HOME`]): latitude, longitude, degrees.
const HOME_LAT_LON: (f64, f64) = (-35.363261, 149.165230);

/// Vehicle `k`'s home: ArduPilot's default home moved `k` spacings east (to 1e-9 degree:
/// the 1e-7 of its default would round the spacing by 9 mm).
pub fn home_of(k: u16) -> String {
    let (lat, lon) = HOME_LAT_LON;
    let east = HOME_SPACING_M * f64::from(k);
    let dlon = east / (M_PER_DEG_E7 * 1e7 * lat.to_radians().cos());
    format!("{lat:.9},{:.9},584,0", lon + dlon)
}

/// Vehicle `k`'s mission of the crossing: up to `1 + 0.5 k` m, hold 10 s, across to the
/// neighbour's home (east for even `k`, west for odd) and back at 0.3 m/s, 3 s at each end.
pub fn crossing_mission(k: u16) -> Mission {
    let east = if k % 2 == 0 {
        HOME_SPACING_M
    } else {
        -HOME_SPACING_M
    };
    Mission {
        altitude_m: 1.0 + 0.5 * f64::from(k),
        hold_s: 10.0,
        waypoints: vec![[0.0, east], [0.0, 0.0]],
        speed_mps: 0.3,
        dwell_s: 3.0,
        ..Mission::hover()
    }
}

/// One vehicle's part of the flight as it goes.
struct Flyer {
    v: FlownVehicle,
    truth: SharedTruth,
    phase: PhaseCell,
    tap: mpsc::Receiver<SentVision>,
    sent: Vec<(SentVision, Phase)>,
    rendered: Vec<TruthSample>,
    pilot: Option<std::thread::JoinHandle<MissionOutcome>>,
    observed: super::pilot::Shared,
    outcome: Option<MissionOutcome>,
}

/// Flies every vehicle of `sc` beside its own ArduPilot instance (started from `autopilot`,
/// the unpacked archive's folder) and returns each vehicle's name and record; each vehicle's
/// files go to `out/NAME/`.
pub fn run(
    sc: &Scenario,
    autopilot: &Path,
    out: &Path,
    lenses: &[Lens],
    setup: &Setup,
    duration_s: f64,
) -> anyhow::Result<Vec<(String, FlightRecord)>> {
    let wall = Instant::now();
    let vehicles = sc.flown_vehicles();
    anyhow::ensure!(
        vehicles.len() >= 2,
        "scenario {}: fewer than two vehicles",
        sc.name
    );
    let sim = Simulator::ArduPilot;
    let mut aps = Vec::new();
    for (k, v) in vehicles.iter().enumerate() {
        let k = k as u16;
        let dir = out.join(&v.name);
        std::fs::create_dir_all(&dir)
            .with_context(|| format!("{}: cannot create", dir.display()))?;
        let ap = launch::start_instance(
            sim,
            autopilot,
            &dir.join("autopilot"),
            v.lights_frd_m.is_some(),
            k,
            &home_of(k),
        )?;
        eprintln!(
            "ArduPilot SITL -I{k} for {} started (pid {}), log {}",
            v.name,
            ap.pid(),
            ap.log.display()
        );
        aps.push(ap);
    }
    let r = fly(sc, &vehicles, out, lenses, setup, duration_s, wall);
    for ap in aps {
        ap.stop();
    }
    r
}

fn fly(
    sc: &Scenario,
    vehicles: &[FlownVehicle],
    out: &Path,
    lenses: &[Lens],
    setup: &Setup,
    duration_s: f64,
    wall: Instant,
) -> anyhow::Result<Vec<(String, FlightRecord)>> {
    let sim = Simulator::ArduPilot;
    let room = RoomToNed::new(0.0);
    let flight_over = Arc::new(AtomicBool::new(false));
    // Each simulator's truth, all about the first vehicle's place.
    let mut origin = None;
    let mut truths = Vec::new();
    for (k, v) in vehicles.iter().enumerate() {
        let (truth_address, _, _) = launch::instance_addresses(k as u16);
        let offset = flu_to_frd(&v.light_flu);
        let (t, o) = start_truth(
            sim,
            &truth_address,
            100.0,
            origin,
            offset,
            &out.join(&v.name).join("truth.tlog"),
            &flight_over,
        )?;
        origin.get_or_insert(o);
        truths.push(t);
    }
    let origin = origin.context("no vehicle")?;
    // The daemon: a [[vehicles]] entry per vehicle, each linked to its own instance.
    let cfg = daemon_config(sc, lenses, &setup.calibrated.ours, &setup.statics, 0);
    let link = LinkConfig {
        timestamps: TimestampSource::Timesync,
        rate_hz: 30.0,
        ..cfg.link.clone()
    };
    let mut cfg = fleet_of(cfg, vehicles, |k, v| {
        // The pad as the autopilot's own truth has it (the light above the vehicle's origin).
        let frd = flu_to_frd(&v.light_flu);
        let pad = truths[k]
            .lock()
            .ok()
            .and_then(|t| t.latest.map(|(_, ned, _)| room.vector_from_ned(&ned)))
            .map(|p| [p.x, p.y, p.z - frd.z]);
        Ok((
            pad,
            LinkConfig {
                address: launch::instance_addresses(k as u16).1,
                ..link.clone()
            },
        ))
    })?;
    cfg.room.origin = Some(OriginConfig {
        lat_deg: origin.0,
        lon_deg: origin.1,
        alt_m: 0.0,
    });
    std::fs::write(out.join("daemon.toml"), toml::to_string(&cfg)?).context("daemon.toml")?;
    let rt = tokio::runtime::Builder::new_multi_thread()
        .worker_threads(2)
        .enable_all()
        .build()?;
    let (taps, tap_rxs): (Vec<_>, Vec<_>) = vehicles.iter().map(|_| mpsc::channel()).unzip();
    let daemon = rt.block_on(Daemon::start(
        &cfg,
        &DaemonOptions {
            sent_taps: taps,
            estimates_csv: Some(out.join("estimates.csv")),
            ..DaemonOptions::default()
        },
    ))?;
    let mut sock = TcpStream::connect(
        daemon
            .listening
            .tcp()
            .context("the harness streams frames over TCP")?,
    )
    .context("daemon frame stream")?;
    sock.set_nodelay(true)?;
    sock.set_read_timeout(Some(Duration::from_secs(5)))?;
    // A pilot per vehicle, each on its own crossing mission from its own home.
    let mut flyers = Vec::new();
    for ((k, v), (truth, tap)) in vehicles
        .iter()
        .enumerate()
        .zip(truths.into_iter().zip(tap_rxs))
    {
        let phase = PhaseCell::default();
        let pilot = Pilot::connect(sim, &launch::instance_addresses(k as u16).2, phase.clone())?;
        let observed = pilot.observed.clone();
        let home = truth
            .lock()
            .ok()
            .and_then(|t| t.first_llh)
            .context("no truth sample")?;
        let mission = crossing_mission(k as u16);
        let h = std::thread::Builder::new()
            .name(format!("pilot-{}", v.name))
            .spawn(move || pilot.fly(&mission, Some((home.0, home.1, 0.0))))?;
        flyers.push(Flyer {
            v: v.clone(),
            truth,
            phase,
            tap,
            sent: Vec::new(),
            rendered: Vec::new(),
            pilot: Some(h),
            observed,
            outcome: None,
        });
    }
    let start_us = clock::now_us();
    let frames = render_loop(sc, &mut flyers, &mut sock, room, duration_s)?;
    for f in &mut flyers {
        if let Some(h) = f.pilot.take() {
            f.outcome = Some(
                h.join()
                    .map_err(|_| anyhow::anyhow!("the pilot thread panicked"))?,
            );
        }
    }
    flight_over.store(true, Ordering::Relaxed);
    drop(sock);
    let links: Vec<_> = daemon.links.iter().map(|(_, s)| s.clone()).collect();
    rt.block_on(daemon.stop());
    rt.shutdown_timeout(Duration::from_secs(1));
    let mut records = Vec::new();
    for (k, mut f) in flyers.into_iter().enumerate() {
        while let Ok(m) = f.tap.try_recv() {
            f.sent.push((m, f.phase.get()));
        }
        let (samples, under_floor_m) = f
            .truth
            .lock()
            .map(|mut t| (std::mem::take(&mut t.samples), t.under_floor_m))
            .unwrap_or_default();
        let obs = f
            .observed
            .lock()
            .map(|mut o| std::mem::take(&mut *o))
            .unwrap_or_default();
        let load = |a: &std::sync::atomic::AtomicU64| a.load(Ordering::Relaxed);
        let stats = links.get(k);
        let record = FlightRecord {
            simulator: Some(sim),
            feed: Some(Feed::Ours),
            start_us,
            origin,
            frames,
            wall_s: wall.elapsed().as_secs_f64(),
            truth: samples,
            rendered: f.rendered,
            sent: f.sent,
            autopilot: obs.local,
            estimator: obs.estimator,
            events: obs.events,
            outcome: f.outcome,
            reboots: obs.reboots,
            under_floor_m,
            origins_sent: stats.map_or(0, |s| load(&s.origins_sent)),
            withheld_uncertain: stats.map_or(0, |s| load(&s.withheld_uncertain)),
            withheld_future: stats.map_or(0, |s| load(&s.withheld_future)),
            attitude: obs.attitude,
            yaw_from_vision: f.v.lights_frd_m.is_some(),
        };
        analysis::write_csvs(&record, &out.join(&f.v.name))?;
        records.push((f.v.name.clone(), record));
    }
    Ok(records)
}

/// Renders every vehicle's lights from its simulator's latest truth at the cameras' rate and
/// streams the frames to the daemon until every pilot is done or `duration_s` has passed;
/// the number of frames per camera.
fn render_loop(
    sc: &Scenario,
    flyers: &mut [Flyer],
    sock: &mut TcpStream,
    room: RoomToNed,
    duration_s: f64,
) -> anyhow::Result<u64> {
    let mut rng = ChaCha8Rng::seed_from_u64(sc.seed ^ 0xf1ee7);
    let mut renderer = Renderer::new(sc.sensor, &mut rng);
    let cams = sc.tracking_cameras();
    let fixed = flight_pattern_lights(sc);
    let period = Duration::from_secs_f64(1.0 / sc.cameras[0].rate_hz);
    let exposure = sc.cameras[0].exposure_ms * 1e-3;
    let start = Instant::now();
    let mut frame = Frame::new();
    let mut wire = Vec::new();
    let mut frames = 0u64;
    loop {
        let elapsed = start.elapsed().as_secs_f64();
        let done = flyers
            .iter()
            .all(|f| f.pilot.as_ref().is_none_or(|h| h.is_finished()));
        if elapsed >= duration_s || done {
            return Ok(frames);
        }
        let due = start + period * frames as u32;
        if let Some(w) = due.checked_duration_since(Instant::now()) {
            std::thread::sleep(w);
        }
        let now_us = clock::now_us();
        let mut drone = Vec::new();
        let mut states = Vec::new();
        for f in flyers.iter_mut() {
            while let Ok(m) = f.tap.try_recv() {
                f.sent.push((m, f.phase.get()));
            }
            let latest = f.truth.lock().ok().and_then(|t| t.latest);
            let Some((g, ned_at, at_us)) = latest else {
                states.push(None);
                continue;
            };
            // The state now: the latest sample moved on by its velocity.
            let dt = now_us.saturating_sub(at_us) as f64 * 1e-6;
            let ned = ned_at + g.vel_ned * dt;
            let pos = room.vector_from_ned(&ned);
            let vel = room.vector_from_ned(&g.vel_ned);
            let r = body_flu_to_room(&room, &g.att);
            let half = vel * (exposure / 2.0);
            drone.extend(f.v.leds_flu.iter().map(|b| {
                let p = pos + r * b;
                (p - half, p + half)
            }));
            let light: Vector3<f64> = pos + r * f.v.light_flu;
            states.push(Some(TruthSample {
                t_us: now_us,
                cog_ned: ned,
                light_ned: room.vector_to_ned(&light),
                vel_ned: g.vel_ned,
                yaw_ned: g.att.euler_angles().2,
            }));
        }
        let lights = scene_lights_of(sc, &fixed, &drone);
        for (i, cam) in cams.iter().enumerate() {
            renderer.render(cam, seen_by(sc, i, elapsed, &lights), &mut rng, &mut frame);
            frame.seq = frames;
            frame.timestamp_us = now_us;
            send_frame(sock, i as u32, &frame, &mut wire)
                .context("sending a frame to the daemon")?;
        }
        for (f, s) in flyers.iter_mut().zip(states) {
            f.rendered.extend(s);
        }
        for _ in 0..cams.len() {
            read_ack(sock).context("waiting for the daemon's acknowledgement")?;
        }
        frames += 1;
    }
}

/// `out/fleet-ardupilot/`.
pub fn fleet_dir(out: &Path) -> PathBuf {
    out.join("fleet-ardupilot")
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn each_home_is_the_spacing_east_of_the_last_as_the_truth_reads_it() {
        let llh = |k: u16| -> (f64, f64, f64) {
            let v: Vec<f64> = home_of(k).split(',').map(|x| x.parse().unwrap()).collect();
            (v[0], v[1], v[2])
        };
        assert!(launch::ARDUPILOT_HOME.starts_with("-35.363261,149.165230,584"));
        let (lat, lon, alt) = llh(1);
        let ned = super::super::to_ned(Simulator::ArduPilot, lat, lon, alt, llh(0));
        assert!(
            (ned - Vector3::new(0.0, HOME_SPACING_M, 0.0)).norm() < 1e-4,
            "{ned}"
        );
        // Neighbours cross: even ones fly east, odd ones west, 0.5 m apart in height.
        let (a, b) = (crossing_mission(0), crossing_mission(1));
        assert_eq!(a.waypoints[0][1], -b.waypoints[0][1]);
        assert!((b.altitude_m - a.altitude_m - 0.5).abs() < 1e-12);
    }
}

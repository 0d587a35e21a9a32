//! Alongside a real autopilot SITL: the vehicle is PX4's or ArduPilot's simulated one, not
//! ours. The harness reads the simulator's true state over MAVLink, renders what the cameras
//! see of it in real time, and streams the frames to the daemon, which sends its estimates to
//! that autopilot on its own link.
//!
//! * PX4 (v1.16, SIH): ground truth in HIL_STATE_QUATERNION (id 115), requested with
//!   MAV_CMD_SET_MESSAGE_INTERVAL; its lat/lon/alt are turned into north/east/down as PX4's
//!   map projection does (azimuthal equidistant about the origin, earth radius 6 371 000 m;
//!   [`fisheye_mocap::geometry::geodetic`]).
//! * ArduPilot: SIM_STATE (id 108), requested the same way; lat_int/lon_int in degE7 (the
//!   float fields hold degE7 in some versions), turned into north/east as ArduPilot's
//!   `Location::get_distance_NE` does (0.011131884502145034 m per 1e-7 degree, longitude scaled
//!   by the cosine of the mean latitude).
//!
//! The origin (default: the first truth sample) is the room's origin and is the one the daemon
//! sends as SET_GPS_GLOBAL_ORIGIN (altitude 0, see the daemon issue's PX4 note); the room's
//! heading maps NED into the room frame as everywhere else (docs/conventions.md).

use std::fmt::Write as _;
use std::net::TcpStream;
use std::path::PathBuf;
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use anyhow::Context;
use fisheye_mocap::camera::Lens;
use fisheye_mocap::config::{OriginConfig, TimestampSource};
use fisheye_mocap::daemon::{Daemon, DaemonOptions};
use fisheye_mocap::detect::Frame;
use fisheye_mocap::geometry::geodetic::{self, Projection};
use fisheye_mocap::geometry::RoomToNed;
use mavlink::dialects::common::{
    MavCmd, MavMessage, COMMAND_LONG_DATA, HIL_STATE_QUATERNION_DATA, SIM_STATE_DATA,
};
use mavlink::MavHeader;
use nalgebra::{Matrix3, Quaternion, UnitQuaternion, Vector3};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use serde::Serialize;

use crate::closed_loop::{daemon_config, read_ack, send_frame};
use crate::measure::{flight_pattern_lights, scene_lights, seen_by, Setup};
use crate::render::Renderer;
use crate::scenario::Scenario;
use crate::trajectory::frd_to_flu;

/// Which simulator.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Simulator {
    Px4,
    ArduPilot,
}

impl Simulator {
    /// The truth message's id.
    pub fn truth_message_id(self) -> u32 {
        match self {
            Simulator::Px4 => 115,
            Simulator::ArduPilot => 108,
        }
    }
}

#[derive(Debug, Clone)]
pub struct ExternalOptions {
    pub simulator: Simulator,
    /// Where the simulator's MAVLink is, e.g. `udpin:0.0.0.0:14550` (PX4) or
    /// `tcpout:127.0.0.1:5760` (ArduPilot).
    pub truth_address: String,
    /// The autopilot's port for the daemon, e.g. `udpout:127.0.0.1:14540` or
    /// `tcpout:127.0.0.1:5762`.
    pub link_address: String,
    /// `(lat_deg, lon_deg, alt_m)`; the first truth sample when `None`.
    pub origin: Option<(f64, f64, f64)>,
    pub heading_deg: f64,
    pub duration: f64,
    /// Rate at which the truth is requested, Hz.
    pub truth_rate_hz: f64,
    pub out: PathBuf,
}

#[derive(Debug, Clone, Serialize)]
pub struct ExternalSummary {
    pub frames: u64,
    pub truth_samples: u64,
    pub origin: (f64, f64, f64),
    pub wall_s: f64,
}

/// One truth sample as the simulator gives it.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SimTruth {
    pub lat_deg: f64,
    pub lon_deg: f64,
    pub alt_m: f64,
    pub vel_ned: Vector3<f64>,
    /// Body FRD -> NED.
    pub att: UnitQuaternion<f64>,
}

/// The simulator's truth in one message, if it is one.
pub fn truth_of(msg: &MavMessage) -> Option<SimTruth> {
    let quat = |w: f32, x: f32, y: f32, z: f32| {
        let q = Quaternion::new(f64::from(w), f64::from(x), f64::from(y), f64::from(z));
        (q.norm() > 0.5).then(|| UnitQuaternion::from_quaternion(q))
    };
    let g = match msg {
        MavMessage::HIL_STATE_QUATERNION(HIL_STATE_QUATERNION_DATA {
            attitude_quaternion: q,
            lat,
            lon,
            alt,
            vx,
            vy,
            vz,
            ..
        }) => SimTruth {
            lat_deg: f64::from(*lat) * 1e-7,
            lon_deg: f64::from(*lon) * 1e-7,
            alt_m: f64::from(*alt) * 1e-3,
            vel_ned: Vector3::new(f64::from(*vx), f64::from(*vy), f64::from(*vz)) * 0.01,
            att: quat(q[0], q[1], q[2], q[3])?,
        },
        MavMessage::SIM_STATE(s) => {
            let SIM_STATE_DATA {
                q1,
                q2,
                q3,
                q4,
                alt,
                vn,
                ve,
                vd,
                ..
            } = *s;
            SimTruth {
                lat_deg: geodetic::sim_state_degrees(s.lat_int, s.lat),
                lon_deg: geodetic::sim_state_degrees(s.lon_int, s.lon),
                alt_m: f64::from(alt),
                vel_ned: Vector3::new(f64::from(vn), f64::from(ve), f64::from(vd)),
                att: quat(q1, q2, q3, q4)?,
            }
        }
        _ => return None,
    };
    let finite = [g.lat_deg, g.lon_deg, g.alt_m]
        .iter()
        .all(|v| v.is_finite())
        && g.vel_ned.iter().all(|v| v.is_finite());
    finite.then_some(g)
}

/// North, east, down of a geodetic position about `origin`, as the simulator computes it.
pub fn to_ned(
    sim: Simulator,
    lat: f64,
    lon: f64,
    alt: f64,
    origin: (f64, f64, f64),
) -> Vector3<f64> {
    let projection = match sim {
        Simulator::Px4 => Projection::Px4,
        Simulator::ArduPilot => Projection::ArduPilot,
    };
    let g = |(lat_deg, lon_deg, alt_m)| geodetic::Geodetic {
        lat_deg,
        lon_deg,
        alt_m,
    };
    geodetic::to_ned(projection, &g((lat, lon, alt)), &g(origin))
}

/// The body (front-left-up) -> room rotation of a body FRD -> NED attitude, as the harness's
/// own vehicle keeps it.
pub fn body_flu_to_room(room: &RoomToNed, att_frd_to_ned: &UnitQuaternion<f64>) -> Matrix3<f64> {
    let flip = Matrix3::from_diagonal(&Vector3::new(1.0, -1.0, -1.0));
    room.rotation().matrix().transpose() * att_frd_to_ned.to_rotation_matrix().matrix() * flip
}

/// The latest truth, with when it arrived.
type Latest = Arc<Mutex<Option<(SimTruth, Instant, u64)>>>;

fn request_truth(
    conn: &(dyn mavlink::MavConnection<MavMessage> + Send + Sync),
    sim: Simulator,
    rate_hz: f64,
) {
    let msg = MavMessage::COMMAND_LONG(COMMAND_LONG_DATA {
        command: MavCmd::MAV_CMD_SET_MESSAGE_INTERVAL,
        param1: sim.truth_message_id() as f32,
        param2: (1e6 / rate_hz) as f32,
        target_system: 1,
        target_component: 1,
        ..COMMAND_LONG_DATA::default()
    });
    let h = MavHeader {
        system_id: 255,
        component_id: 190,
        sequence: 0,
    };
    if let Err(e) = conn.send(&h, &msg) {
        tracing::warn!(error = %e, "cannot send the truth request");
    }
}

/// Runs alongside the simulator for `opts.duration` seconds.
pub fn run(
    sc: &Scenario,
    opts: &ExternalOptions,
    lenses: &[Lens],
    setup: &Setup,
) -> anyhow::Result<ExternalSummary> {
    let wall = Instant::now();
    std::fs::create_dir_all(&opts.out)
        .with_context(|| format!("{}: cannot create", opts.out.display()))?;
    let conn: Arc<dyn mavlink::MavConnection<MavMessage> + Send + Sync> = Arc::from(
        mavlink::connect::<MavMessage>(&opts.truth_address)
            .with_context(|| format!("simulator at {}", opts.truth_address))?,
    );
    let latest: Latest = Arc::new(Mutex::new(None));
    {
        let (conn, latest) = (conn.clone(), latest.clone());
        std::thread::Builder::new()
            .name("sim-truth".into())
            .spawn(move || loop {
                match conn.recv() {
                    Ok((_, msg)) => {
                        if let Some(g) = truth_of(&msg) {
                            if let Ok(mut l) = latest.lock() {
                                let n = l.map(|x| x.2).unwrap_or(0) + 1;
                                *l = Some((g, Instant::now(), n));
                            }
                        }
                    }
                    Err(mavlink::error::MessageReadError::Io(e))
                        if e.kind() == std::io::ErrorKind::UnexpectedEof =>
                    {
                        tracing::warn!("the simulator closed the connection");
                        return;
                    }
                    Err(_) => {}
                }
            })?;
    }
    // Ask for the truth until it comes (UDP: the simulator's address is known once it sent).
    let asked = Instant::now();
    let first = loop {
        if let Some(x) = latest.lock().ok().and_then(|l| *l) {
            break x.0;
        }
        if asked.elapsed() > Duration::from_secs(15) {
            anyhow::bail!(
                "no {} from {} within 15 s (requested with MAV_CMD_SET_MESSAGE_INTERVAL): is the simulator running there?",
                match opts.simulator {
                    Simulator::Px4 => "HIL_STATE_QUATERNION",
                    Simulator::ArduPilot => "SIM_STATE",
                },
                opts.truth_address
            );
        }
        request_truth(conn.as_ref(), opts.simulator, opts.truth_rate_hz);
        std::thread::sleep(Duration::from_millis(500));
    };
    let origin = opts
        .origin
        .unwrap_or((first.lat_deg, first.lon_deg, first.alt_m));
    let room = RoomToNed::new(opts.heading_deg);

    // The daemon, as the closed loop starts it, but talking to the real autopilot.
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
    std::fs::write(opts.out.join("daemon.toml"), toml::to_string(&cfg)?).context("daemon.toml")?;
    let rt = tokio::runtime::Builder::new_multi_thread()
        .worker_threads(2)
        .enable_all()
        .build()?;
    let daemon = rt.block_on(Daemon::start(&cfg, &DaemonOptions::default()))?;
    let mut sock = TcpStream::connect(
        daemon
            .listening
            .tcp()
            .context("the harness streams frames over TCP")?,
    )
    .context("daemon frame stream")?;
    sock.set_nodelay(true)?;
    sock.set_read_timeout(Some(Duration::from_secs(5)))?;

    let mut rng = ChaCha8Rng::seed_from_u64(sc.seed ^ 0xe7e4);
    let mut renderer = Renderer::new(sc.sensor, &mut rng);
    let cams: Vec<_> = sc.tracking_cameras();
    let fixed = flight_pattern_lights(sc);
    let offset_flu = frd_to_flu(&Vector3::from(sc.vehicle.light_offset_frd_m));
    let period = Duration::from_secs_f64(1.0 / sc.cameras[0].rate_hz);
    let exposure = sc.cameras[0].exposure_ms * 1e-3;
    let start = Instant::now();
    let mut frame = Frame::new();
    let mut wire = Vec::new();
    let mut truth_csv = String::from("t_s,x_m,y_m,z_m,light_x_m,light_y_m,light_z_m\n");
    let mut frames = 0u64;
    let mut samples = 0u64;
    while start.elapsed().as_secs_f64() < opts.duration {
        let due = start + period * frames as u32;
        if let Some(w) = due.checked_duration_since(Instant::now()) {
            std::thread::sleep(w);
        }
        let Some((g, at, n)) = latest.lock().ok().and_then(|l| *l) else {
            continue;
        };
        samples = n;
        // The state now: the latest sample moved on by its velocity.
        let dt = at.elapsed().as_secs_f64();
        let ned = to_ned(opts.simulator, g.lat_deg, g.lon_deg, g.alt_m, origin) + g.vel_ned * dt;
        let pos = room.vector_from_ned(&ned);
        let vel = room.vector_from_ned(&g.vel_ned);
        // Body FLU -> room, from body FRD -> NED.
        let r = body_flu_to_room(&room, &g.att);
        let light = pos + r * offset_flu;
        let half = vel * (exposure / 2.0);
        let lights = scene_lights(sc, &fixed, light - half, light + half);
        let t = start.elapsed().as_secs_f64();
        let t_us = (t * 1e6) as u64;
        for (i, cam) in cams.iter().enumerate() {
            renderer.render(cam, seen_by(sc, i, t, &lights), &mut rng, &mut frame);
            frame.seq = frames;
            frame.timestamp_us = t_us;
            send_frame(&mut sock, i as u32, &frame, &mut wire)
                .context("sending a frame to the daemon")?;
        }
        for _ in 0..cams.len() {
            read_ack(&mut sock).context("waiting for the daemon's acknowledgement")?;
        }
        let _ = writeln!(
            truth_csv,
            "{t:.6},{:.6},{:.6},{:.6},{:.6},{:.6},{:.6}",
            pos.x, pos.y, pos.z, light.x, light.y, light.z
        );
        frames += 1;
    }
    drop(sock);
    rt.block_on(daemon.stop());
    rt.shutdown_timeout(Duration::from_secs(1));
    std::fs::write(opts.out.join("truth.csv"), truth_csv).context("truth.csv")?;
    Ok(ExternalSummary {
        frames,
        truth_samples: samples,
        origin,
        wall_s: wall.elapsed().as_secs_f64(),
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn body_axes_land_where_the_ned_attitude_puts_them() {
        // A room turned 30 degrees from north; a vehicle yawed 40, pitched 10, rolled -5.
        let room = RoomToNed::new(30.0);
        let att = UnitQuaternion::from_euler_angles(
            (-5f64).to_radians(),
            10f64.to_radians(),
            40f64.to_radians(),
        );
        let r = body_flu_to_room(&room, &att);
        // Forward is FRD x; up is FRD -z; left is FRD -y.
        let cases = [
            (Vector3::x(), Vector3::x()),
            (Vector3::z(), -Vector3::z()),
            (Vector3::y(), -Vector3::y()),
        ];
        for (flu, frd) in cases {
            let want = room.vector_from_ned(&(att * frd));
            assert!(
                (r * flu - want).norm() < 1e-12,
                "{flu}: {} against {want}",
                r * flu
            );
        }
        // Level and pointing north in a north-aligned room: the identity.
        let level = body_flu_to_room(&RoomToNed::new(0.0), &UnitQuaternion::identity());
        assert!((level - Matrix3::identity()).norm() < 1e-12);
    }
}

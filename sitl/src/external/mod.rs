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

pub mod analysis;
pub mod fleet;
pub mod flight;
pub mod launch;
pub mod pilot;
pub mod px4_log;
pub mod truth;

pub use flight::{run, ExternalOptions, Feed};

use fisheye_mocap::geometry::geodetic::{self, Projection};
use fisheye_mocap::geometry::RoomToNed;
use mavlink::dialects::common::{MavMessage, HIL_STATE_QUATERNION_DATA, SIM_STATE_DATA};
use mavlink::MavHeader;
use nalgebra::{Matrix3, Quaternion, UnitQuaternion, Vector3};

/// Which simulator.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize)]
#[serde(rename_all = "lowercase")]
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

/// A MAVLink connection of the harness's (truth, pilot).
pub type Conn = std::sync::Arc<dyn mavlink::MavConnection<MavMessage> + Send + Sync>;

/// Connects to `address`, retrying every 250 ms for `timeout` (a SITL that is starting, or
/// re-executing itself after a reboot, is not listening yet); gives up early, with an error,
/// once `stop` is set. The connection speaks MAVLink 2.
pub fn connect_retrying(
    address: &str,
    what: &str,
    timeout: std::time::Duration,
    stop: Option<&std::sync::atomic::AtomicBool>,
) -> anyhow::Result<Conn> {
    let start = std::time::Instant::now();
    loop {
        if stop.is_some_and(|s| s.load(std::sync::atomic::Ordering::Relaxed)) {
            anyhow::bail!("{what} at {address}: no longer wanted");
        }
        match mavlink::connect::<MavMessage>(address) {
            Ok(mut c) => {
                mavlink::MavConnection::set_protocol_version(&mut c, mavlink::MavlinkVersion::V2);
                return Ok(std::sync::Arc::from(c));
            }
            Err(e) if start.elapsed() < timeout => {
                tracing::debug!(error = %e, "{what} at {address}: retrying");
                std::thread::sleep(std::time::Duration::from_millis(250));
            }
            Err(e) => anyhow::bail!("{what} at {address}: {e}"),
        }
    }
}

/// The other end closed the link (a TCP peer gone, as a rebooting ArduPilot SITL does).
pub fn link_closed(e: &mavlink::error::MessageReadError) -> bool {
    matches!(
        e,
        mavlink::error::MessageReadError::Io(io)
            if matches!(
                io.kind(),
                std::io::ErrorKind::UnexpectedEof | std::io::ErrorKind::ConnectionReset
            )
    )
}

/// How long the harness tries to connect again after a SITL closed a link.
pub const RECONNECT_TIMEOUT: std::time::Duration = std::time::Duration::from_secs(120);

fn request_truth(
    conn: &(dyn mavlink::MavConnection<MavMessage> + Send + Sync),
    sim: Simulator,
    rate_hz: f64,
) {
    let msg =
        fisheye_mocap::link::messages::set_message_interval(1, sim.truth_message_id(), rate_hz);
    let h = MavHeader {
        system_id: 255,
        component_id: 191,
        sequence: 0,
    };
    if let Err(e) = conn.send(&h, &msg) {
        tracing::warn!(error = %e, "cannot send the truth request");
    }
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

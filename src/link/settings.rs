//! The link's own settings: the `[link]` section, and what of `[room]` and `[vehicle]` the link
//! needs ([`LinkSetup`]). The config file (`crate::config`) reads them into its schema and hands
//! the link a [`LinkSetup`]; the link knows nothing of the rest of the file.

use std::path::PathBuf;

use serde::{Deserialize, Serialize};

/// Where the room's origin is on the Earth, sent as SET_GPS_GLOBAL_ORIGIN.
#[derive(Debug, Clone, Copy, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct OriginConfig {
    pub lat_deg: f64,
    pub lon_deg: f64,
    /// Altitude sent with the origin. Keep 0 for PX4 with vision height (see the README).
    #[serde(default)]
    pub alt_m: f64,
}

/// Who removes the light's offset from the centre of gravity.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum LeverArm {
    /// The daemon, with the autopilot's ATTITUDE.
    Daemon,
    /// The autopilot (EKF2_EV_POS_* / VISO_POS_*): the light's position is sent.
    Autopilot,
}

/// Where the message's `usec` comes from.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum TimestampSource {
    /// Frame capture time on the daemon's clock (CLOCK_MONOTONIC), the clock our TIMESYNC
    /// answers describe: PX4 maps it into its own clock with those answers, ArduPilot learns the
    /// offset from the arrival times. A capture time in our future is never sent.
    Timesync,
    /// Frame capture time as the source stamped it (when the source shares the autopilot's
    /// clock, as the SITL does).
    Source,
}

/// The MAVLink link.
#[derive(Debug, Clone, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct LinkConfig {
    /// `udpout:HOST:PORT`, `udpin:ADDR:PORT`, `tcpout:HOST:PORT`, `tcpin:ADDR:PORT`,
    /// `serial:DEVICE:BAUD`.
    pub address: String,
    /// Our system id; default: the target's (a companion shares its autopilot's id).
    pub system_id: Option<u8>,
    /// Our component id; default 197 (MAV_COMP_ID_VISUAL_INERTIAL_ODOMETRY).
    #[serde(default = "default_component")]
    pub component_id: u8,
    /// The autopilot's system id.
    #[serde(default = "default_target")]
    pub target_system: u8,
    /// Output rate limit, Hz (never above 50 for ArduPilot).
    #[serde(default = "default_rate")]
    pub rate_hz: f64,
    #[serde(default = "default_true")]
    pub send_vision_position_estimate: bool,
    #[serde(default)]
    pub send_odometry: bool,
    /// Output stops when tracking has been lost this long, milliseconds.
    #[serde(default = "default_lost")]
    pub lost_timeout_ms: u64,
    #[serde(default = "default_ts")]
    pub timestamps: TimestampSource,
    /// An estimate whose largest position standard deviation exceeds this is not sent,
    /// metres: a fix that uncertain would only pull the autopilot's estimator.
    #[serde(default = "default_max_sigma")]
    pub max_sigma_m: f64,
    /// Rate at which to ask the autopilot for ATTITUDE, Hz.
    #[serde(default = "default_attitude_rate")]
    pub attitude_rate_hz: f64,
    /// MAVLink 2 signing key file (32 bytes, hex or raw); unsigned when absent.
    pub signing_key: Option<PathBuf>,
}

impl LinkConfig {
    /// No link: what `[link]` reads as when the file leaves it out (a file with
    /// `[[vehicles]]`, whose entries each carry their own); its empty address is refused where
    /// a link is needed.
    pub fn absent() -> Self {
        Self {
            address: String::new(),
            system_id: None,
            component_id: default_component(),
            target_system: default_target(),
            rate_hz: default_rate(),
            send_vision_position_estimate: true,
            send_odometry: false,
            lost_timeout_ms: default_lost(),
            timestamps: default_ts(),
            max_sigma_m: default_max_sigma(),
            attitude_rate_hz: default_attitude_rate(),
            signing_key: None,
        }
    }

    pub fn is_absent(&self) -> bool {
        self.address.is_empty()
    }
}

fn default_component() -> u8 {
    197
}
fn default_target() -> u8 {
    1
}
fn default_rate() -> f64 {
    30.0
}
fn default_true() -> bool {
    true
}
fn default_lost() -> u64 {
    200
}
fn default_max_sigma() -> f64 {
    0.01
}
fn default_ts() -> TimestampSource {
    TimestampSource::Timesync
}
fn default_attitude_rate() -> f64 {
    50.0
}

/// Everything the link needs to run: its section, the room's heading and origin, and the
/// vehicle's light offset with who removes it.
#[derive(Debug, Clone)]
pub struct LinkSetup {
    pub link: LinkConfig,
    /// Heading of the room's +X axis, degrees clockwise from north.
    pub heading_deg: f64,
    pub origin: Option<OriginConfig>,
    pub lever_arm: LeverArm,
    /// The light's offset from the centre of gravity, body frame FRD, metres.
    pub light_offset_frd_m: [f64; 3],
}

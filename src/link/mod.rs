//! The MAVLink link to the autopilot (MAVLink 2, common dialect, rust-mavlink 0.21 on tokio).
//!
//! * [`settings`]: the link's own settings (`[link]`, and the origin, heading and lever arm it
//!   needs from the rest of the config);
//! * [`address`]: the connection strings (`udpout:`, `udpin:`, `tcpout:`, `tcpin:`, `serial:`);
//! * [`messages`]: building VISION_POSITION_ESTIMATE / ODOMETRY / HEARTBEAT / TIMESYNC /
//!   SET_GPS_GLOBAL_ORIGIN / SET_MESSAGE_INTERVAL from our estimates, in the autopilot's NED frame,
//!   with the lever arm removed; nothing non-finite is ever built;
//! * [`output`]: the output policy (staleness, one judgement per estimate, the sigma bound,
//!   future capture times, the reset counter), shared by the live link and `replay`;
//! * [`timesync`]: the offset between our clock and the autopilot's from TIMESYNC exchanges;
//! * [`task`]: the task that owns the connection: reconnects with back-off, sends heartbeats,
//!   timesync requests and the newest estimate at the configured rate; beside it `reader.rs`
//!   (HEARTBEAT, ATTITUDE and TIMESYNC from the autopilot), `signing.rs` (the signing key) and
//!   `dry_run.rs` (what `--dry-run` prints).
//!
//! Message definitions follow the MAVLink common message set (mavlink.io).

pub mod address;
mod dry_run;
pub mod messages;
pub mod output;
mod reader;
pub mod settings;
mod signing;
pub mod task;
pub mod timesync;

pub use messages::{Attitude, VisionSample};
pub use task::{LinkStats, LinkTask, SentVision};

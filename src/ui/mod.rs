//! The live view: a page served by the daemon (`[ui] listen`), by `replay --ui` and by the
//! harness (`fisheye-mocap-sitl run --ui`), that shows what every camera sees (a thumbnail with
//! the blobs, the static lights, the tracking window and the estimate's reprojection), the room
//! in 3D, from the top and the side (cameras and their fields of view, the pattern, the rays,
//! the track with its uncertainty ellipsoid, the volume two cameras cover with parallax), and
//! the link (heartbeat, messages sent and withheld, latency, resets, the autopilot's own
//! position). It only shows; the pipeline never waits for it (`hub.rs`).
//!
//! * [`settings`]: `[ui]`, loopback unless a token is set;
//! * [`hub`]: the state the pipeline keeps up to date;
//! * [`thumbnail`]: a frame shrunk by a box filter;
//! * [`coverage`]: the covered volume;
//! * [`snapshot`]: the JSON the page receives;
//! * [`server`]: axum, WebSocket, the embedded page (`assets/`).

pub mod coverage;
pub mod hub;
pub mod server;
pub mod settings;
pub mod snapshot;
pub mod thumbnail;

pub use hub::UiHub;
pub use server::{bind, Bound, UiError};
pub use settings::UiSettings;

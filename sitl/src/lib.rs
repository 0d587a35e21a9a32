//! The fisheye-mocap SITL harness: scenarios, a physically based fisheye frame renderer, the
//! reference trajectory, and measured runs of the library's pipeline against known truth.
//!
//! The harness keeps its own *true* lens parameters and poses; the pipeline under test only
//! sees what a user would have: frames, and calibrated values.

pub mod autopilot;
pub mod closed_loop;
pub mod closed_loop_fleet;
pub mod daemon_config;
pub mod external;
pub mod faults;
pub mod intrinsics;
pub mod measure;
pub mod progress;
pub mod record;
pub mod render;
pub mod scenario;

pub mod trajectory;
pub mod vehicle;

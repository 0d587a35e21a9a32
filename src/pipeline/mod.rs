//! The stages between frames and estimates, as plain values, shared by `run` and `replay`.
//!
//! [`CameraStage`] (`camera_stage.rs`): one camera's tracker, and the pixel -> room-frame ray
//! through the calibrated lens (never a pinhole approximation), with the ray's angular noise
//! from the centroid noise and the lens' local scale. [`Fuser`] (`fuser.rs`): rays grouped by
//! capture time, triangulated, filtered; its output is what the link sends. With a
//! constellation (`body.rs`) the fuser solves the vehicle's pose instead and filters its
//! attitude too. With several single-light vehicles ([`Fleet`], `fleet.rs`) every camera
//! reports all its blobs and the fleet shares them out among the vehicles' fusers; [`Vehicles`]
//! (`vehicles.rs`) is either, what the daemon and `replay` run. All are built from
//! a [`PipelineSetup`] that the config assembles.

mod body;
mod camera_stage;
pub mod detections;
pub mod fleet;
mod fuser;
mod vehicles;

pub use body::BodyStats;
pub use camera_stage::{centroid_sigma, ray_sigma_rad, CameraStage, CameraStats, NoRay};
pub use detections::{DetectedBlob, Detections, TrackStatus};
pub use fleet::{Fleet, FleetError, FleetMember, MemberStats};
pub use fuser::{FusedEstimate, Fuser, FusionStats, RawMeasurement};
pub use vehicles::Vehicles;

use crate::calib::LightPattern;
use crate::camera::Camera;
use crate::detect::{DetectorParams, StaticLight, TrackerParams};
use crate::fusion::{Constellation, FusionConfig};

/// The reasons with a non-zero count, the most frequent first, each worded by `say`.
fn ranked(reasons: &mut [(u64, &str)], say: impl Fn(u64, &str) -> String) -> Vec<String> {
    reasons.sort_by_key(|r| std::cmp::Reverse(r.0));
    reasons
        .iter()
        .filter(|r| r.0 > 0)
        .map(|(n, why)| say(*n, why))
        .collect()
}

/// What one camera's stage is built from (assembled by `Config::pipeline_setup`).
#[derive(Debug, Clone)]
pub struct CameraSetup {
    pub name: String,
    pub id: u32,
    /// At its tracking resolution; the identity pose at the origin while `pose_known` is false.
    pub camera: Camera,
    /// False while the pose is to come from the pattern.
    pub pose_known: bool,
    pub detector: DetectorParams,
    pub tracker: TrackerParams,
    pub static_lights: Vec<StaticLight>,
    pub centroid_sigma_px: f64,
}

/// What the stages are built from: every camera, the pattern for the poses still to solve (with
/// how many frames to average), and the fusion settings.
#[derive(Debug, Clone)]
pub struct PipelineSetup {
    pub cameras: Vec<CameraSetup>,
    pub pattern: Option<(LightPattern, usize)>,
    pub fusion: FusionConfig,
    /// The link's lost-track timeout: the filter restarts after a silence this long.
    pub lost_timeout_us: u64,
    /// The vehicle's LEDs when it carries a constellation (`vehicle.lights_frd_m`): every
    /// camera then reports the rays of all its blobs and the fuser solves the pose.
    pub constellation: Option<Constellation>,
    /// Every camera reports the ray of every blob of the whole frame, for several vehicles
    /// (`fleet.rs` shares them out) instead of tracking one light.
    pub every_blob: bool,
}

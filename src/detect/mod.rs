//! Finding the lights in a frame and following the drone's light from frame to frame.
//!
//! * [`frame`]: the grey-scale frame with a reusable buffer, colour conversion;
//! * [`blobs`]: threshold, run-length connected components with union-find (8-connectivity),
//!   intensity-weighted sub-pixel centroids with their noise; `background.rs` (median and
//!   robust sigma, the automatic threshold), `gaussian_fit.rs` (the optional 2D Gaussian
//!   refinement), `split.rs` (a blob of two to four merged lights fitted as one centre each)
//!   and `roi.rs` (the tracking window's rectangle) beside it;
//! * [`tracker`]: the seed method's tracking window around a constant-pixel-velocity
//!   prediction, with static lights handled by position;
//! * [`static_lights`]: learning static lights (pattern, reflections) from frames with the
//!   drone's light off.

mod background;
pub mod blobs;
pub mod frame;
mod gaussian_fit;
mod roi;
mod split;
pub mod static_lights;
pub mod tracker;

pub use blobs::{Blob, BlobDetector, DetectorParams, Roi, Threshold};
pub use frame::{Frame, FrameError};
pub use static_lights::StaticLight;
pub use tracker::{TrackOutcome, Tracker, TrackerParams};

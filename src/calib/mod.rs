//! Calibration: intrinsics from chessboards, camera pose from a known pattern of lights, and
//! the files that carry them.
//!
//! * [`intrinsics`], [`file`], [`import`] (OpenCV and Kalibr files);
//! * [`noise`]: the sensor's gain by photon transfer, for the centroids' sigma;
//! * [`extrinsics`]: the `calibrate extrinsics` command's work;
//! * [`refine`]: every camera pose refined together from a flight (bundle adjustment), with
//!   `crate::refine_flight` (an application of the pipeline, above this layer) reading the
//!   sightings and the pattern out of a recording;
//! * [`p3p`]: the minimal solver, after Ding, Yang, Larsson, Olsson and Åström, "Revisiting the
//!   P3P Problem", CVPR 2023;
//! * [`pattern`]: the 5-light floor pattern and the identification of its lights in an image;
//! * [`pose`]: the three ways of the seed method and ours (P3P averaging, rotation with the
//!   position known, Levenberg-Marquardt refinement with covariance).

pub mod extrinsics;
pub mod file;
pub mod import;
pub mod intrinsics;
pub mod noise;
pub mod p3p;
pub mod pattern;
pub mod pose;
pub mod refine;

pub use p3p::p3p;
pub use pattern::{IdentifyParams, LightPattern, PatternError};
pub use pose::{PoseError, PoseEstimate};

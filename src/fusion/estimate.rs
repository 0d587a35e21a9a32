//! The estimate fusion hands on: the filtered light position in the room frame with its
//! covariance and velocity, its capture time, and the filter epoch that tells the link when the
//! estimate jumped (the MAVLink `reset_counter` follows it); with a constellation, the
//! attitude too.

use nalgebra::Matrix3;

use crate::geometry::{RoomPoint, RoomVelocity};

/// What the fusion stage hands to the link: the filtered light position in the room frame.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct OutgoingEstimate {
    /// Sequence number of the estimate (each is sent at most once).
    pub seq: u64,
    /// Capture time of the frames, microseconds, on the frame source's clock.
    pub capture_us: u64,
    /// Our monotonic clock when the estimate was made, microseconds.
    pub made_us: u64,
    /// Our monotonic clock when the last frame of its group arrived, microseconds.
    pub arrival_us: u64,
    pub position: RoomPoint,
    pub covariance: Matrix3<f64>,
    pub velocity: RoomVelocity,
    pub velocity_covariance: Matrix3<f64>,
    /// Incremented whenever the estimate jumps (filter re-initialised after a loss).
    pub reset_epoch: u32,
    pub cameras: u8,
    /// With a constellation: the filtered attitude (and `position` is then the centre of
    /// gravity's, not a light's).
    pub attitude: Option<BodyAttitude>,
}

/// The attitude of a vehicle carrying a constellation, from the attitude filter, at the
/// estimate's capture time (predicted there, with the doubt it has then).
pub type BodyAttitude = super::attitude_filter::AttitudeState;

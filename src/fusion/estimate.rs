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
    /// gravity's, not a light's); predicted, not measured, in a [`FixKind::PositionOnly`] one.
    pub attitude: Option<BodyAttitude>,
    /// What the estimate was measured from.
    pub kind: FixKind,
}

/// What an estimate was measured from.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, serde::Serialize)]
#[serde(rename_all = "snake_case")]
pub enum FixKind {
    /// One light's rays (or one ray fused by the filter): the light's position.
    #[default]
    Light,
    /// A constellation's pose: the centre of gravity and the attitude, both measured.
    Pose,
    /// A constellation's centre of gravity from its rays and the predicted attitude, when no
    /// pose could be solved: the position is measured, the attitude only predicted (the link
    /// does not hand it to the autopilot as a measurement, [`crate::link::messages`]).
    PositionOnly,
}

impl FixKind {
    pub fn name(self) -> &'static str {
        match self {
            FixKind::Light => "light",
            FixKind::Pose => "pose",
            FixKind::PositionOnly => "position only",
        }
    }
}

/// The attitude of a vehicle carrying a constellation, from the attitude filter, at the
/// estimate's capture time (predicted there, with the doubt it has then).
pub type BodyAttitude = super::attitude_filter::AttitudeState;

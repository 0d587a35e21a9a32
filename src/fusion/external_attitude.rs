//! The autopilot's own attitude, as a constellation's second attitude source.
//!
//! An LED constellation whose LEDs crowd in a camera loses its pose for frames or seconds
//! (docs/rigid-body.md). The autopilot meanwhile holds its attitude on its gyros and
//! accelerometers, and streams it as MAVLink ATTITUDE (body FRD -> NED, with the body rates).
//! The link puts each ATTITUDE here, its time mapped onto the capture clock (with
//! `timestamps = "timesync"` through our TIMESYNC offset, with `"source"` as stamped, the
//! source sharing the autopilot's clock); the fuser reads the attitude at a group's capture
//! time: interpolated on the rotation group between the two samples around it (spherical
//! linear interpolation of the relative rotation), or, past the newest sample by at most
//! [`MAX_EXTRAPOLATION_US`], carried forward on that sample's body rates. Its doubt is the
//! configured sigma of the autopilot's attitude plus what the interpolation or extrapolation
//! cannot know: an angular acceleration `a` over the gap `dt` moves the attitude by up to
//! `a dt^2 / 2` (extrapolated) or `a h^2 / 8` (between samples `h` apart).

use std::collections::VecDeque;
use std::sync::Mutex;

use nalgebra::{Rotation3, Vector3};

/// Samples kept: about 2.5 s at the 50 Hz the link asks for.
const CAPACITY: usize = 128;
/// Largest time past the newest sample to carry the attitude forward, microseconds.
pub const MAX_EXTRAPOLATION_US: u64 = 100_000;
/// Largest gap between two samples to interpolate across, microseconds.
const MAX_INTERPOLATION_GAP_US: u64 = 200_000;

/// One ATTITUDE, on the capture clock.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct AttitudeSample {
    /// Its time on the capture clock, microseconds.
    pub t_us: u64,
    /// Body FRD -> room.
    pub body_to_room: Rotation3<f64>,
    /// Body rates (FRD, rad/s).
    pub rate_body: Vector3<f64>,
}

/// The autopilot's attitude at a capture time.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ExternalAttitude {
    /// Body FRD -> room.
    pub body_to_room: Rotation3<f64>,
    /// How far (microseconds) the nearest sample is from the asked time, or the gap
    /// interpolated across; with the angular acceleration this bounds the doubt the
    /// interpolation adds.
    pub gap_us: u64,
    /// Extrapolated beyond the newest sample (`true`) or interpolated between two.
    pub extrapolated: bool,
}

impl ExternalAttitude {
    /// The doubt the interpolation or extrapolation adds (rad, one sigma) under an angular
    /// acceleration of `accel` rad/s^2.
    pub fn gap_sigma(&self, accel: f64) -> f64 {
        let dt = self.gap_us as f64 * 1e-6;
        if self.extrapolated {
            accel * dt * dt / 2.0
        } else {
            accel * dt * dt / 8.0
        }
    }
}

/// The recent ATTITUDE samples, shared by the link (writing) and the fuser (reading).
#[derive(Debug, Default)]
pub struct AttitudeFeed {
    samples: Mutex<VecDeque<AttitudeSample>>,
}

impl AttitudeFeed {
    pub fn new() -> Self {
        Self::default()
    }

    /// Adds a sample. One older than the newest means the autopilot's clock restarted (a
    /// reboot) or the mapping moved: the older samples are forgotten.
    pub fn push(&self, s: AttitudeSample) {
        let finite = s.rate_body.iter().all(|v| v.is_finite())
            && s.body_to_room.matrix().iter().all(|v| v.is_finite());
        if !finite {
            return;
        }
        let Ok(mut q) = self.samples.lock() else {
            return;
        };
        if q.back().is_some_and(|b| s.t_us <= b.t_us) {
            q.clear();
        }
        if q.len() == CAPACITY {
            q.pop_front();
        }
        q.push_back(s);
    }

    /// The attitude at `t_us` (capture clock); `None` before the oldest sample, more than
    /// [`MAX_EXTRAPOLATION_US`] after the newest, or across a gap wider than 0.2 s.
    pub fn at(&self, t_us: u64) -> Option<ExternalAttitude> {
        let q = self.samples.lock().ok()?;
        let newest = q.back()?;
        if t_us >= newest.t_us {
            let dt_us = t_us - newest.t_us;
            if dt_us > MAX_EXTRAPOLATION_US {
                return None;
            }
            let dt = dt_us as f64 * 1e-6;
            // The body rates act on the right (body frame).
            let body_to_room = newest.body_to_room * Rotation3::new(newest.rate_body * dt);
            return Some(ExternalAttitude {
                body_to_room,
                gap_us: dt_us,
                extrapolated: true,
            });
        }
        // The first sample after t (q is sorted by time).
        let k = q.partition_point(|s| s.t_us <= t_us);
        if k == 0 {
            return None;
        }
        let (a, b) = (&q[k - 1], &q[k]);
        let h = b.t_us - a.t_us;
        if h > MAX_INTERPOLATION_GAP_US {
            return None;
        }
        let f = (t_us - a.t_us) as f64 / h as f64;
        let relative = a.body_to_room.inverse() * b.body_to_room;
        let body_to_room = a.body_to_room * Rotation3::new(relative.scaled_axis() * f);
        Some(ExternalAttitude {
            body_to_room,
            gap_us: h,
            extrapolated: false,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn yaw(deg: f64) -> Rotation3<f64> {
        Rotation3::from_euler_angles(0.0, 0.0, deg.to_radians())
    }

    fn sample(t_us: u64, deg: f64, rate_deg_s: f64) -> AttitudeSample {
        AttitudeSample {
            t_us,
            body_to_room: yaw(deg),
            rate_body: Vector3::new(0.0, 0.0, rate_deg_s.to_radians()),
        }
    }

    fn angle_deg(a: &Rotation3<f64>, b: &Rotation3<f64>) -> f64 {
        (a.inverse() * b).angle().to_degrees()
    }

    #[test]
    fn interpolates_between_samples_and_extrapolates_on_the_rates() {
        let f = AttitudeFeed::new();
        assert!(f.at(0).is_none());
        // 45 deg/s about the body's z axis, sampled at 50 Hz.
        for k in 0..10u64 {
            f.push(sample(k * 20_000, 0.9 * k as f64, 45.0));
        }
        let mid = f.at(30_000).unwrap();
        assert!(!mid.extrapolated);
        assert_eq!(mid.gap_us, 20_000);
        assert!(angle_deg(&mid.body_to_room, &yaw(1.35)) < 1e-9);
        // 40 ms past the newest (180 ms, 8.1 deg): 1.8 deg further on the rate.
        let ahead = f.at(220_000).unwrap();
        assert!(ahead.extrapolated);
        assert!(angle_deg(&ahead.body_to_room, &yaw(9.9)) < 1e-9);
        // Too far ahead, or before the oldest: nothing.
        assert!(f.at(180_000 + MAX_EXTRAPOLATION_US + 1).is_none());
        let g = AttitudeFeed::new();
        g.push(sample(1_000_000, 0.0, 0.0));
        assert!(g.at(999_999).is_none());
    }

    #[test]
    fn a_clock_that_goes_back_forgets_the_older_samples() {
        let f = AttitudeFeed::new();
        f.push(sample(5_000_000, 30.0, 0.0));
        f.push(sample(5_020_000, 30.0, 0.0));
        // The autopilot rebooted: its clock starts again.
        f.push(sample(100_000, -10.0, 0.0));
        assert!(f.at(5_010_000).is_none());
        let now = f.at(100_000).unwrap();
        assert!(angle_deg(&now.body_to_room, &yaw(-10.0)) < 1e-9);
    }

    #[test]
    fn samples_not_finite_are_refused() {
        let f = AttitudeFeed::new();
        let mut s = sample(0, 0.0, 0.0);
        s.rate_body.x = f64::NAN;
        f.push(s);
        assert!(f.at(0).is_none());
    }

    #[test]
    fn the_gap_sets_the_added_doubt() {
        let e = ExternalAttitude {
            body_to_room: yaw(0.0),
            gap_us: 20_000,
            extrapolated: true,
        };
        // 20 rad/s^2 over 20 ms: 4 mrad ahead, a quarter of it between samples.
        assert!((e.gap_sigma(20.0) - 0.004).abs() < 1e-12);
        let between = ExternalAttitude {
            extrapolated: false,
            ..e
        };
        assert!((between.gap_sigma(20.0) - 0.001).abs() < 1e-12);
    }
}

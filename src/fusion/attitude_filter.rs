//! Constant-angular-rate filter on the body's attitude (room frame).
//!
//! An error-state filter in the manner of the multiplicative extended Kalman filter (Markley,
//! "Attitude error representations for Kalman filtering", J. Guidance 26(2), 2003): the
//! attitude is a reference rotation `R_ref` (body FRD -> room) and a small rotation vector
//! `theta` on the left, `R = exp([theta]x) R_ref`; `theta` and the room-frame angular rate
//! `omega` follow the same white-acceleration constant-velocity model as the position
//! ([`super::PositionFilter`], which this reuses on `theta`), with the angular acceleration
//! noise `angular_accel_noise`. A measured attitude `R_m` enters as
//! `log(R_m R_ref^T)`. After each update `theta` is folded into `R_ref` and zeroed, so it
//! stays small through any number of turns.

use nalgebra::{Matrix3, Rotation3, Vector3};

use super::filter::{PositionFilter, Update};

/// The attitude filter.
#[derive(Debug, Clone)]
pub struct AttitudeFilter {
    inner: PositionFilter,
    reference: Rotation3<f64>,
}

impl AttitudeFilter {
    pub fn new(angular_accel_sigma: f64, gate_sigma: f64, max_gap_us: u64) -> Self {
        Self {
            inner: PositionFilter::new(angular_accel_sigma, gate_sigma, max_gap_us),
            reference: Rotation3::identity(),
        }
    }

    pub fn is_initialised(&self) -> bool {
        self.inner.is_initialised()
    }

    /// The time of the last accepted attitude, microseconds; `None` before the first.
    pub fn state_time_us(&self) -> Option<u64> {
        self.inner.state_time_us()
    }

    /// The filter's restarts so far.
    pub fn epoch(&self) -> u32 {
        self.inner.epoch()
    }

    /// Fuses a measured attitude (body FRD -> room) taken at `t_us`, with the covariance `r`
    /// of its small rotation on the left (room frame, rad^2).
    pub fn update(&mut self, t_us: u64, measured: &Rotation3<f64>, r: &Matrix3<f64>) -> Update {
        if !self.inner.is_initialised() {
            self.reference = *measured;
        }
        let z = (measured * self.reference.inverse()).scaled_axis();
        let u = self.inner.update(t_us, &z, r);
        self.fold();
        u
    }

    /// Moves `theta` into the reference.
    fn fold(&mut self) {
        let theta = self.inner.position();
        if theta.iter().all(|v| v.is_finite()) {
            self.reference = Rotation3::new(theta) * self.reference;
            self.inner.shift(&theta);
        }
    }

    /// Restarts on the next measurement.
    pub fn restart(&mut self) {
        self.inner.restart();
    }

    /// Body FRD -> room.
    pub fn attitude(&self) -> Rotation3<f64> {
        Rotation3::new(self.inner.position()) * self.reference
    }

    /// Covariance of the attitude's small rotation on the left, room frame, rad^2.
    pub fn attitude_covariance(&self) -> Matrix3<f64> {
        self.inner.position_covariance()
    }

    /// Angular rate, room frame, rad/s.
    pub fn rate(&self) -> Vector3<f64> {
        self.inner.velocity()
    }

    pub fn rate_covariance(&self) -> Matrix3<f64> {
        self.inner.velocity_covariance()
    }

    /// The attitude predicted to `t_us` (not stored).
    pub fn predicted(&self, t_us: u64) -> Rotation3<f64> {
        let (x, _) = self.inner.predicted(t_us);
        Rotation3::new(x.fixed_rows::<3>(0).into_owned()) * self.reference
    }

    /// The whole state predicted to `t_us` (not stored), with the doubt it has then: the
    /// attitude and the rate, and their covariances, as of `t_us` even when the last update
    /// was rejected or is older (a time at or before the last update gives the state as it is).
    pub fn state_at(&self, t_us: u64) -> AttitudeState {
        let (x, p) = self.inner.predicted(t_us);
        AttitudeState {
            body_to_room: Rotation3::new(x.fixed_rows::<3>(0).into_owned()) * self.reference,
            covariance: p.fixed_view::<3, 3>(0, 0).into_owned(),
            rate_room: x.fixed_rows::<3>(3).into_owned(),
            rate_covariance: p.fixed_view::<3, 3>(3, 3).into_owned(),
        }
    }
}

/// The attitude filter's state at one time ([`AttitudeFilter::state_at`]).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct AttitudeState {
    /// Body FRD -> room.
    pub body_to_room: Rotation3<f64>,
    /// Covariance of its small rotation on the left, room frame, rad^2.
    pub covariance: Matrix3<f64>,
    /// Angular rate, room frame, rad/s.
    pub rate_room: Vector3<f64>,
    /// Its covariance, room frame, (rad/s)^2.
    pub rate_covariance: Matrix3<f64>,
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::geometry::rotation::rotation_angle;

    #[test]
    fn follows_full_yaw_turns_and_estimates_the_rate() {
        let mut f = AttitudeFilter::new(5.0, 5.0, 500_000);
        let rate = Vector3::new(0.0, 0.0, 2.0); // rad/s about room Z: a turn in 3.1 s
        let tilt = Rotation3::from_euler_angles(0.1, -0.05, 0.0);
        let r = Matrix3::identity() * 1e-6;
        let mut worst: f64 = 0.0;
        for k in 0..400u64 {
            let t_us = k * 10_000;
            let truth = Rotation3::new(rate * (t_us as f64 * 1e-6)) * tilt;
            let u = f.update(t_us, &truth, &r);
            assert!(
                matches!(u, Update::Accepted | Update::Initialised),
                "{k}: {u:?}"
            );
            if k > 50 {
                worst = worst.max(rotation_angle(&(f.attitude() * truth.inverse())));
            }
        }
        // Four seconds: more than a full turn.
        assert!(worst < 1e-3, "worst {worst} rad");
        assert!((f.rate() - rate).norm() < 0.01, "{:?}", f.rate());
        assert!(f.attitude_covariance()[(2, 2)] < 1e-6);
        // A 90-degree jump is an outlier, not followed.
        let t = 400 * 10_000;
        let jump = Rotation3::new(Vector3::z() * 1.57) * f.predicted(t);
        assert!(matches!(f.update(t, &jump, &r), Update::Rejected { .. }));
        // After the rejected update, the state for that time is predicted there, with the
        // doubt that 10 ms without a measurement adds, not the last accepted one as it was.
        let last = 399 * 10_000;
        let then = f.state_at(last);
        let now = f.state_at(t);
        let truth = Rotation3::new(rate * (t as f64 * 1e-6)) * tilt;
        assert!(rotation_angle(&(now.body_to_room * truth.inverse())) < 1e-3);
        assert!(
            rotation_angle(&(then.body_to_room * truth.inverse())) > 0.015,
            "the last accepted attitude is 20 mrad behind"
        );
        assert!(now.covariance[(2, 2)] > then.covariance[(2, 2)]);
        assert!(now.rate_covariance[(2, 2)] > then.rate_covariance[(2, 2)]);
        assert_eq!(then.body_to_room, f.attitude());
        assert_eq!(then.rate_covariance, f.rate_covariance());
    }
}

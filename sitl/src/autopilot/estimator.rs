//! Position, velocity and accelerometer-bias Kalman filter (room frame), IMU-driven, with
//! delayed vision fusion.
//!
//! State `x = [p, v, b]`: `p' = p + v dt + a dt^2/2`, `v' = v + a dt` with `a = R (f - b) - g`
//! from the IMU specific force `f` and the AHRS attitude `R`. Every step is kept for
//! [`HISTORY_S`] seconds; a vision position taken at time `t_m` (its capture time, carried by
//! the message's timestamp) is fused at `t_m` and the stored steps after it are replayed, the
//! standard way to handle a measurement delay exactly in a linear filter.

use std::collections::VecDeque;

use nalgebra::{Matrix3, Rotation3, SMatrix, SVector, Vector3};

use crate::trajectory::G;

type V9 = SVector<f64, 9>;
type M9 = SMatrix<f64, 9, 9>;

/// How long steps are kept for delayed fusion, seconds.
pub const HISTORY_S: f64 = 0.5;

/// The smallest position sigma a real autopilot fuses, metres, so that the built-in one does
/// what they do with our covariance: PX4's EKF2 fuses each axis's variance floored at
/// max(EKF2_EVP_NOISE^2, 1 cm^2), ArduPilot's EKF3 one error floored at VISO_POS_M_NSE, both
/// 0.01 m with the README's settings (ev_pos_control.cpp, AP_VisualOdom_MAV.cpp).
pub const VISION_SIGMA_FLOOR_M: f64 = 0.01;

#[derive(Debug, Clone, Copy)]
struct Step {
    t_us: u64,
    dt: f64,
    f: Vector3<f64>,
    r: Rotation3<f64>,
    /// State and covariance after this step.
    x: V9,
    p: M9,
}

/// The estimator.
#[derive(Debug, Clone)]
pub struct Estimator {
    x: V9,
    p: M9,
    t_us: u64,
    accel_noise: f64,
    bias_walk: f64,
    history: VecDeque<Step>,
    pub fused: u64,
    pub rejected: u64,
    pub last_vision_us: Option<u64>,
}

fn transition(dt: f64, r: &Rotation3<f64>) -> M9 {
    let mut f = M9::identity();
    let i = Matrix3::identity();
    f.fixed_view_mut::<3, 3>(0, 3).copy_from(&(i * dt));
    f.fixed_view_mut::<3, 3>(0, 6)
        .copy_from(&(-r.matrix() * (dt * dt / 2.0)));
    f.fixed_view_mut::<3, 3>(3, 6)
        .copy_from(&(-r.matrix() * dt));
    f
}

impl Estimator {
    pub fn new(p0: Vector3<f64>, t_us: u64) -> Self {
        let mut x = V9::zeros();
        x.fixed_rows_mut::<3>(0).copy_from(&p0);
        let mut p = M9::zeros();
        for k in 0..3 {
            p[(k, k)] = 1.0;
            p[(3 + k, 3 + k)] = 0.25;
            p[(6 + k, 6 + k)] = 0.01;
        }
        Self {
            x,
            p,
            t_us,
            accel_noise: 0.3,
            bias_walk: 1e-3,
            history: VecDeque::new(),
            fused: 0,
            rejected: 0,
            last_vision_us: None,
        }
    }

    fn propagate(
        x: &V9,
        p: &M9,
        f: &Vector3<f64>,
        r: &Rotation3<f64>,
        dt: f64,
        qa: f64,
        qb: f64,
    ) -> (V9, M9) {
        let b = x.fixed_rows::<3>(6).into_owned();
        let a = r * (f - b) - Vector3::new(0.0, 0.0, G);
        let mut nx = *x;
        let pos = x.fixed_rows::<3>(0) + x.fixed_rows::<3>(3) * dt + a * (dt * dt / 2.0);
        let vel = x.fixed_rows::<3>(3) + a * dt;
        nx.fixed_rows_mut::<3>(0).copy_from(&pos);
        nx.fixed_rows_mut::<3>(3).copy_from(&vel);
        let fm = transition(dt, r);
        let mut q = M9::zeros();
        for k in 0..3 {
            let s = qa * qa;
            q[(k, k)] = s * dt.powi(3) / 3.0;
            q[(k, 3 + k)] = s * dt * dt / 2.0;
            q[(3 + k, k)] = s * dt * dt / 2.0;
            q[(3 + k, 3 + k)] = s * dt;
            q[(6 + k, 6 + k)] = qb * qb * dt;
        }
        (nx, fm * p * fm.transpose() + q)
    }

    /// One IMU step ending at `t_us`.
    pub fn predict(&mut self, t_us: u64, f: &Vector3<f64>, r: &Rotation3<f64>) {
        let dt = t_us.saturating_sub(self.t_us) as f64 * 1e-6;
        if dt <= 0.0 {
            return;
        }
        let (x, p) = Self::propagate(&self.x, &self.p, f, r, dt, self.accel_noise, self.bias_walk);
        self.x = x;
        self.p = p;
        self.t_us = t_us;
        self.history.push_back(Step {
            t_us,
            dt,
            f: *f,
            r: *r,
            x,
            p,
        });
        let keep = (HISTORY_S * 1e6) as u64;
        while self
            .history
            .front()
            .is_some_and(|s| t_us.saturating_sub(s.t_us) > keep)
        {
            self.history.pop_front();
        }
    }

    /// Fuses a vision position taken at `t_us` with covariance `r`; returns whether it was used.
    pub fn fuse_position(&mut self, t_us: u64, z: &Vector3<f64>, r: &Matrix3<f64>) -> bool {
        // As EKF2 does: each axis's variance, floored, without the cross terms.
        let floor = VISION_SIGMA_FLOOR_M * VISION_SIGMA_FLOOR_M;
        let r = &Matrix3::from_diagonal(&r.diagonal().map(|v| v.max(floor)));
        // The last stored step at or before the measurement.
        let Some(k) = self.history.iter().rposition(|s| s.t_us <= t_us) else {
            self.rejected += 1;
            return false;
        };
        let (mut x, mut p) = (self.history[k].x, self.history[k].p);
        let mut h = SMatrix::<f64, 3, 9>::zeros();
        h.fixed_view_mut::<3, 3>(0, 0)
            .copy_from(&Matrix3::identity());
        let innov = z - h * x;
        let s = h * p * h.transpose() + r;
        let Some(si) = s.try_inverse() else {
            self.rejected += 1;
            return false;
        };
        // Gate at 5 sigma (chi-square with 3 dof).
        if innov.dot(&(si * innov)) > 25.0 && self.fused > 10 {
            self.rejected += 1;
            return false;
        }
        let kg = p * h.transpose() * si;
        x += kg * innov;
        let ikh = M9::identity() - kg * h;
        p = ikh * p * ikh.transpose() + kg * r * kg.transpose();
        self.history[k].x = x;
        self.history[k].p = p;
        for j in (k + 1)..self.history.len() {
            let st = self.history[j];
            let (nx, np) = Self::propagate(
                &x,
                &p,
                &st.f,
                &st.r,
                st.dt,
                self.accel_noise,
                self.bias_walk,
            );
            x = nx;
            p = np;
            self.history[j].x = x;
            self.history[j].p = p;
        }
        self.x = x;
        self.p = p;
        self.fused += 1;
        self.last_vision_us = Some(t_us);
        true
    }

    pub fn position(&self) -> Vector3<f64> {
        self.x.fixed_rows::<3>(0).into_owned()
    }

    pub fn velocity(&self) -> Vector3<f64> {
        self.x.fixed_rows::<3>(3).into_owned()
    }

    /// The position's covariance, room frame.
    pub fn position_covariance(&self) -> Matrix3<f64> {
        self.p.fixed_view::<3, 3>(0, 0).into_owned()
    }

    pub fn accel_bias(&self) -> Vector3<f64> {
        self.x.fixed_rows::<3>(6).into_owned()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn delayed_measurements_are_fused_at_their_time() {
        // At rest, level, with a biased accelerometer and vision 60 ms late, for 40 s: with the
        // process noise covering attitude errors the bias is learnt over tens of seconds.
        let bias = Vector3::new(0.05, -0.03, 0.02);
        let mut e = Estimator::new(Vector3::new(0.3, 0.0, 1.0), 0);
        let r = Rotation3::identity();
        let truth = Vector3::new(0.0, 0.0, 1.0);
        let dt_us = 1667u64;
        let mut t = 0u64;
        for k in 0..24000u64 {
            t += dt_us;
            e.predict(t, &(Vector3::new(0.0, 0.0, G) + bias), &r);
            if k % 20 == 0 && t > 60_000 {
                e.fuse_position(t - 60_000, &truth, &(Matrix3::identity() * 1e-6));
            }
        }
        assert!(
            (e.position() - truth).norm() < 2e-3,
            "{:?} fused {} rejected {}",
            e.position(),
            e.fused,
            e.rejected
        );
        assert!(e.velocity().norm() < 5e-3);
        // Learnt to within a quarter (its time constant is about 20 s at this process noise).
        assert!(
            (e.accel_bias() - bias).norm() < 0.25 * bias.norm(),
            "{:?}",
            e.accel_bias()
        );
    }

    #[test]
    fn a_fix_is_fused_no_tighter_than_a_real_autopilot_would() {
        // A micrometre sigma must not make the built-in autopilot more certain than the 1 cm a
        // real one allows itself: with a 1 m prior, one fix leaves about (1 cm)^2.
        let mut e = Estimator::new(Vector3::zeros(), 0);
        e.predict(10_000, &Vector3::new(0.0, 0.0, G), &Rotation3::identity());
        let tiny = Matrix3::identity() * 1e-12;
        assert!(e.fuse_position(10_000, &Vector3::new(0.01, 0.0, 1.0), &tiny));
        let p = e.position_covariance();
        let floor = VISION_SIGMA_FLOOR_M * VISION_SIGMA_FLOOR_M;
        for k in 0..3 {
            assert!(
                p[(k, k)] > 0.9 * floor && p[(k, k)] < floor,
                "axis {k}: {}",
                p[(k, k)]
            );
        }
    }
}

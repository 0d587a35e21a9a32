//! Constant-velocity Kalman filter on the light's position (room frame).
//!
//! State `[p, v]` (6), white-acceleration process noise of spectral density `q = sigma_a^2`:
//! over `dt` the process covariance is `q [[dt^3/3 I, dt^2/2 I], [dt^2/2 I, dt I]]` (Bar-Shalom,
//! Li and Kirubarajan, "Estimation with Applications to Tracking and Navigation", 6.2). The
//! measurement is the triangulated position with its covariance. A fix further than the gate
//! (Mahalanobis distance) from the prediction is rejected; after several rejections in a row,
//! or a gap longer than `max_gap_us`, the filter re-initialises on the next fix and its epoch
//! (sent as MAVLink's reset_counter) increments. A fix older than the state is dropped and
//! reported as [`Update::OutOfOrder`]; one older by more than `max_gap_us` means the source's
//! clock restarted, and the filter re-initialises on it rather than wait for the old time.

use nalgebra::{Const, DimMin, Matrix3, Matrix3x6, Matrix6, SMatrix, SVector, Vector3, Vector6};

/// Rejections in a row after which the filter restarts on the next fix.
const MAX_REJECTIONS: u32 = 5;
/// Initial velocity variance, (m/s)^2.
const INITIAL_VEL_VAR: f64 = 1.0;

/// The filter's answer to a fix.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Update {
    Accepted,
    /// First fix, or a restart.
    Initialised,
    Rejected {
        mahalanobis: f64,
    },
    /// Older than the state (within `max_gap_us`): dropped, the state is not rewound.
    OutOfOrder,
}

#[derive(Debug, Clone)]
pub struct PositionFilter {
    accel_sigma: f64,
    gate: f64,
    max_gap_us: u64,
    x: Vector6<f64>,
    p: Matrix6<f64>,
    t_us: Option<u64>,
    rejections: u32,
    epoch: u32,
}

impl PositionFilter {
    pub fn new(accel_sigma: f64, gate_sigma: f64, max_gap_us: u64) -> Self {
        Self {
            accel_sigma,
            gate: gate_sigma,
            max_gap_us,
            x: Vector6::zeros(),
            p: Matrix6::identity(),
            t_us: None,
            rejections: 0,
            epoch: 0,
        }
    }

    pub fn epoch(&self) -> u32 {
        self.epoch
    }

    /// The longest gap the state bridges, microseconds.
    pub fn max_gap_us(&self) -> u64 {
        self.max_gap_us
    }

    pub fn is_initialised(&self) -> bool {
        self.t_us.is_some()
    }

    /// The time of the state (its last update), microseconds; `None` before the first.
    pub fn state_time_us(&self) -> Option<u64> {
        self.t_us
    }

    fn initialise(&mut self, t_us: u64, z: &Vector3<f64>, r: &Matrix3<f64>) {
        self.x = Vector6::new(z.x, z.y, z.z, 0.0, 0.0, 0.0);
        self.p = Matrix6::zeros();
        self.p.fixed_view_mut::<3, 3>(0, 0).copy_from(r);
        self.p
            .fixed_view_mut::<3, 3>(3, 3)
            .copy_from(&(Matrix3::identity() * INITIAL_VEL_VAR));
        if self.t_us.is_some() || self.epoch > 0 || self.rejections > 0 {
            self.epoch += 1;
        }
        self.t_us = Some(t_us);
        self.rejections = 0;
    }

    /// State and covariance predicted to `t_us` (not stored).
    pub fn predicted(&self, t_us: u64) -> (Vector6<f64>, Matrix6<f64>) {
        let Some(t0) = self.t_us else {
            return (self.x, self.p);
        };
        let dt = (t_us.saturating_sub(t0)) as f64 * 1e-6;
        let mut f = Matrix6::identity();
        f.fixed_view_mut::<3, 3>(0, 3)
            .copy_from(&(Matrix3::identity() * dt));
        let q = self.accel_sigma * self.accel_sigma;
        let i = Matrix3::identity();
        let mut qm = Matrix6::zeros();
        qm.fixed_view_mut::<3, 3>(0, 0)
            .copy_from(&(i * (q * dt.powi(3) / 3.0)));
        qm.fixed_view_mut::<3, 3>(0, 3)
            .copy_from(&(i * (q * dt * dt / 2.0)));
        qm.fixed_view_mut::<3, 3>(3, 0)
            .copy_from(&(i * (q * dt * dt / 2.0)));
        qm.fixed_view_mut::<3, 3>(3, 3).copy_from(&(i * (q * dt)));
        (f * self.x, f * self.p * f.transpose() + qm)
    }

    /// Fuses a position fix taken at `t_us` with covariance `r`.
    pub fn update(&mut self, t_us: u64, z: &Vector3<f64>, r: &Matrix3<f64>) -> Update {
        let Some(t0) = self.t_us else {
            self.initialise(t_us, z, r);
            return Update::Initialised;
        };
        if t_us < t0 {
            if t0 - t_us <= self.max_gap_us {
                return Update::OutOfOrder;
            }
            // The clock went back further than any reordering: a restarted source.
            self.initialise(t_us, z, r);
            return Update::Initialised;
        }
        if t_us - t0 > self.max_gap_us || self.rejections >= MAX_REJECTIONS {
            self.initialise(t_us, z, r);
            return Update::Initialised;
        }
        let (x, p) = self.predicted(t_us);
        let h = Matrix3x6::new(
            1.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0,
            0.0,
        );
        let innov = z - h * x;
        self.correct(t_us, x, p, &h, &innov, r)
    }

    /// Fuses a single ray (a camera not triggered with the others): the position lies on the
    /// line through `origin` along the unit `dir`, a linear constraint on the two axes across
    /// the ray, with noise `sigma` (radians) times the predicted range. Needs an initialised,
    /// recent state.
    pub fn update_ray(
        &mut self,
        t_us: u64,
        origin: &Vector3<f64>,
        dir: &Vector3<f64>,
        sigma: f64,
    ) -> Update {
        let Some(t0) = self.t_us else {
            return Update::Rejected {
                mahalanobis: f64::NAN,
            };
        };
        if t_us < t0 {
            return Update::OutOfOrder;
        }
        if t_us - t0 > self.max_gap_us {
            return Update::Rejected {
                mahalanobis: f64::NAN,
            };
        }
        let (x, p) = self.predicted(t_us);
        let pos = x.fixed_rows::<3>(0).into_owned();
        let range = (pos - origin).dot(dir);
        if range <= 0.0 {
            return Update::Rejected {
                mahalanobis: f64::NAN,
            };
        }
        let (e1, e2) = crate::geometry::math::tangent_basis(dir);
        let mut h = nalgebra::Matrix2x6::zeros();
        for k in 0..3 {
            h[(0, k)] = e1[k];
            h[(1, k)] = e2[k];
        }
        // z = 0: the perpendicular offset of the predicted position from the ray.
        let off = pos - origin;
        let innov = -nalgebra::Vector2::new(e1.dot(&off), e2.dot(&off));
        let r = nalgebra::Matrix2::identity() * (sigma * range).powi(2);
        self.correct(t_us, x, p, &h, &innov, &r)
    }

    /// The Kalman correction shared by every measurement: gate on the Mahalanobis distance of
    /// the innovation, then update the predicted state `(x, p)` at `t_us` (Joseph form, which
    /// keeps P symmetric and positive).
    fn correct<const M: usize>(
        &mut self,
        t_us: u64,
        x: Vector6<f64>,
        p: Matrix6<f64>,
        h: &SMatrix<f64, M, 6>,
        innov: &SVector<f64, M>,
        r: &SMatrix<f64, M, M>,
    ) -> Update
    where
        Const<M>: DimMin<Const<M>, Output = Const<M>>,
    {
        let s = h * p * h.transpose() + r;
        let Some(s_inv) = s.try_inverse() else {
            return Update::Rejected {
                mahalanobis: f64::NAN,
            };
        };
        let d2 = innov.dot(&(s_inv * innov));
        if !(d2.is_finite() && d2 <= self.gate * self.gate) {
            self.rejections += 1;
            return Update::Rejected {
                mahalanobis: d2.sqrt(),
            };
        }
        let k = p * h.transpose() * s_inv;
        self.x = x + k * innov;
        let ikh = Matrix6::identity() - k * h;
        self.p = ikh * p * ikh.transpose() + k * r * k.transpose();
        self.t_us = Some(t_us);
        self.rejections = 0;
        Update::Accepted
    }

    /// Moves the state's origin by `d`: the position becomes `position - d` (the covariance is
    /// unchanged). The attitude filter folds its small rotation into its reference this way.
    pub fn shift(&mut self, d: &Vector3<f64>) {
        for k in 0..3 {
            self.x[k] -= d[k];
        }
    }

    /// Restarts on the next fix, with a new epoch.
    pub fn restart(&mut self) {
        if self.t_us.is_some() {
            self.rejections = MAX_REJECTIONS;
        }
    }

    pub fn position(&self) -> Vector3<f64> {
        self.x.fixed_rows::<3>(0).into_owned()
    }

    pub fn velocity(&self) -> Vector3<f64> {
        self.x.fixed_rows::<3>(3).into_owned()
    }

    pub fn position_covariance(&self) -> Matrix3<f64> {
        self.p.fixed_view::<3, 3>(0, 0).into_owned()
    }

    pub fn velocity_covariance(&self) -> Matrix3<f64> {
        self.p.fixed_view::<3, 3>(3, 3).into_owned()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn single_rays_from_unsynchronised_cameras_keep_the_track() {
        // Two cameras 90 degrees apart, alternating every 16.7 ms; the point moves at 0.5 m/s.
        let cams = [Vector3::new(-3.0, 0.0, 1.0), Vector3::new(0.0, -3.0, 1.0)];
        let v = Vector3::new(0.3, 0.4, 0.0);
        let truth = |t: f64| Vector3::new(0.0, 0.0, 1.0) + v * t;
        let mut f = PositionFilter::new(2.0, 5.0, 500_000);
        f.update(0, &truth(0.0), &(Matrix3::identity() * 1e-4));
        let mut worst = 0.0f64;
        for k in 1..120u64 {
            let t_us = k * 16_667;
            let t = t_us as f64 * 1e-6;
            let c = cams[(k % 2) as usize];
            let d = (truth(t) - c).normalize();
            assert_eq!(
                f.update_ray(t_us, &c, &d, 1e-4),
                Update::Accepted,
                "ray {k}"
            );
            if k > 30 {
                worst = worst.max((f.position() - truth(t)).norm());
            }
        }
        assert!(worst < 2e-3, "worst {worst} m");
        assert!((f.velocity() - v).norm() < 0.02, "{:?}", f.velocity());
        // Without a state there is nothing to update.
        let mut g = PositionFilter::new(2.0, 5.0, 500_000);
        assert!(matches!(
            g.update_ray(0, &cams[0], &Vector3::x(), 1e-4),
            Update::Rejected { .. }
        ));
    }

    #[test]
    fn tracks_constant_velocity_and_rejects_outliers() {
        let mut f = PositionFilter::new(1.0, 5.0, 500_000);
        let r = Matrix3::identity() * 1e-6;
        let v = Vector3::new(0.5, -0.2, 0.1);
        assert_eq!(f.update(0, &Vector3::zeros(), &r), Update::Initialised);
        for k in 1..=60u64 {
            let t = k * 33_333;
            let z = v * (t as f64 * 1e-6);
            assert_eq!(f.update(t, &z, &r), Update::Accepted);
        }
        assert!((f.velocity() - v).norm() < 0.02, "{:?}", f.velocity());
        // A 1 m jump is an outlier.
        let t = 61 * 33_333;
        let z = v * (t as f64 * 1e-6) + Vector3::new(1.0, 0.0, 0.0);
        assert!(matches!(f.update(t, &z, &r), Update::Rejected { .. }));
        assert_eq!(f.epoch(), 0);
        // A long gap restarts the filter and bumps the epoch.
        assert_eq!(f.update(t + 2_000_000, &z, &r), Update::Initialised);
        assert_eq!(f.epoch(), 1);
        let c = f.position_covariance();
        assert!((c - c.transpose()).norm() < 1e-18);
    }

    #[test]
    fn a_source_clock_that_restarts_lower_restarts_the_filter() {
        let mut f = PositionFilter::new(1.0, 5.0, 500_000);
        let r = Matrix3::identity() * 1e-6;
        let t0 = 10_000_000;
        assert_eq!(f.update(t0, &Vector3::zeros(), &r), Update::Initialised);
        assert_eq!(
            f.update(t0 + 33_333, &Vector3::zeros(), &r),
            Update::Accepted
        );
        // A little older: reordered, dropped, counted by the caller.
        assert_eq!(
            f.update(t0 + 10_000, &Vector3::zeros(), &r),
            Update::OutOfOrder
        );
        // Far older: the clock restarted; the filter follows at once, with a new epoch.
        assert_eq!(f.update(1_000, &Vector3::zeros(), &r), Update::Initialised);
        assert_eq!(f.epoch(), 1);
        assert_eq!(f.update(34_333, &Vector3::zeros(), &r), Update::Accepted);
    }
}

//! Pinhole camera with radial-tangential (Brown-Conrady) distortion, OpenCV's default model.
//!
//! Brown, "Decentering distortion of lenses", 1966, as used by OpenCV's `projectPoints` with
//! coefficients `(k1, k2, p1, p2, k3)`:
//! `x_d = x (1 + k1 r^2 + k2 r^4 + k3 r^6) + 2 p1 x y + p2 (r^2 + 2 x^2)`,
//! `y_d = y (1 + k1 r^2 + k2 r^4 + k3 r^6) + p1 (r^2 + 2 y^2) + 2 p2 x y`, on `(x, y) = (X/Z, Y/Z)`.
//! Only the front half-space projects. Undistortion is a Newton iteration on the 2x2 system
//! (not OpenCV's fixed-point loop), with a convergence check; the valid region is the disc where
//! the radial part `r (1 + k1 r^2 + k2 r^4 + k3 r^6)` still increases.

use nalgebra::{Matrix2, Matrix2x3, Vector2, Vector3};
use serde::{Deserialize, Serialize};

use super::{check_param, CameraError, Intrinsics, LensModel};
use crate::geometry::{CamDir, CamPoint, Pixel};

const MODEL: &str = "pinhole_radtan";
const MAX_NEWTON: usize = 30;
const NEWTON_TOL: f64 = 1e-14;
/// Largest normalised radius considered (about 84 degrees off axis).
const R_CAP: f64 = 10.0;

/// The parameters as written in files; validated into [`RadTan`].
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RadTanParams {
    pub fx: f64,
    pub fy: f64,
    pub cx: f64,
    pub cy: f64,
    pub k1: f64,
    pub k2: f64,
    pub p1: f64,
    pub p2: f64,
    #[serde(default)]
    pub k3: f64,
}

/// Pinhole lens with radial-tangential distortion.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(try_from = "RadTanParams", into = "RadTanParams")]
pub struct RadTan {
    intr: Intrinsics,
    k1: f64,
    k2: f64,
    k3: f64,
    p1: f64,
    p2: f64,
    /// Largest normalised radius where the radial distortion is monotonic.
    r_max: f64,
}

impl TryFrom<RadTanParams> for RadTan {
    type Error = CameraError;
    fn try_from(p: RadTanParams) -> Result<Self, CameraError> {
        Self::new(
            Intrinsics {
                fx: p.fx,
                fy: p.fy,
                cx: p.cx,
                cy: p.cy,
            },
            [p.k1, p.k2, p.p1, p.p2, p.k3],
        )
    }
}

impl From<RadTan> for RadTanParams {
    fn from(m: RadTan) -> Self {
        Self {
            fx: m.intr.fx,
            fy: m.intr.fy,
            cx: m.intr.cx,
            cy: m.intr.cy,
            k1: m.k1,
            k2: m.k2,
            p1: m.p1,
            p2: m.p2,
            k3: m.k3,
        }
    }
}

impl RadTan {
    /// `dist` in OpenCV's order: `[k1, k2, p1, p2, k3]`.
    pub fn new(intr: Intrinsics, dist: [f64; 5]) -> Result<Self, CameraError> {
        intr.validate(MODEL)?;
        for (field, v) in ["k1", "k2", "p1", "p2", "k3"].into_iter().zip(dist) {
            check_param(MODEL, field, v, false)?;
        }
        let [k1, k2, p1, p2, k3] = dist;
        // d/dr [r (1 + k1 r^2 + k2 r^4 + k3 r^6)] = 1 + 3 k1 r^2 + 5 k2 r^4 + 7 k3 r^6.
        let deriv = |r: f64| {
            let r2 = r * r;
            1.0 + r2 * (3.0 * k1 + r2 * (5.0 * k2 + r2 * 7.0 * k3))
        };
        const STEPS: usize = 10_000;
        let mut r_max = R_CAP;
        for i in 1..=STEPS {
            let r = R_CAP * i as f64 / STEPS as f64;
            if deriv(r) <= 0.0 {
                r_max = R_CAP * (i - 1) as f64 / STEPS as f64;
                break;
            }
        }
        Ok(Self {
            intr,
            k1,
            k2,
            k3,
            p1,
            p2,
            r_max,
        })
    }

    /// OpenCV's order: `[k1, k2, p1, p2, k3]`.
    pub fn distortion(&self) -> [f64; 5] {
        [self.k1, self.k2, self.p1, self.p2, self.k3]
    }

    /// Distorts normalised coordinates; returns them with the 2x2 Jacobian.
    fn distort(&self, x: f64, y: f64) -> (Vector2<f64>, Matrix2<f64>) {
        let r2 = x * x + y * y;
        let radial = 1.0 + r2 * (self.k1 + r2 * (self.k2 + r2 * self.k3));
        let g = 2.0 * self.k1 + r2 * (4.0 * self.k2 + r2 * 6.0 * self.k3);
        let (p1, p2) = (self.p1, self.p2);
        let xd = x * radial + 2.0 * p1 * x * y + p2 * (r2 + 2.0 * x * x);
        let yd = y * radial + p1 * (r2 + 2.0 * y * y) + 2.0 * p2 * x * y;
        let cross = g * x * y + 2.0 * p1 * x + 2.0 * p2 * y;
        let j = Matrix2::new(
            radial + g * x * x + 2.0 * p1 * y + 6.0 * p2 * x,
            cross,
            cross,
            radial + g * y * y + 6.0 * p1 * y + 2.0 * p2 * x,
        );
        (Vector2::new(xd, yd), j)
    }
}

impl LensModel for RadTan {
    fn project(&self, p: &CamPoint) -> Option<Pixel> {
        self.project_with_jacobian(p).map(|(px, _)| px)
    }

    fn unproject(&self, px: &Pixel) -> Option<CamDir> {
        let (mx, my) = self.intr.normalise(px);
        if !(mx.is_finite() && my.is_finite()) {
            return None;
        }
        let target = Vector2::new(mx, my);
        let mut q = target;
        for _ in 0..MAX_NEWTON {
            let (d, j) = self.distort(q.x, q.y);
            let f = d - target;
            if f.norm() <= NEWTON_TOL {
                break;
            }
            let step = j.try_inverse()? * f;
            q -= step;
            if !(q.x.is_finite() && q.y.is_finite()) || q.norm() > self.r_max {
                return None;
            }
        }
        let (d, _) = self.distort(q.x, q.y);
        if (d - target).norm() > 1e-10 || q.norm() > self.r_max {
            return None;
        }
        CamDir::new_normalize(Vector3::new(q.x, q.y, 1.0))
    }

    fn project_with_jacobian(&self, p: &CamPoint) -> Option<(Pixel, Matrix2x3<f64>)> {
        let (x, y, z) = (p.0.x, p.0.y, p.0.z);
        if !(z > 0.0 && z.is_finite()) {
            return None;
        }
        let (a, b) = (x / z, y / z);
        if a.hypot(b) > self.r_max {
            return None;
        }
        let (d, jd) = self.distort(a, b);
        let jn = Matrix2x3::new(1.0 / z, 0.0, -a / z, 0.0, 1.0 / z, -b / z);
        let jf = Matrix2::new(self.intr.fx, 0.0, 0.0, self.intr.fy);
        Some((self.intr.pixel_from_normalised(d.x, d.y), jf * jd * jn))
    }

    fn max_angle(&self) -> f64 {
        self.r_max.atan()
    }

    fn intrinsics(&self) -> Intrinsics {
        self.intr
    }

    fn scaled(&self, sx: f64, sy: f64) -> Self {
        Self {
            intr: self.intr.scaled(sx, sy),
            ..*self
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn no_distortion_is_a_plain_pinhole() {
        let m = RadTan::new(
            Intrinsics {
                fx: 500.0,
                fy: 500.0,
                cx: 320.0,
                cy: 240.0,
            },
            [0.0; 5],
        )
        .unwrap();
        let px = m.project(&CamPoint::new(0.1, 0.2, 2.0)).unwrap();
        assert!((px.u - 345.0).abs() < 1e-12 && (px.v - 290.0).abs() < 1e-12);
        assert!(m.project(&CamPoint::new(0.1, 0.2, -2.0)).is_none());
    }

    #[test]
    fn barrel_distortion_limits_the_valid_radius() {
        let m = RadTan::new(
            Intrinsics {
                fx: 500.0,
                fy: 500.0,
                cx: 320.0,
                cy: 240.0,
            },
            [-0.3, 0.0, 0.0, 0.0, 0.0],
        )
        .unwrap();
        // 1 - 0.9 r^2 = 0 at r = 1.054.
        assert!((m.max_angle().tan() - (1.0f64 / 0.9).sqrt()).abs() < 1e-3);
        assert!(m.project(&CamPoint::new(1.2, 0.0, 1.0)).is_none());
    }
}

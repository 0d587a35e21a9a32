//! Kannala-Brandt fisheye model with four radial terms (OpenCV `cv::fisheye`'s k1..k4).
//!
//! Kannala and Brandt, "A generic camera model and calibration method for conventional,
//! wide-angle, and fish-eye lenses", IEEE TPAMI 28(8), 2006:
//! `theta_d = theta (1 + k1 theta^2 + k2 theta^4 + k3 theta^6 + k4 theta^8)` and
//! `(u, v) = (fx theta_d x / r + cx, fy theta_d y / r + cy)` with `r = sqrt(x^2 + y^2)`.
//!
//! Unlike OpenCV, which computes `theta = atan(r / z)` and so only images the front half-space,
//! `theta = atan2(r, z)` here: rays up to `theta_max` work, where `theta_max` is the first angle
//! at which the polynomial stops increasing (or pi). Unprojection solves the polynomial by a
//! safeguarded Newton iteration inside `[0, theta_max]` and checks that it converged.

use nalgebra::Matrix2x3;
use serde::{Deserialize, Serialize};

use super::{check_param, CameraError, Intrinsics, LensModel};
use crate::geometry::{CamDir, CamPoint, Pixel};

const MODEL: &str = "kannala_brandt";
/// Below this ratio r / |p| the on-axis series replaces the general formulas.
const ON_AXIS: f64 = 1e-7;
/// Newton iterations allowed when inverting the polynomial.
const MAX_NEWTON: usize = 50;
/// Residual of the polynomial (radians of theta_d) accepted as converged.
const NEWTON_TOL: f64 = 1e-13;

/// The parameters as written in files; validated into [`KannalaBrandt`].
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct KannalaBrandtParams {
    pub fx: f64,
    pub fy: f64,
    pub cx: f64,
    pub cy: f64,
    /// `[k1, k2, k3, k4]`.
    pub k: [f64; 4],
}

/// Kannala-Brandt fisheye lens.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(try_from = "KannalaBrandtParams", into = "KannalaBrandtParams")]
pub struct KannalaBrandt {
    intr: Intrinsics,
    k: [f64; 4],
    theta_max: f64,
}

impl TryFrom<KannalaBrandtParams> for KannalaBrandt {
    type Error = CameraError;
    fn try_from(p: KannalaBrandtParams) -> Result<Self, CameraError> {
        Self::new(
            Intrinsics {
                fx: p.fx,
                fy: p.fy,
                cx: p.cx,
                cy: p.cy,
            },
            p.k,
        )
    }
}

impl From<KannalaBrandt> for KannalaBrandtParams {
    fn from(m: KannalaBrandt) -> Self {
        Self {
            fx: m.intr.fx,
            fy: m.intr.fy,
            cx: m.intr.cx,
            cy: m.intr.cy,
            k: m.k,
        }
    }
}

impl KannalaBrandt {
    pub fn new(intr: Intrinsics, k: [f64; 4]) -> Result<Self, CameraError> {
        intr.validate(MODEL)?;
        for (field, v) in ["k[0]", "k[1]", "k[2]", "k[3]"].into_iter().zip(k) {
            check_param(MODEL, field, v, false)?;
        }
        let theta_max = monotonic_limit(&k);
        Ok(Self { intr, k, theta_max })
    }

    pub fn k(&self) -> [f64; 4] {
        self.k
    }

    /// `theta_d(theta)`.
    #[inline]
    pub fn distort(&self, theta: f64) -> f64 {
        poly(&self.k, theta)
    }

    /// `theta_d'(theta)`.
    #[inline]
    fn distort_deriv(&self, theta: f64) -> f64 {
        poly_deriv(&self.k, theta)
    }

    /// Inverse of [`Self::distort`] on `[0, theta_max]`.
    pub fn undistort(&self, theta_d: f64) -> Option<f64> {
        if !(theta_d.is_finite() && theta_d >= 0.0) {
            return None;
        }
        if theta_d > self.distort(self.theta_max) {
            return None;
        }
        // Safeguarded Newton: keep a bracket [lo, hi] and bisect when a step leaves it.
        let (mut lo, mut hi) = (0.0, self.theta_max);
        let mut t = theta_d.min(self.theta_max);
        for _ in 0..MAX_NEWTON {
            let f = self.distort(t) - theta_d;
            if f.abs() <= NEWTON_TOL {
                return Some(t);
            }
            if f > 0.0 {
                hi = t;
            } else {
                lo = t;
            }
            let d = self.distort_deriv(t);
            let next = t - f / d;
            t = if d > 0.0 && next > lo && next < hi {
                next
            } else {
                0.5 * (lo + hi)
            };
        }
        let f = self.distort(t) - theta_d;
        (f.abs() <= 1e3 * NEWTON_TOL).then_some(t)
    }
}

#[inline]
fn poly(k: &[f64; 4], t: f64) -> f64 {
    let t2 = t * t;
    t * (1.0 + t2 * (k[0] + t2 * (k[1] + t2 * (k[2] + t2 * k[3]))))
}

#[inline]
fn poly_deriv(k: &[f64; 4], t: f64) -> f64 {
    let t2 = t * t;
    1.0 + t2 * (3.0 * k[0] + t2 * (5.0 * k[1] + t2 * (7.0 * k[2] + t2 * 9.0 * k[3])))
}

/// First theta in (0, pi] where the polynomial's derivative reaches zero, or pi.
fn monotonic_limit(k: &[f64; 4]) -> f64 {
    const STEPS: usize = 3600;
    let step = std::f64::consts::PI / STEPS as f64;
    let mut prev = 0.0;
    for i in 1..=STEPS {
        let t = i as f64 * step;
        if poly_deriv(k, t) <= 0.0 {
            // Bisect between prev (derivative > 0) and t.
            let (mut a, mut b) = (prev, t);
            for _ in 0..60 {
                let m = 0.5 * (a + b);
                if poly_deriv(k, m) > 0.0 {
                    a = m;
                } else {
                    b = m;
                }
            }
            return a;
        }
        prev = t;
    }
    std::f64::consts::PI
}

impl LensModel for KannalaBrandt {
    fn project(&self, p: &CamPoint) -> Option<Pixel> {
        self.project_with_jacobian(p).map(|(px, _)| px)
    }

    fn unproject(&self, px: &Pixel) -> Option<CamDir> {
        let (mx, my) = self.intr.normalise(px);
        let theta_d = mx.hypot(my);
        if !theta_d.is_finite() {
            return None;
        }
        if theta_d < 1e-300 {
            return CamDir::new_normalize(nalgebra::Vector3::z());
        }
        let theta = self.undistort(theta_d)?;
        let (s, c) = theta.sin_cos();
        CamDir::new_normalize(nalgebra::Vector3::new(
            s * mx / theta_d,
            s * my / theta_d,
            c,
        ))
    }

    fn project_with_jacobian(&self, p: &CamPoint) -> Option<(Pixel, Matrix2x3<f64>)> {
        let (x, y, z) = (p.0.x, p.0.y, p.0.z);
        let r2 = x * x + y * y;
        let r = r2.sqrt();
        let n2 = r2 + z * z;
        let n = n2.sqrt();
        if !(n.is_finite() && n > 0.0) {
            return None;
        }
        let theta = r.atan2(z);
        if theta > self.theta_max {
            return None;
        }
        let (fx, fy) = (self.intr.fx, self.intr.fy);
        // s = theta_d / r, and its partial derivatives in r and z.
        let (s, ds_dr, ds_dz) = if r < ON_AXIS * n {
            if z <= 0.0 {
                return None;
            }
            // theta = r/z - r^3/(3 z^3) + ..., so s = 1/z + (k1 - 1/3) r^2 / z^3 + ...
            let z3 = z * z * z;
            (
                1.0 / z + (self.k[0] - 1.0 / 3.0) * r2 / z3,
                2.0 * (self.k[0] - 1.0 / 3.0) * r / z3,
                -1.0 / (z * z),
            )
        } else {
            let td = self.distort(theta);
            let tdd = self.distort_deriv(theta);
            let dth_dr = z / n2;
            let dth_dz = -r / n2;
            (td / r, (tdd * dth_dr * r - td) / r2, tdd * dth_dz / r)
        };
        let px = self.intr.pixel_from_normalised(s * x, s * y);
        // d(s x)/dx = s + x ds/dr * x/r (ds/dr / r is finite on axis through the series).
        let g = if r > 0.0 { ds_dr / r } else { 0.0 };
        let j = Matrix2x3::new(
            fx * (s + g * x * x),
            fx * g * x * y,
            fx * x * ds_dz,
            fy * g * x * y,
            fy * (s + g * y * y),
            fy * y * ds_dz,
        );
        Some((px, j))
    }

    fn max_angle(&self) -> f64 {
        self.theta_max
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

    fn lens() -> KannalaBrandt {
        KannalaBrandt::new(
            Intrinsics {
                fx: 250.0,
                fy: 251.0,
                cx: 399.5,
                cy: 400.2,
            },
            [0.02, -0.004, 0.001, -0.0002],
        )
        .unwrap()
    }

    #[test]
    fn equidistant_lens_is_monotonic_to_pi() {
        let m = KannalaBrandt::new(
            Intrinsics {
                fx: 1.0,
                fy: 1.0,
                cx: 0.0,
                cy: 0.0,
            },
            [0.0; 4],
        )
        .unwrap();
        assert_eq!(m.max_angle(), std::f64::consts::PI);
    }

    #[test]
    fn strongly_negative_k1_limits_the_valid_angle() {
        let m = KannalaBrandt::new(
            Intrinsics {
                fx: 1.0,
                fy: 1.0,
                cx: 0.0,
                cy: 0.0,
            },
            [-0.2, 0.0, 0.0, 0.0],
        )
        .unwrap();
        // 1 - 0.6 theta^2 = 0 at theta = 1.29.
        assert!((m.max_angle() - (1.0f64 / 0.6).sqrt()).abs() < 1e-9);
        let behind = CamPoint::new(1.0, 0.0, -0.1);
        assert!(m.project(&behind).is_none());
        // Beyond the image of theta_max there is no inverse.
        assert!(m.unproject(&Pixel::new(2.0, 0.0)).is_none());
    }

    #[test]
    fn rays_beyond_ninety_degrees_round_trip() {
        let m = lens();
        let theta: f64 = 110f64.to_radians();
        let p = CamPoint::new(theta.sin() * 0.6, theta.sin() * 0.8, theta.cos());
        let px = m.project(&p).unwrap();
        let d = m.unproject(&px).unwrap();
        let truth = CamDir::new_normalize(p.0).unwrap();
        assert!(d.angle_to(&truth) < 1e-12);
    }

    #[test]
    fn rejects_bad_parameters() {
        let bad = Intrinsics {
            fx: -1.0,
            fy: 1.0,
            cx: 0.0,
            cy: 0.0,
        };
        assert!(matches!(
            KannalaBrandt::new(bad, [0.0; 4]),
            Err(CameraError::InvalidParameter { field: "fx", .. })
        ));
        let good = Intrinsics { fx: 1.0, ..bad };
        assert!(KannalaBrandt::new(good, [f64::NAN, 0.0, 0.0, 0.0]).is_err());
        assert!(lens().project(&CamPoint::new(0.0, 0.0, 0.0)).is_none());
    }
}

//! Double Sphere camera model.
//!
//! Usenko, Demmel and Cremers, "The Double Sphere Camera Model", 3DV 2018. A point is
//! projected onto two unit spheres whose centres are `xi` apart, then through a pinhole
//! shifted by `alpha / (1 - alpha)`. Both directions are closed form (equations 40 to 47 of the
//! paper); the valid region is `z > -w2 |p|` for projection and `r^2 <= 1 / (2 alpha - 1)` (when
//! `alpha > 1/2`) for unprojection.

use nalgebra::{Matrix2x3, RowVector3, Vector3};
use serde::{Deserialize, Serialize};

use super::{check_param, CameraError, Intrinsics, LensModel};
use crate::geometry::{CamDir, CamPoint, Pixel};

const MODEL: &str = "double_sphere";

/// The parameters as written in files; validated into [`DoubleSphere`].
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct DoubleSphereParams {
    pub fx: f64,
    pub fy: f64,
    pub cx: f64,
    pub cy: f64,
    pub xi: f64,
    pub alpha: f64,
}

/// Double Sphere lens.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(try_from = "DoubleSphereParams", into = "DoubleSphereParams")]
pub struct DoubleSphere {
    intr: Intrinsics,
    xi: f64,
    alpha: f64,
    /// `w2` of the paper: projection is valid for `z > -w2 |p|`.
    w2: f64,
}

impl TryFrom<DoubleSphereParams> for DoubleSphere {
    type Error = CameraError;
    fn try_from(p: DoubleSphereParams) -> Result<Self, CameraError> {
        Self::new(
            Intrinsics {
                fx: p.fx,
                fy: p.fy,
                cx: p.cx,
                cy: p.cy,
            },
            p.xi,
            p.alpha,
        )
    }
}

impl From<DoubleSphere> for DoubleSphereParams {
    fn from(m: DoubleSphere) -> Self {
        Self {
            fx: m.intr.fx,
            fy: m.intr.fy,
            cx: m.intr.cx,
            cy: m.intr.cy,
            xi: m.xi,
            alpha: m.alpha,
        }
    }
}

impl DoubleSphere {
    pub fn new(intr: Intrinsics, xi: f64, alpha: f64) -> Result<Self, CameraError> {
        intr.validate(MODEL)?;
        check_param(MODEL, "xi", xi, false)?;
        check_param(MODEL, "alpha", alpha, false)?;
        if !(0.0..1.0).contains(&alpha) {
            return Err(CameraError::InvalidParameter {
                model: MODEL,
                field: "alpha",
                value: alpha,
                reason: "must be in [0, 1)",
            });
        }
        if xi.abs() >= 1.0 {
            return Err(CameraError::InvalidParameter {
                model: MODEL,
                field: "xi",
                value: xi,
                reason: "must be in (-1, 1)",
            });
        }
        let w1 = if alpha <= 0.5 {
            alpha / (1.0 - alpha)
        } else {
            (1.0 - alpha) / alpha
        };
        let w2 = (w1 + xi) / (2.0 * w1 * xi + xi * xi + 1.0).sqrt();
        Ok(Self {
            intr,
            xi,
            alpha,
            w2,
        })
    }

    pub fn xi(&self) -> f64 {
        self.xi
    }

    pub fn alpha(&self) -> f64 {
        self.alpha
    }
}

impl LensModel for DoubleSphere {
    fn project(&self, p: &CamPoint) -> Option<Pixel> {
        let (x, y, z) = (p.0.x, p.0.y, p.0.z);
        let d1 = p.0.norm();
        if !(d1.is_finite() && d1 > 0.0) || z <= -self.w2 * d1 {
            return None;
        }
        let zeta = self.xi * d1 + z;
        let d2 = (x * x + y * y + zeta * zeta).sqrt();
        let den = self.alpha * d2 + (1.0 - self.alpha) * zeta;
        if den <= 0.0 {
            return None;
        }
        Some(self.intr.pixel_from_normalised(x / den, y / den))
    }

    fn unproject(&self, px: &Pixel) -> Option<CamDir> {
        let (mx, my) = self.intr.normalise(px);
        let r2 = mx * mx + my * my;
        let a = self.alpha;
        if !r2.is_finite() || (a > 0.5 && r2 > 1.0 / (2.0 * a - 1.0)) {
            return None;
        }
        let mz = (1.0 - a * a * r2) / (a * (1.0 - (2.0 * a - 1.0) * r2).sqrt() + 1.0 - a);
        let disc = mz * mz + (1.0 - self.xi * self.xi) * r2;
        if disc < 0.0 {
            return None;
        }
        let k = (mz * self.xi + disc.sqrt()) / (mz * mz + r2);
        let v = Vector3::new(k * mx, k * my, k * mz - self.xi);
        let d = CamDir::new_normalize(v)?;
        // Pixels outside the image of the valid region have no inverse.
        (d.as_vector().z > -self.w2).then_some(d)
    }

    fn project_with_jacobian(&self, p: &CamPoint) -> Option<(Pixel, Matrix2x3<f64>)> {
        let px = self.project(p)?;
        let (x, y, z) = (p.0.x, p.0.y, p.0.z);
        let d1 = p.0.norm();
        let zeta = self.xi * d1 + z;
        let d2 = (x * x + y * y + zeta * zeta).sqrt();
        let a = self.alpha;
        let den = a * d2 + (1.0 - a) * zeta;
        let dd1 = RowVector3::new(x, y, z) / d1;
        let dzeta = dd1 * self.xi + RowVector3::new(0.0, 0.0, 1.0);
        let dd2 = (RowVector3::new(x, y, 0.0) + dzeta * zeta) / d2;
        let dden = dd2 * a + dzeta * (1.0 - a);
        let du = (RowVector3::new(1.0, 0.0, 0.0) / den - dden * (x / (den * den))) * self.intr.fx;
        let dv = (RowVector3::new(0.0, 1.0, 0.0) / den - dden * (y / (den * den))) * self.intr.fy;
        Some((px, Matrix2x3::from_rows(&[du, dv])))
    }

    fn max_angle(&self) -> f64 {
        (-self.w2).clamp(-1.0, 1.0).acos()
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

    fn intr() -> Intrinsics {
        Intrinsics {
            fx: 200.0,
            fy: 200.0,
            cx: 400.0,
            cy: 400.0,
        }
    }

    #[test]
    fn alpha_zero_xi_zero_is_a_pinhole() {
        let m = DoubleSphere::new(intr(), 0.0, 0.0).unwrap();
        let px = m.project(&CamPoint::new(0.1, -0.2, 1.0)).unwrap();
        assert!((px.u - 420.0).abs() < 1e-12 && (px.v - 360.0).abs() < 1e-12);
        assert!((m.max_angle() - std::f64::consts::FRAC_PI_2).abs() < 1e-12);
    }

    #[test]
    fn outside_the_valid_region_gives_none() {
        let m = DoubleSphere::new(intr(), -0.2, 0.6).unwrap();
        let limit = m.max_angle();
        let beyond = limit + 0.01;
        assert!(m
            .project(&CamPoint::new(beyond.sin(), 0.0, beyond.cos()))
            .is_none());
        let inside = limit - 0.01;
        assert!(m
            .project(&CamPoint::new(inside.sin(), 0.0, inside.cos()))
            .is_some());
        // alpha > 1/2 bounds the normalised radius that can be unprojected.
        assert!(m
            .unproject(&Pixel::new(400.0 + 200.0 * 2.3, 400.0))
            .is_none());
        assert!(DoubleSphere::new(intr(), 0.0, 1.0).is_err());
        assert!(DoubleSphere::new(intr(), 1.5, 0.5).is_err());
    }
}

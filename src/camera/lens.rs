//! The lens-model interface and the closed set of models a config can name.

use nalgebra::Matrix2x3;
use serde::{Deserialize, Serialize};

use super::{DoubleSphere, Intrinsics, KannalaBrandt, RadTan};
use crate::geometry::{CamDir, CamPoint, Pixel};

/// What every lens model provides.
pub trait LensModel {
    /// The pixel where a camera-frame point appears; `None` outside the model's valid region
    /// (including the origin). Points need not be in front of the camera for fisheye models.
    fn project(&self, p: &CamPoint) -> Option<Pixel>;

    /// The unit bearing through a pixel; `None` where the model has no inverse.
    fn unproject(&self, px: &Pixel) -> Option<CamDir>;

    /// The projection and its analytic Jacobian `d(u, v) / d(x, y, z)`.
    fn project_with_jacobian(&self, p: &CamPoint) -> Option<(Pixel, Matrix2x3<f64>)>;

    /// Largest angle from the optical axis (radians) that the model projects.
    fn max_angle(&self) -> f64;

    /// Focal lengths and principal point.
    fn intrinsics(&self) -> Intrinsics;

    /// The same lens at a resolution scaled by `sx`, `sy`.
    fn scaled(&self, sx: f64, sy: f64) -> Self
    where
        Self: Sized;
}

/// A lens model, as named in configs and calibration files.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(tag = "model", rename_all = "snake_case")]
pub enum Lens {
    KannalaBrandt(KannalaBrandt),
    DoubleSphere(DoubleSphere),
    #[serde(rename = "pinhole_radtan")]
    RadTan(RadTan),
}

impl Lens {
    pub fn name(&self) -> &'static str {
        match self {
            Lens::KannalaBrandt(_) => "kannala_brandt",
            Lens::DoubleSphere(_) => "double_sphere",
            Lens::RadTan(_) => "pinhole_radtan",
        }
    }
}

impl LensModel for Lens {
    fn project(&self, p: &CamPoint) -> Option<Pixel> {
        match self {
            Lens::KannalaBrandt(m) => m.project(p),
            Lens::DoubleSphere(m) => m.project(p),
            Lens::RadTan(m) => m.project(p),
        }
    }

    fn unproject(&self, px: &Pixel) -> Option<CamDir> {
        match self {
            Lens::KannalaBrandt(m) => m.unproject(px),
            Lens::DoubleSphere(m) => m.unproject(px),
            Lens::RadTan(m) => m.unproject(px),
        }
    }

    fn project_with_jacobian(&self, p: &CamPoint) -> Option<(Pixel, Matrix2x3<f64>)> {
        match self {
            Lens::KannalaBrandt(m) => m.project_with_jacobian(p),
            Lens::DoubleSphere(m) => m.project_with_jacobian(p),
            Lens::RadTan(m) => m.project_with_jacobian(p),
        }
    }

    fn max_angle(&self) -> f64 {
        match self {
            Lens::KannalaBrandt(m) => m.max_angle(),
            Lens::DoubleSphere(m) => m.max_angle(),
            Lens::RadTan(m) => m.max_angle(),
        }
    }

    fn intrinsics(&self) -> Intrinsics {
        match self {
            Lens::KannalaBrandt(m) => m.intrinsics(),
            Lens::DoubleSphere(m) => m.intrinsics(),
            Lens::RadTan(m) => m.intrinsics(),
        }
    }

    fn scaled(&self, sx: f64, sy: f64) -> Self {
        match self {
            Lens::KannalaBrandt(m) => Lens::KannalaBrandt(m.scaled(sx, sy)),
            Lens::DoubleSphere(m) => Lens::DoubleSphere(m.scaled(sx, sy)),
            Lens::RadTan(m) => Lens::RadTan(m.scaled(sx, sy)),
        }
    }
}

impl From<KannalaBrandt> for Lens {
    fn from(m: KannalaBrandt) -> Self {
        Lens::KannalaBrandt(m)
    }
}
impl From<DoubleSphere> for Lens {
    fn from(m: DoubleSphere) -> Self {
        Lens::DoubleSphere(m)
    }
}
impl From<RadTan> for Lens {
    fn from(m: RadTan) -> Self {
        Lens::RadTan(m)
    }
}

//! Lens models and cameras.
//!
//! A lens model maps camera-frame points to pixels ([`LensModel::project`]) and pixels back to
//! unit bearing vectors ([`LensModel::unproject`]), with the analytic Jacobian of the
//! projection. Three models are implemented from their papers:
//!
//! * [`KannalaBrandt`]: Kannala and Brandt, "A generic camera model and calibration method for
//!   conventional, wide-angle, and fish-eye lenses", TPAMI 2006, four radial terms, as in
//!   OpenCV's `cv::fisheye`, but with `theta = atan2(r, z)` so rays beyond 90 degrees work;
//! * [`DoubleSphere`]: Usenko, Demmel and Cremers, "The Double Sphere Camera Model", 3DV 2018;
//! * [`RadTan`]: pinhole with Brown-Conrady radial-tangential distortion (OpenCV's default
//!   `k1, k2, p1, p2, k3`), for narrow lenses.
//!
//! [`Camera`] is a lens plus its image size and its pose in the room.

pub mod double_sphere;
pub mod kannala_brandt;
pub mod lens;
pub mod radtan;

use nalgebra::Matrix2x3;
use serde::{Deserialize, Serialize};

pub use double_sphere::DoubleSphere;
pub use kannala_brandt::KannalaBrandt;
pub use lens::{Lens, LensModel};
pub use radtan::RadTan;

use crate::geometry::{CamDir, CamPoint, CameraPose, Pixel, RoomDir, RoomPoint};

/// Errors from building or using a lens model or camera.
#[derive(Debug, thiserror::Error, PartialEq)]
pub enum CameraError {
    #[error("{model}: parameter `{field}` = {value} is invalid: {reason}")]
    InvalidParameter {
        model: &'static str,
        field: &'static str,
        value: f64,
        reason: &'static str,
    },
    #[error("image size {width}x{height} is invalid: both sides must be at least 1 pixel")]
    InvalidImageSize { width: u32, height: u32 },
}

/// Checks that `value` is finite and, when `positive`, strictly positive.
pub(crate) fn check_param(
    model: &'static str,
    field: &'static str,
    value: f64,
    positive: bool,
) -> Result<(), CameraError> {
    if !value.is_finite() {
        return Err(CameraError::InvalidParameter {
            model,
            field,
            value,
            reason: "must be finite",
        });
    }
    if positive && value <= 0.0 {
        return Err(CameraError::InvalidParameter {
            model,
            field,
            value,
            reason: "must be positive",
        });
    }
    Ok(())
}

/// Focal lengths and principal point, in pixels, shared by every model here.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Intrinsics {
    pub fx: f64,
    pub fy: f64,
    pub cx: f64,
    pub cy: f64,
}

impl Intrinsics {
    pub(crate) fn validate(&self, model: &'static str) -> Result<(), CameraError> {
        check_param(model, "fx", self.fx, true)?;
        check_param(model, "fy", self.fy, true)?;
        check_param(model, "cx", self.cx, false)?;
        check_param(model, "cy", self.cy, false)
    }

    /// The same lens at another resolution: pixel edges scale, so with pixel centres at
    /// integers `c' = s (c + 1/2) - 1/2` and `f' = s f`.
    pub fn scaled(&self, sx: f64, sy: f64) -> Self {
        Self {
            fx: self.fx * sx,
            fy: self.fy * sy,
            cx: sx * (self.cx + 0.5) - 0.5,
            cy: sy * (self.cy + 0.5) - 0.5,
        }
    }

    /// Pixel -> normalised coordinates.
    #[inline]
    pub(crate) fn normalise(&self, px: &Pixel) -> (f64, f64) {
        ((px.u - self.cx) / self.fx, (px.v - self.cy) / self.fy)
    }

    /// Normalised coordinates -> pixel.
    #[inline]
    pub(crate) fn pixel_from_normalised(&self, mx: f64, my: f64) -> Pixel {
        Pixel::new(self.fx * mx + self.cx, self.fy * my + self.cy)
    }
}

/// A calibrated camera: lens, image size and pose in the room.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Camera {
    pub lens: Lens,
    pub width: u32,
    pub height: u32,
    pub pose: CameraPose,
}

impl Camera {
    pub fn new(lens: Lens, width: u32, height: u32, pose: CameraPose) -> Result<Self, CameraError> {
        if width == 0 || height == 0 {
            return Err(CameraError::InvalidImageSize { width, height });
        }
        Ok(Self {
            lens,
            width,
            height,
            pose,
        })
    }

    /// Whether a pixel lies on the sensor (pixel centres run from 0 to size - 1; the sensor
    /// extends half a pixel beyond them).
    pub fn in_image(&self, px: &Pixel) -> bool {
        px.u >= -0.5
            && px.v >= -0.5
            && px.u < f64::from(self.width) - 0.5
            && px.v < f64::from(self.height) - 0.5
    }

    /// The ray through a pixel, in the room frame: the camera centre and a unit direction.
    pub fn pixel_to_room_ray(&self, px: &Pixel) -> Option<(RoomPoint, RoomDir)> {
        let d = self.lens.unproject(px)?;
        Some((self.pose.centre, self.pose.dir_to_room(&d)))
    }

    /// The pixel where a room point appears, if the lens can image it (it may fall off the
    /// sensor: check with [`Camera::in_image`]).
    pub fn project_room(&self, p: &RoomPoint) -> Option<Pixel> {
        self.lens.project(&self.pose.room_to_cam(p))
    }

    /// Bearing of a room point in the camera frame.
    pub fn bearing_of(&self, p: &RoomPoint) -> Option<CamDir> {
        CamDir::new_normalize(self.pose.room_to_cam(p).0)
    }

    /// The same camera imaged at another resolution (e.g. calibrated at 2400 px, tracked at
    /// 800 px).
    pub fn at_resolution(&self, width: u32, height: u32) -> Result<Self, CameraError> {
        if width == 0 || height == 0 {
            return Err(CameraError::InvalidImageSize { width, height });
        }
        let sx = f64::from(width) / f64::from(self.width);
        let sy = f64::from(height) / f64::from(self.height);
        Ok(Self {
            lens: self.lens.scaled(sx, sy),
            width,
            height,
            pose: self.pose,
        })
    }

    /// Jacobian of the pixel with respect to a camera-frame point, with the pixel.
    pub fn project_cam_with_jacobian(&self, p: &CamPoint) -> Option<(Pixel, Matrix2x3<f64>)> {
        self.lens.project_with_jacobian(p)
    }
}

/// Pixels per radian across the ray through `d`: the square root of the area scale of the
/// lens' Jacobian on the ray's tangent plane (what turns a centroid sigma into an angle).
pub fn pixels_per_radian(lens: &impl LensModel, d: &crate::geometry::CamDir) -> Option<f64> {
    let b = *d.as_vector();
    let (_, j) = lens.project_with_jacobian(&crate::geometry::CamPoint(b))?;
    let (e1, e2) = crate::geometry::math::tangent_basis(&b);
    let a = j * e1;
    let c = j * e2;
    let s = (a.x * c.y - a.y * c.x).abs().sqrt();
    (s.is_finite() && s > 0.0).then_some(s)
}

//! The volume the cameras cover: the points of a grid over the room that at least two cameras
//! see (the point projects inside the image through the calibrated lens) with enough parallax
//! between their rays to triangulate (`fusion.triangulation.min_parallax_deg`), to help place
//! cameras.

use nalgebra::Vector3;

use crate::camera::Camera;
use crate::geometry::RoomPoint;

/// At most this many grid steps along the longest side.
const MAX_STEPS: f64 = 36.0;
/// The grid reaches this far beyond the cameras and the pattern, metres (not in z).
const MARGIN_M: f64 = 1.5;
/// The finest grid step, metres.
const MIN_STEP_M: f64 = 0.1;

/// A covered grid point and how many cameras see it.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Covered {
    pub point: RoomPoint,
    pub cameras: u8,
}

/// The grid: the box holding every camera centre and `extra` point with a margin of
/// [`MARGIN_M`] around it, from the floor (z = 0) to the highest camera; its step, metres.
pub fn grid(cameras: &[Camera], extra: &[RoomPoint]) -> Option<(Vector3<f64>, Vector3<f64>, f64)> {
    let pts: Vec<Vector3<f64>> = cameras
        .iter()
        .map(|c| c.pose.centre.0)
        .chain(extra.iter().map(|p| p.0))
        .filter(|p| p.iter().all(|v| v.is_finite()))
        .collect();
    let first = pts.first()?;
    let (mut lo, mut hi) = (*first, *first);
    for p in &pts {
        lo = lo.inf(p);
        hi = hi.sup(p);
    }
    // A margin around the cameras and the pattern: two cameras on one wall cover the room in
    // front of them, beyond the box of their centres.
    lo.x -= MARGIN_M;
    lo.y -= MARGIN_M;
    hi.x += MARGIN_M;
    hi.y += MARGIN_M;
    lo.z = lo.z.min(0.0);
    let extent = (hi - lo).max();
    if !(extent.is_finite() && extent > 0.0) {
        return None;
    }
    Some((lo, hi, (extent / MAX_STEPS).max(MIN_STEP_M)))
}

/// The covered points of the grid over `cameras` (and `extra`, the pattern's lights).
pub fn covered(cameras: &[Camera], extra: &[RoomPoint], min_parallax_rad: f64) -> Vec<Covered> {
    let Some((lo, hi, step)) = grid(cameras, extra) else {
        return Vec::new();
    };
    let n = |a: f64, b: f64| ((b - a) / step).floor() as usize + 1;
    let (nx, ny, nz) = (n(lo.x, hi.x), n(lo.y, hi.y), n(lo.z, hi.z));
    let mut out = Vec::new();
    let mut dirs: Vec<Vector3<f64>> = Vec::with_capacity(cameras.len());
    for iz in 0..nz {
        for iy in 0..ny {
            for ix in 0..nx {
                let p = RoomPoint(lo + Vector3::new(ix as f64, iy as f64, iz as f64) * step);
                dirs.clear();
                for c in cameras {
                    let inside = c.project_room(&p).is_some_and(|px| {
                        px.u >= -0.5
                            && px.v >= -0.5
                            && px.u < f64::from(c.width) - 0.5
                            && px.v < f64::from(c.height) - 0.5
                    });
                    if inside {
                        if let Some(d) = (p.0 - c.pose.centre.0).try_normalize(1e-9) {
                            dirs.push(d);
                        }
                    }
                }
                let parallax = dirs.iter().enumerate().any(|(i, a)| {
                    dirs[i + 1..]
                        .iter()
                        .any(|b| a.cross(b).norm().atan2(a.dot(b)) >= min_parallax_rad)
                });
                if dirs.len() >= 2 && parallax {
                    out.push(Covered {
                        point: p,
                        cameras: dirs.len().min(255) as u8,
                    });
                }
            }
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::camera::{Intrinsics, KannalaBrandt, Lens};
    use crate::geometry::CameraPose;
    use nalgebra::Rotation3;

    /// A 190 degree fisheye at `centre` looking along `forward` (room frame).
    fn camera(centre: Vector3<f64>, forward: Vector3<f64>) -> Camera {
        let z = forward.normalize();
        let x = z
            .cross(&Vector3::z())
            .try_normalize(1e-9)
            .unwrap_or(Vector3::x());
        let y = z.cross(&x);
        let rot = Rotation3::from_matrix_unchecked(nalgebra::Matrix3::from_columns(&[x, y, z]));
        let intr = Intrinsics {
            fx: 250.0,
            fy: 250.0,
            cx: 399.5,
            cy: 399.5,
        };
        let lens = Lens::KannalaBrandt(KannalaBrandt::new(intr, [0.0; 4]).unwrap());
        Camera::new(lens, 800, 800, CameraPose::new(rot, RoomPoint(centre))).unwrap()
    }

    #[test]
    fn two_facing_cameras_cover_the_middle_and_one_camera_covers_nothing() {
        let a = camera(Vector3::new(0.0, 0.0, 2.0), Vector3::new(1.0, 0.0, -0.5));
        let b = camera(Vector3::new(3.0, 0.0, 2.0), Vector3::new(-1.0, 0.0, -0.5));
        let both = covered(
            &[a.clone(), b],
            &[RoomPoint::new(1.5, 1.0, 0.0)],
            5f64.to_radians(),
        );
        assert!(!both.is_empty());
        assert!(both.iter().all(|c| c.cameras == 2));
        // Near the middle of the room, well above the floor: covered.
        assert!(both
            .iter()
            .any(|c| (c.point.0 - Vector3::new(1.5, 0.0, 1.0)).norm() < 0.2));
        // With one camera: nothing.
        assert!(covered(&[a], &[RoomPoint::new(1.5, 1.0, 0.0)], 0.01).is_empty());
    }
}

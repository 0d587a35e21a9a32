//! Room frame (Z up) to the autopilot's local NED frame.
//!
//! The room is placed on the Earth by one angle: the heading of the room's +X axis, measured
//! from north toward east (a compass heading). With heading `h`, room +X points
//! `(cos h, sin h, 0)` in NED, room +Y points `(sin h, -cos h, 0)` (90 degrees to the left of +X
//! seen from above) and room +Z (up) is NED `(0, 0, -1)`.

use nalgebra::{Matrix3, Rotation3, Vector3};

/// The rotation from room to NED coordinates.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RoomToNed {
    heading_deg: f64,
    rot: Rotation3<f64>,
}

impl RoomToNed {
    /// `heading_deg`: heading of the room's X axis, degrees clockwise from north.
    pub fn new(heading_deg: f64) -> Self {
        let (s, c) = heading_deg.to_radians().sin_cos();
        // Columns are the room axes expressed in NED.
        let m = Matrix3::from_columns(&[
            Vector3::new(c, s, 0.0),
            Vector3::new(s, -c, 0.0),
            Vector3::new(0.0, 0.0, -1.0),
        ]);
        Self {
            heading_deg,
            rot: Rotation3::from_matrix_unchecked(m),
        }
    }

    pub fn heading_deg(&self) -> f64 {
        self.heading_deg
    }

    /// The rotation matrix (room vector -> NED vector).
    pub fn rotation(&self) -> &Rotation3<f64> {
        &self.rot
    }

    /// A room point in NED (the room's origin is NED's).
    pub fn point_to_ned(&self, p: &super::RoomPoint) -> super::NedPoint {
        super::NedPoint(self.vector_to_ned(&p.0))
    }

    /// A NED point in the room frame.
    pub fn point_from_ned(&self, p: &super::NedPoint) -> super::RoomPoint {
        super::RoomPoint(self.vector_from_ned(&p.0))
    }

    /// A room-frame velocity in NED.
    pub fn velocity_to_ned(&self, v: &super::RoomVelocity) -> super::NedVelocity {
        super::NedVelocity(self.vector_to_ned(&v.0))
    }

    /// A NED velocity in the room frame.
    pub fn velocity_from_ned(&self, v: &super::NedVelocity) -> super::RoomVelocity {
        super::RoomVelocity(self.vector_from_ned(&v.0))
    }

    pub fn vector_to_ned(&self, v: &Vector3<f64>) -> Vector3<f64> {
        self.rot * v
    }

    pub fn vector_from_ned(&self, v: &Vector3<f64>) -> Vector3<f64> {
        self.rot.inverse_transform_vector(v)
    }

    /// A covariance of room-frame vectors expressed in NED: `R C R^T`.
    pub fn covariance_to_ned(&self, c: &Matrix3<f64>) -> Matrix3<f64> {
        self.rot.matrix() * c * self.rot.matrix().transpose()
    }

    /// A covariance of NED vectors expressed in the room frame: `R^T C R`.
    pub fn covariance_from_ned(&self, c: &Matrix3<f64>) -> Matrix3<f64> {
        self.rot.matrix().transpose() * c * self.rot.matrix()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn north_aligned_room_maps_x_to_north_y_to_west_z_to_up() {
        let t = RoomToNed::new(0.0);
        assert!((t.vector_to_ned(&Vector3::x()) - Vector3::new(1.0, 0.0, 0.0)).norm() < 1e-15);
        assert!((t.vector_to_ned(&Vector3::y()) - Vector3::new(0.0, -1.0, 0.0)).norm() < 1e-15);
        assert!((t.vector_to_ned(&Vector3::z()) - Vector3::new(0.0, 0.0, -1.0)).norm() < 1e-15);
        assert!((t.rotation().matrix().determinant() - 1.0).abs() < 1e-15);
    }

    #[test]
    fn room_x_facing_east_maps_to_east() {
        let t = RoomToNed::new(90.0);
        assert!((t.vector_to_ned(&Vector3::x()) - Vector3::new(0.0, 1.0, 0.0)).norm() < 1e-15);
        // +Y is 90 degrees left of east seen from above: north.
        assert!((t.vector_to_ned(&Vector3::y()) - Vector3::new(1.0, 0.0, 0.0)).norm() < 1e-15);
        let v = Vector3::new(0.3, -1.2, 2.0);
        assert!((t.vector_from_ned(&t.vector_to_ned(&v)) - v).norm() < 1e-15);
        // A variance along room X (east here) is a variance along NED east.
        let c = Matrix3::from_diagonal(&Vector3::new(4.0, 1.0, 9.0));
        let n = t.covariance_to_ned(&c);
        assert!((n[(1, 1)] - 4.0).abs() < 1e-12 && (n[(0, 0)] - 1.0).abs() < 1e-12);
        assert!((t.covariance_from_ned(&n) - c).norm() < 1e-12);
    }
}

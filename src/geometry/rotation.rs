//! Rotation helpers: averaging, the SO(3) exponential, Euler angles as 3ds Max writes them.

use nalgebra::{Matrix3, Quaternion, Rotation3, UnitQuaternion, Vector3};

/// Rotation from the rotation vector `w` (axis times angle, radians).
pub fn exp_so3(w: &Vector3<f64>) -> Rotation3<f64> {
    Rotation3::new(*w)
}

/// Rotation angle in radians, accurate near zero (unlike an `acos` of the trace):
/// `atan2(|vee(R - R^T)| / 2, (tr R - 1) / 2)`.
pub fn rotation_angle(r: &Rotation3<f64>) -> f64 {
    let m = r.matrix();
    let s = Vector3::new(
        m[(2, 1)] - m[(1, 2)],
        m[(0, 2)] - m[(2, 0)],
        m[(1, 0)] - m[(0, 1)],
    )
    .norm()
        * 0.5;
    let c = (m.trace() - 1.0) * 0.5;
    s.atan2(c)
}

/// Skew-symmetric matrix `[v]x` with `[v]x * u = v x u`.
pub fn skew(v: &Vector3<f64>) -> Matrix3<f64> {
    Matrix3::new(0.0, -v.z, v.y, v.z, 0.0, -v.x, -v.y, v.x, 0.0)
}

/// Chordal L2 mean of rotations (the normalised sum of sign-aligned quaternions).
/// `None` for an empty slice.
pub fn mean_rotation(rotations: &[Rotation3<f64>]) -> Option<Rotation3<f64>> {
    let first = UnitQuaternion::from_rotation_matrix(rotations.first()?);
    let mut sum = Quaternion::new(0.0, 0.0, 0.0, 0.0);
    for r in rotations {
        let q = UnitQuaternion::from_rotation_matrix(r);
        let q = if q.coords.dot(&first.coords) < 0.0 {
            -q.into_inner()
        } else {
            q.into_inner()
        };
        sum += q;
    }
    UnitQuaternion::try_new(sum, 1e-12).map(|q| q.to_rotation_matrix())
}

/// The rotation `Rz(c) * Ry(b) * Rx(a)` (angles in degrees): about the fixed X axis first,
/// then Y, then Z, as 3ds Max's XYZ Euler angles are applied.
pub fn rot_zyx_fixed_deg(a: f64, b: f64, c: f64) -> Rotation3<f64> {
    let rx = Rotation3::from_axis_angle(&Vector3::x_axis(), a.to_radians());
    let ry = Rotation3::from_axis_angle(&Vector3::y_axis(), b.to_radians());
    let rz = Rotation3::from_axis_angle(&Vector3::z_axis(), c.to_radians());
    rz * ry * rx
}

/// Projects a 3x3 matrix onto the nearest rotation (Frobenius norm), through the SVD.
pub fn nearest_rotation(m: &Matrix3<f64>) -> Rotation3<f64> {
    let svd = m.svd(true, true);
    match (svd.u, svd.v_t) {
        (Some(u), Some(v_t)) => {
            let d = (u * v_t).determinant().signum();
            let fix = Matrix3::from_diagonal(&Vector3::new(1.0, 1.0, d));
            Rotation3::from_matrix_unchecked(u * fix * v_t)
        }
        _ => Rotation3::identity(),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn mean_of_close_rotations_is_between_them() {
        let a = Rotation3::from_axis_angle(&Vector3::z_axis(), 0.10);
        let b = Rotation3::from_axis_angle(&Vector3::z_axis(), 0.20);
        let m = mean_rotation(&[a, b]).unwrap();
        assert!((rotation_angle(&m) - 0.15).abs() < 1e-12);
        let tiny = Rotation3::from_axis_angle(&Vector3::x_axis(), 3e-11);
        assert!((rotation_angle(&tiny) - 3e-11).abs() < 1e-20);
        let big = Rotation3::from_axis_angle(&Vector3::y_axis(), 3.0);
        assert!((rotation_angle(&big) - 3.0).abs() < 1e-12);
        assert!(mean_rotation(&[]).is_none());
    }

    #[test]
    fn fixed_axis_order_is_x_then_y_then_z() {
        // Rotating +X by Rx(90) stays +X, then Ry(90) sends it to -Z, Rz does nothing to -Z.
        let r = rot_zyx_fixed_deg(90.0, 90.0, 37.0);
        let v = r * Vector3::x();
        assert!((v - Vector3::new(0.0, 0.0, -1.0)).norm() < 1e-12);
    }

    #[test]
    fn nearest_rotation_recovers_a_rotation_from_a_perturbed_matrix() {
        let r = Rotation3::from_euler_angles(0.4, 0.1, -0.7);
        let m = r.matrix() * 1.3;
        let n = nearest_rotation(&m);
        assert!((n.matrix() - r.matrix()).norm() < 1e-12);
        assert!((skew(&Vector3::x()) * Vector3::y() - Vector3::z()).norm() < 1e-15);
    }
}

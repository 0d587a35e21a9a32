//! Small numeric helpers shared by the library, the harness and the tests.

use nalgebra::Vector3;

/// An orthonormal basis `(e1, e2)` of the plane perpendicular to the unit vector `n`, with
/// `(e1, e2, n)` right-handed: `e1` is the room or camera x axis (y when `n` is near x) made
/// perpendicular to `n`, and `e2 = n x e1`.
pub fn tangent_basis(n: &Vector3<f64>) -> (Vector3<f64>, Vector3<f64>) {
    let a = if n.x.abs() < 0.9 {
        Vector3::x()
    } else {
        Vector3::y()
    };
    let e1 = (a - n * a.dot(n)).normalize();
    (e1, n.cross(&e1))
}

/// An angle brought into `[-pi, pi)`, radians (a difference of headings across the wrap).
pub fn wrap_angle(a: f64) -> f64 {
    (a + std::f64::consts::PI).rem_euclid(std::f64::consts::TAU) - std::f64::consts::PI
}

/// The error function, Abramowitz and Stegun 7.1.26 (absolute error below 1.5e-7).
pub fn erf(x: f64) -> f64 {
    let sign = x.signum();
    let x = x.abs();
    let t = 1.0 / (1.0 + 0.327_591_1 * x);
    let y = 1.0
        - (((((1.061_405_429 * t - 1.453_152_027) * t) + 1.421_413_741) * t - 0.284_496_736) * t
            + 0.254_829_592)
            * t
            * (-x * x).exp();
    sign * y
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn angles_wrap_into_minus_pi_to_pi() {
        let pi = std::f64::consts::PI;
        assert!((wrap_angle(pi - 0.1 + 0.2) - (-pi + 0.1)).abs() < 1e-12);
        assert!((wrap_angle(-pi - 0.1) - (pi - 0.1)).abs() < 1e-12);
        assert!((wrap_angle(0.3 + 4.0 * pi) - 0.3).abs() < 1e-12);
        assert_eq!(wrap_angle(pi), -pi);
    }

    #[test]
    fn tangent_basis_is_orthonormal_and_right_handed() {
        for n in [
            Vector3::z(),
            Vector3::x(),
            Vector3::new(0.3, -0.5, 0.8).normalize(),
        ] {
            let (e1, e2) = tangent_basis(&n);
            assert!(
                e1.dot(&n).abs() < 1e-15 && e2.dot(&n).abs() < 1e-15 && e1.dot(&e2).abs() < 1e-15
            );
            assert!((e1.norm() - 1.0).abs() < 1e-15 && (e2.norm() - 1.0).abs() < 1e-15);
            assert!((e1.cross(&e2) - n).norm() < 1e-15);
        }
    }

    #[test]
    fn erf_matches_reference_values() {
        // erf(0.5), erf(1), erf(2) to 10 digits.
        for (x, want) in [
            (0.5, 0.520_499_877_8),
            (1.0, 0.842_700_792_9),
            (2.0, 0.995_322_265_0),
        ] {
            assert!((erf(x) - want).abs() < 2e-7, "erf({x})");
            assert!((erf(-x) + want).abs() < 2e-7);
        }
        assert!(erf(0.0).abs() < 1e-8);
    }
}

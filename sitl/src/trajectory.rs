//! The reference trajectory and the vehicle's attitude along it.
//!
//! The attitude is the one a quadrotor needs to follow the path: its thrust axis along
//! `a + g` (room frame, Z up), at the given yaw.

use nalgebra::{Matrix3, Rotation3, Vector3};

use crate::scenario::TrajectorySpec;

/// Standard gravity, m/s^2.
pub const G: f64 = 9.806_65;

/// Position, velocity, acceleration (room frame) and attitude (body FLU -> room) at a time.
#[derive(Debug, Clone, Copy)]
pub struct State {
    pub t: f64,
    pub pos: Vector3<f64>,
    pub vel: Vector3<f64>,
    pub acc: Vector3<f64>,
    /// Body (front-left-up) to room rotation.
    pub att: Rotation3<f64>,
}

impl TrajectorySpec {
    pub fn duration(&self) -> f64 {
        match self {
            TrajectorySpec::Spiral { duration_s, .. }
            | TrajectorySpec::Shuttle { duration_s, .. } => *duration_s,
        }
    }

    /// How long a run flies: `requested` seconds (the whole trajectory when `None`), never
    /// beyond the trajectory's end.
    pub fn flown(&self, requested: Option<f64>) -> f64 {
        requested
            .unwrap_or_else(|| self.duration())
            .min(self.duration())
    }

    /// The reference heading at `t`, radians from room +X toward +Y.
    pub fn yaw(&self, t: f64) -> f64 {
        match *self {
            TrajectorySpec::Spiral {
                yaw_deg,
                yaw_rate_deg_s,
                ..
            } => (yaw_deg + yaw_rate_deg_s * t).to_radians(),
            TrajectorySpec::Shuttle {
                yaw_deg,
                yaw_rate_deg_s,
                ..
            } => (yaw_deg + yaw_rate_deg_s * t).to_radians(),
        }
    }

    pub fn state(&self, t: f64) -> State {
        match *self {
            TrajectorySpec::Spiral {
                centre_m,
                radius_m,
                period_s,
                z_start_m,
                z_end_m,
                duration_s,
                ..
            } => {
                let w = 2.0 * std::f64::consts::PI / period_s;
                let climb = (z_end_m - z_start_m) / duration_s;
                let (s, c) = (w * t).sin_cos();
                let pos = Vector3::new(
                    centre_m[0] + radius_m * c,
                    centre_m[1] + radius_m * s,
                    z_start_m + climb * t,
                );
                let vel = Vector3::new(-radius_m * w * s, radius_m * w * c, climb);
                let acc = Vector3::new(-radius_m * w * w * c, -radius_m * w * w * s, 0.0);
                State {
                    t,
                    pos,
                    vel,
                    acc,
                    att: attitude_for(&acc, self.yaw(t)),
                }
            }
            TrajectorySpec::Shuttle {
                from_m,
                to_m,
                period_s,
                ..
            } => {
                let w = 2.0 * std::f64::consts::PI / period_s;
                let (a, b) = (Vector3::from(from_m), Vector3::from(to_m));
                let d = b - a;
                let (s, c) = (w * t).sin_cos();
                let acc = d * (w * w / 2.0 * c);
                State {
                    t,
                    pos: a + d * ((1.0 - c) / 2.0),
                    vel: d * (w / 2.0 * s),
                    acc,
                    att: attitude_for(&acc, self.yaw(t)),
                }
            }
        }
    }
}

/// The attitude whose thrust (body up) axis is along `acc + g` with heading `yaw` (radians,
/// from room +X toward +Y).
pub fn attitude_for(acc: &Vector3<f64>, yaw: f64) -> Rotation3<f64> {
    let up = (acc + Vector3::new(0.0, 0.0, G)).normalize();
    let heading = Vector3::new(yaw.cos(), yaw.sin(), 0.0);
    let x = (heading - up * heading.dot(&up)).normalize();
    let y = up.cross(&x);
    Rotation3::from_matrix_unchecked(Matrix3::from_columns(&[x, y, up]))
}

/// FRD body vector -> FLU body vector.
pub fn frd_to_flu(v: &Vector3<f64>) -> Vector3<f64> {
    Vector3::new(v.x, -v.y, -v.z)
}

/// FLU body vector -> FRD body vector (the same half-turn about x: its own inverse).
pub fn flu_to_frd(v: &Vector3<f64>) -> Vector3<f64> {
    frd_to_flu(v)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn frd_and_flu_body_vectors_convert_both_ways() {
        // A light 3 cm below the centre of gravity and 2 cm to the right: FRD (0, 0.02,
        // 0.03), FLU (0, -0.02, -0.03) (left and up are negative).
        let frd = Vector3::new(0.0, 0.02, 0.03);
        assert_eq!(frd_to_flu(&frd), Vector3::new(0.0, -0.02, -0.03));
        assert_eq!(flu_to_frd(&frd_to_flu(&frd)), frd);
        let flu = Vector3::new(0.1, 0.2, -0.3);
        assert_eq!(frd_to_flu(&flu_to_frd(&flu)), flu);
    }
}

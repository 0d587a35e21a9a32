//! Cascaded controllers: position (P, with velocity and acceleration feed-forward) -> velocity
//! (PI) -> thrust vector -> attitude (P on the rotation error, Lee, Leok and McClamroch, CDC
//! 2010) -> body rates (P) -> torques -> rotor thrusts. Without vision for
//! [`FAILSAFE_AFTER_US`], it holds a level attitude and descends at [`FAILSAFE_DESCENT`] on its
//! inertial vertical-speed estimate.

use nalgebra::{Matrix3, Rotation3, UnitQuaternion, Vector3, Vector4};

use crate::trajectory::{State as RefState, G};
use crate::vehicle::Quad;

/// Vision silence after which the failsafe takes over, microseconds.
pub const FAILSAFE_AFTER_US: u64 = 500_000;
const MAX_TILT: f64 = 0.5;
/// Vertical speed of the failsafe descent, m/s (negative: down).
pub const FAILSAFE_DESCENT: f64 = -0.3;
const MAX_SPEED: f64 = 2.0;

#[derive(Debug, Clone)]
pub struct Controller {
    kp_pos: f64,
    kp_vel: f64,
    ki_vel: f64,
    k_att: f64,
    k_rate: f64,
    vel_int: Vector3<f64>,
    pub failsafe: bool,
}

impl Default for Controller {
    fn default() -> Self {
        Self {
            kp_pos: 1.8,
            kp_vel: 3.5,
            ki_vel: 0.8,
            k_att: 9.0,
            k_rate: 25.0,
            vel_int: Vector3::zeros(),
            failsafe: false,
        }
    }
}

impl Controller {
    /// Rotor thrust commands.
    #[allow(clippy::too_many_arguments)]
    pub fn update(
        &mut self,
        quad: &Quad,
        reference: &RefState,
        yaw_ref: f64,
        pos: &Vector3<f64>,
        vel: &Vector3<f64>,
        att: &UnitQuaternion<f64>,
        rates: &Vector3<f64>,
        vision_age_us: u64,
        dt: f64,
    ) -> Vector4<f64> {
        let m = quad.p.mass;
        self.failsafe = vision_age_us > FAILSAFE_AFTER_US;
        let (thrust_dir, thrust) = if self.failsafe {
            // Level, descending at a slow vertical speed held on the inertial estimate.
            let az = (FAILSAFE_DESCENT - vel.z) * self.kp_vel;
            let tilt_cos = (att * Vector3::z()).z.max(0.5);
            (Vector3::z(), (m * (G + az) / tilt_cos).max(0.0))
        } else {
            let mut v_sp = (reference.pos - pos) * self.kp_pos + reference.vel;
            if v_sp.norm() > MAX_SPEED {
                v_sp = v_sp.normalize() * MAX_SPEED;
            }
            let ev = v_sp - vel;
            self.vel_int += ev * dt;
            self.vel_int = self.vel_int.map(|v| v.clamp(-2.0, 2.0));
            let a_sp = ev * self.kp_vel + self.vel_int * self.ki_vel + reference.acc;
            let mut f = (a_sp + Vector3::new(0.0, 0.0, G)) * m;
            // Limit the tilt.
            let horiz = Vector3::new(f.x, f.y, 0.0);
            let max_h = f.z.max(0.1) * MAX_TILT.tan();
            if horiz.norm() > max_h {
                let s = max_h / horiz.norm();
                f.x *= s;
                f.y *= s;
            }
            let body_z = att * Vector3::z();
            (f.normalize(), f.dot(&body_z).max(0.0))
        };
        // Desired attitude: body z along the thrust, heading yaw_ref.
        let heading = Vector3::new(yaw_ref.cos(), yaw_ref.sin(), 0.0);
        let yb = thrust_dir.cross(&heading).normalize();
        let xb = yb.cross(&thrust_dir);
        let rd = Rotation3::from_matrix_unchecked(Matrix3::from_columns(&[xb, yb, thrust_dir]));
        let r = att.to_rotation_matrix();
        let e = rd.matrix().transpose() * r.matrix() - r.matrix().transpose() * rd.matrix();
        let e_r = Vector3::new(e[(2, 1)], e[(0, 2)], e[(1, 0)]) * 0.5;
        let w_sp = -e_r * self.k_att;
        let i = quad.p.inertia;
        let dw = (w_sp - rates) * self.k_rate;
        let torque = Vector3::new(i.x * dw.x, i.y * dw.y, i.z * dw.z)
            + rates.cross(&Vector3::new(i.x * rates.x, i.y * rates.y, i.z * rates.z));
        quad.mix(thrust, &torque)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::vehicle::QuadParams;

    #[test]
    fn without_vision_it_levels_and_descends_slowly() {
        let mut q = Quad::hovering(QuadParams::default(), Vector3::new(0.0, 0.0, 2.0), 0.0);
        q.s.att = UnitQuaternion::from_euler_angles(0.2, -0.1, 0.0);
        let mut c = Controller::default();
        let reference = crate::trajectory::State {
            t: 0.0,
            pos: Vector3::new(1.0, 0.0, 2.0),
            vel: Vector3::zeros(),
            acc: Vector3::zeros(),
            att: Rotation3::identity(),
        };
        let dt = 1.0 / 600.0;
        for _ in 0..1200 {
            let s = q.s;
            let cmd = c.update(
                &q,
                &reference,
                0.0,
                &s.pos,
                &s.vel,
                &s.att,
                &s.rates,
                10 * FAILSAFE_AFTER_US,
                dt,
            );
            q.step(&cmd, dt);
        }
        assert!(c.failsafe);
        let (r, p, _) = q.s.att.euler_angles();
        assert!(r.abs() < 0.01 && p.abs() < 0.01, "not level: {r} {p}");
        // Sinking slowly.
        assert!(
            (q.s.vel.z - FAILSAFE_DESCENT).abs() < 0.05,
            "vz {}",
            q.s.vel.z
        );
    }
}

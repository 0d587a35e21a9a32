//! Quadrotor rigid-body dynamics and its IMU.
//!
//! State in the room frame (Z up) with a front-left-up body frame: position, velocity, attitude
//! (unit quaternion body -> room), body rates, and the four rotor thrusts. Each rotor follows
//! its command with a first-order lag; rotor thrusts act along body +z at the arms of an X
//! frame and make a yaw torque proportional to thrust; linear drag opposes the velocity;
//! gravity pulls down. Integrated with classical fourth-order Runge-Kutta (the quaternion is
//! renormalised after each step). The IMU measures specific force and body rates with white
//! noise and constant biases.

use nalgebra::{Matrix3, Matrix4, Quaternion, UnitQuaternion, Vector3, Vector4};
use rand::Rng;
use rand_distr::{Distribution, StandardNormal};

use crate::trajectory::G;

/// Physical parameters.
#[derive(Debug, Clone, Copy)]
pub struct QuadParams {
    pub mass: f64,
    pub inertia: Vector3<f64>,
    /// Centre to rotor, metres.
    pub arm: f64,
    /// Rotor time constant, seconds.
    pub motor_tau: f64,
    pub max_thrust: f64,
    /// Yaw torque per newton of thrust, metres.
    pub yaw_coeff: f64,
    /// Linear drag, N s / m.
    pub drag: f64,
}

impl Default for QuadParams {
    fn default() -> Self {
        Self {
            mass: 1.2,
            inertia: Vector3::new(0.012, 0.012, 0.022),
            arm: 0.2,
            motor_tau: 0.03,
            max_thrust: 8.0,
            yaw_coeff: 0.016,
            drag: 0.15,
        }
    }
}

/// The vehicle's state.
#[derive(Debug, Clone, Copy)]
pub struct QuadState {
    pub pos: Vector3<f64>,
    pub vel: Vector3<f64>,
    /// Body (FLU) -> room.
    pub att: UnitQuaternion<f64>,
    /// Body rates, rad/s.
    pub rates: Vector3<f64>,
    pub thrusts: Vector4<f64>,
}

/// Rotor positions (x forward, y left) and spin directions of the X frame.
fn rotors(arm: f64) -> [(f64, f64, f64); 4] {
    let a = arm / std::f64::consts::SQRT_2;
    // front-left CW, back-right CW, front-right CCW, back-left CCW (spin sign for yaw torque).
    [(a, a, -1.0), (-a, -a, -1.0), (a, -a, 1.0), (-a, a, 1.0)]
}

/// Maps rotor thrusts to (total thrust, body torques).
pub fn mixer_matrix(p: &QuadParams) -> Matrix4<f64> {
    let r = rotors(p.arm);
    let mut m = Matrix4::zeros();
    for (i, (x, y, s)) in r.iter().enumerate() {
        m[(0, i)] = 1.0;
        m[(1, i)] = *y; // roll torque = y * T
        m[(2, i)] = -*x; // pitch torque = -x * T
        m[(3, i)] = s * p.yaw_coeff;
    }
    m
}

#[derive(Clone, Copy)]
struct Deriv {
    dp: Vector3<f64>,
    dv: Vector3<f64>,
    dq: Quaternion<f64>,
    dw: Vector3<f64>,
    dt: Vector4<f64>,
}

/// The simulated quadrotor.
#[derive(Debug, Clone)]
pub struct Quad {
    pub p: QuadParams,
    pub s: QuadState,
    mix: Matrix4<f64>,
    /// Last computed acceleration (room frame), for the IMU.
    pub accel: Vector3<f64>,
}

impl Quad {
    /// Hovering at `pos`, level, yaw `yaw` (radians).
    pub fn hovering(p: QuadParams, pos: Vector3<f64>, yaw: f64) -> Self {
        let hover = p.mass * G / 4.0;
        Self {
            p,
            s: QuadState {
                pos,
                vel: Vector3::zeros(),
                att: UnitQuaternion::from_axis_angle(&Vector3::z_axis(), yaw),
                rates: Vector3::zeros(),
                thrusts: Vector4::repeat(hover),
            },
            mix: mixer_matrix(&p),
            accel: Vector3::zeros(),
        }
    }

    fn deriv(&self, s: &QuadState, cmd: &Vector4<f64>) -> Deriv {
        let p = &self.p;
        let wrench = self.mix * s.thrusts;
        let thrust_room = s.att * Vector3::new(0.0, 0.0, wrench[0]);
        let dv = (thrust_room - s.vel * p.drag) / p.mass - Vector3::new(0.0, 0.0, G);
        let tau = Vector3::new(wrench[1], wrench[2], wrench[3]);
        let i = Matrix3::from_diagonal(&p.inertia);
        let iw = i * s.rates;
        let dw = Vector3::new(
            (tau.x - s.rates.cross(&iw).x) / p.inertia.x,
            (tau.y - s.rates.cross(&iw).y) / p.inertia.y,
            (tau.z - s.rates.cross(&iw).z) / p.inertia.z,
        );
        let omega = Quaternion::new(0.0, s.rates.x, s.rates.y, s.rates.z);
        let dq = s.att.into_inner() * omega * 0.5;
        let clamped = cmd.map(|c| c.clamp(0.0, p.max_thrust));
        Deriv {
            dp: s.vel,
            dv,
            dq,
            dw,
            dt: (clamped - s.thrusts) / p.motor_tau,
        }
    }

    fn add(s: &QuadState, d: &Deriv, h: f64) -> QuadState {
        QuadState {
            pos: s.pos + d.dp * h,
            vel: s.vel + d.dv * h,
            att: UnitQuaternion::new_normalize(s.att.into_inner() + d.dq * h),
            rates: s.rates + d.dw * h,
            thrusts: s.thrusts + d.dt * h,
        }
    }

    /// Advances by `dt` with rotor thrust commands `cmd` (newtons).
    pub fn step(&mut self, cmd: &Vector4<f64>, dt: f64) {
        let s0 = self.s;
        let k1 = self.deriv(&s0, cmd);
        let k2 = self.deriv(&Self::add(&s0, &k1, dt / 2.0), cmd);
        let k3 = self.deriv(&Self::add(&s0, &k2, dt / 2.0), cmd);
        let k4 = self.deriv(&Self::add(&s0, &k3, dt), cmd);
        let w = |a: Vector3<f64>, b: Vector3<f64>, c: Vector3<f64>, d: Vector3<f64>| {
            (a + b * 2.0 + c * 2.0 + d) * (dt / 6.0)
        };
        let q = s0.att.into_inner() + (k1.dq + k2.dq * 2.0 + k3.dq * 2.0 + k4.dq) * (dt / 6.0);
        self.s = QuadState {
            pos: s0.pos + w(k1.dp, k2.dp, k3.dp, k4.dp),
            vel: s0.vel + w(k1.dv, k2.dv, k3.dv, k4.dv),
            att: UnitQuaternion::new_normalize(q),
            rates: s0.rates + w(k1.dw, k2.dw, k3.dw, k4.dw),
            thrusts: s0.thrusts + (k1.dt + k2.dt * 2.0 + k3.dt * 2.0 + k4.dt) * (dt / 6.0),
        };
        self.accel = self.deriv(&self.s, cmd).dv;
        // The floor.
        if self.s.pos.z < 0.0 {
            self.s.pos.z = 0.0;
            self.s.vel = Vector3::zeros();
        }
    }

    /// Rotor thrusts for a total thrust and body torques.
    pub fn mix(&self, thrust: f64, torque: &Vector3<f64>) -> Vector4<f64> {
        let inv = self.mix.try_inverse().unwrap_or_else(Matrix4::identity);
        (inv * Vector4::new(thrust, torque.x, torque.y, torque.z))
            .map(|t| t.clamp(0.0, self.p.max_thrust))
    }
}

/// IMU noise and biases.
#[derive(Debug, Clone, Copy)]
pub struct ImuParams {
    pub accel_noise: f64,
    pub gyro_noise: f64,
    pub accel_bias: Vector3<f64>,
    pub gyro_bias: Vector3<f64>,
}

impl Default for ImuParams {
    fn default() -> Self {
        Self {
            accel_noise: 0.05,
            gyro_noise: 0.002,
            accel_bias: Vector3::new(0.03, -0.02, 0.04),
            gyro_bias: Vector3::new(0.002, -0.003, 0.001),
        }
    }
}

/// One IMU sample: specific force (m/s^2) and body rates (rad/s), body FLU.
#[derive(Debug, Clone, Copy)]
pub struct ImuSample {
    pub accel: Vector3<f64>,
    pub gyro: Vector3<f64>,
}

pub fn imu_sample<R: Rng>(q: &Quad, imu: &ImuParams, rng: &mut R) -> ImuSample {
    let mut n = || -> f64 { StandardNormal.sample(rng) };
    let f_room = q.accel + Vector3::new(0.0, 0.0, G);
    let f_body = q.s.att.inverse_transform_vector(&f_room);
    ImuSample {
        accel: f_body + imu.accel_bias + Vector3::new(n(), n(), n()) * imu.accel_noise,
        gyro: q.s.rates + imu.gyro_bias + Vector3::new(n(), n(), n()) * imu.gyro_noise,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn hover_thrust_equals_weight() {
        let mut q = Quad::hovering(QuadParams::default(), Vector3::new(0.0, 0.0, 1.0), 0.3);
        let cmd = q.mix(q.p.mass * G, &Vector3::zeros());
        for _ in 0..6000 {
            q.step(&cmd, 1.0 / 600.0);
        }
        // Ten seconds later it is where it was.
        assert!(
            (q.s.pos - Vector3::new(0.0, 0.0, 1.0)).norm() < 1e-9,
            "{:?}",
            q.s.pos
        );
        assert!(q.s.rates.norm() < 1e-12);
    }

    #[test]
    fn free_fall_follows_gravity_and_drag() {
        let p = QuadParams {
            drag: 0.0,
            motor_tau: 1e-3,
            ..QuadParams::default()
        };
        let mut q = Quad::hovering(p, Vector3::new(0.0, 0.0, 100.0), 0.0);
        q.s.thrusts = Vector4::zeros();
        let zero = Vector4::zeros();
        let dt = 1.0 / 600.0;
        for _ in 0..600 {
            q.step(&zero, dt);
        }
        // z = 100 - g t^2 / 2 after 1 s (RK4 is exact for constant acceleration).
        assert!(
            (q.s.pos.z - (100.0 - G / 2.0)).abs() < 1e-9,
            "{}",
            q.s.pos.z
        );
        assert!((q.s.vel.z + G).abs() < 1e-9);
    }

    #[test]
    fn mixer_produces_the_asked_wrench() {
        let q = Quad::hovering(QuadParams::default(), Vector3::zeros(), 0.0);
        let t = q.mix(12.0, &Vector3::new(0.1, -0.05, 0.02));
        let w = mixer_matrix(&q.p) * t;
        assert!((w - Vector4::new(12.0, 0.1, -0.05, 0.02)).norm() < 1e-12);
    }
}

//! Mahony complementary filter: the gyro integrated, its drift corrected toward the measured
//! specific force and a heading measurement, with a gyro-bias integral. The specific force is
//! compared with what the vehicle's acceleration (from the position estimator's velocity)
//! plus gravity predicts in the body frame, not with gravity alone, as a velocity-aided AHRS
//! does (ArduPilot's DCM with GPS: Premerlani and Bizard, "Direction Cosine Matrix IMU:
//! Theory", 2009, centrifugal correction): unaided, a banked turn's specific force reads as
//! "up" and the tilt follows it (small-6dof's 7 degree banks: 4.4 deg tilt RMS).

use nalgebra::{UnitQuaternion, Vector3};

/// m/s^2.
const GRAVITY: f64 = 9.80665;
/// The low-pass time constant on the differenced velocity that aids the filter, seconds.
const AIDING_TAU_S: f64 = 0.1;

#[derive(Debug, Clone)]
pub struct Ahrs {
    pub q: UnitQuaternion<f64>,
    pub gyro_bias: Vector3<f64>,
    kp: f64,
    ki: f64,
    k_yaw: f64,
    /// The last velocity it was given (room frame, m/s), and the vehicle's acceleration from
    /// it: differenced and low-passed, as a GPS-aided AHRS differences its GPS velocity.
    velocity: Option<Vector3<f64>>,
    accel_room: Vector3<f64>,
}

impl Ahrs {
    pub fn new(q: UnitQuaternion<f64>) -> Self {
        Self {
            q,
            gyro_bias: Vector3::zeros(),
            kp: 1.0,
            ki: 0.05,
            k_yaw: 0.5,
            velocity: None,
            accel_room: Vector3::zeros(),
        }
    }

    /// The gain of the heading correction, 1/s (0.5 by default, for a noisy compass).
    pub fn with_heading_gain(mut self, k: f64) -> Self {
        self.k_yaw = k;
        self
    }

    /// One step with body-frame (FLU) gyro and accelerometer, the vehicle's velocity in the
    /// room frame (m/s, Z up: the position estimator's, whose changes give the acceleration
    /// the specific force is compared with) and a heading measurement (radians, from room +X
    /// toward +Y).
    pub fn update(
        &mut self,
        gyro: &Vector3<f64>,
        accel: &Vector3<f64>,
        velocity_room: &Vector3<f64>,
        heading: f64,
        dt: f64,
    ) {
        let raw = self
            .velocity
            .map_or_else(Vector3::zeros, |v| (velocity_room - v) / dt);
        self.velocity = Some(*velocity_room);
        self.accel_room += (raw - self.accel_room) * (dt / (AIDING_TAU_S + dt));
        let mut e = Vector3::zeros();
        let expected = self.accel_room + Vector3::new(0.0, 0.0, GRAVITY);
        if let (Some(a), Some(f)) = (accel.try_normalize(1e-6), expected.try_normalize(1e-6)) {
            // Predicted specific-force direction in the body frame versus the measured one.
            let predicted = self.q.inverse_transform_vector(&f);
            e += a.cross(&predicted);
        }
        let (_, _, yaw) = self.q.euler_angles();
        let dy = fisheye_mocap::geometry::math::wrap_angle(heading - yaw);
        e += self
            .q
            .inverse_transform_vector(&Vector3::new(0.0, 0.0, dy * self.k_yaw));
        self.gyro_bias -= e * (self.ki * dt);
        let w = gyro - self.gyro_bias + e * self.kp;
        self.q *= UnitQuaternion::from_scaled_axis(w * dt);
        self.q.renormalize();
    }
}

//! Mahony complementary filter: the gyro integrated, its drift corrected toward the measured
//! gravity direction and a heading measurement, with a gyro-bias integral.

use nalgebra::{UnitQuaternion, Vector3};

#[derive(Debug, Clone)]
pub struct Ahrs {
    pub q: UnitQuaternion<f64>,
    pub gyro_bias: Vector3<f64>,
    kp: f64,
    ki: f64,
    k_yaw: f64,
}

impl Ahrs {
    pub fn new(q: UnitQuaternion<f64>) -> Self {
        Self {
            q,
            gyro_bias: Vector3::zeros(),
            kp: 1.0,
            ki: 0.05,
            k_yaw: 0.5,
        }
    }

    /// The gain of the heading correction, 1/s (0.5 by default, for a noisy compass).
    pub fn with_heading_gain(mut self, k: f64) -> Self {
        self.k_yaw = k;
        self
    }

    /// One step with body-frame (FLU) gyro and accelerometer and a heading measurement
    /// (radians, from room +X toward +Y).
    pub fn update(&mut self, gyro: &Vector3<f64>, accel: &Vector3<f64>, heading: f64, dt: f64) {
        let mut e = Vector3::zeros();
        if let Some(a) = accel.try_normalize(1e-6) {
            // Predicted "up" in the body frame versus the measured specific-force direction.
            let up = self.q.inverse_transform_vector(&Vector3::z());
            e += a.cross(&up);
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

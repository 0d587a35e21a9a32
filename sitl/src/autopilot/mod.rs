//! The built-in autopilot that the SITL flies with, standing in for PX4 or ArduPilot.
//!
//! * [`ahrs`]: attitude from the gyro, corrected by the accelerometer (tilt) and a heading
//!   sensor (yaw), a Mahony complementary filter (Mahony, Hamel and Pflimlin, IEEE TAC 2008);
//! * [`estimator`]: position, velocity and accelerometer bias by a Kalman filter driven by the
//!   IMU, fusing vision positions at their capture time by rewinding its state history;
//! * [`control`]: cascaded position, velocity, attitude and rate controllers and the failsafe
//!   (no vision for a while: hold level attitude and descend slowly);
//! * [`endpoint`]: its MAVLink side on UDP: HEARTBEAT, ATTITUDE, TIMESYNC answers, and
//!   VISION_POSITION_ESTIMATE in.

pub mod ahrs;
pub mod control;
pub mod endpoint;
pub mod estimator;

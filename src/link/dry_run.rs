//! What `run --dry-run` prints for each message instead of sending it: one JSON line with the
//! fields a user checks (time, NED position, attitude, variances, reset counter).

use mavlink::dialects::common::MavMessage;

/// A message as `--dry-run` prints it.
#[derive(serde::Serialize)]
pub(super) struct DryRun {
    message: &'static str,
    usec: u64,
    x: f32,
    y: f32,
    z: f32,
    roll: f32,
    pitch: f32,
    yaw: f32,
    var_x: f32,
    var_y: f32,
    var_z: f32,
    reset_counter: u8,
}

impl From<&MavMessage> for DryRun {
    fn from(m: &MavMessage) -> Self {
        match m {
            MavMessage::VISION_POSITION_ESTIMATE(v) => DryRun {
                message: "VISION_POSITION_ESTIMATE",
                usec: v.usec,
                x: v.x,
                y: v.y,
                z: v.z,
                roll: v.roll,
                pitch: v.pitch,
                yaw: v.yaw,
                var_x: v.covariance[0],
                var_y: v.covariance[6],
                var_z: v.covariance[11],
                reset_counter: v.reset_counter,
            },
            MavMessage::ODOMETRY(o) => DryRun {
                message: "ODOMETRY",
                usec: o.time_usec,
                x: o.x,
                y: o.y,
                z: o.z,
                roll: 0.0,
                pitch: 0.0,
                yaw: 0.0,
                var_x: o.pose_covariance[0],
                var_y: o.pose_covariance[6],
                var_z: o.pose_covariance[11],
                reset_counter: o.reset_counter,
            },
            _ => DryRun {
                message: "other",
                usec: 0,
                x: 0.0,
                y: 0.0,
                z: 0.0,
                roll: 0.0,
                pitch: 0.0,
                yaw: 0.0,
                var_x: 0.0,
                var_y: 0.0,
                var_z: 0.0,
                reset_counter: 0,
            },
        }
    }
}

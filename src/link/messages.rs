//! Building the messages we send, from our estimates.
//!
//! Positions go out in the autopilot's local NED frame (the room is rotated by its heading, see
//! [`crate::geometry::RoomToNed`]), with the light's offset from the centre of gravity removed
//! using the autopilot's own attitude when the daemon handles the lever arm. With one light the
//! attitude fields echo the autopilot's ATTITUDE (a single light observes none, and both
//! ArduPilot and PX4 misbehave when the sent attitude disagrees with theirs); with a
//! constellation they are ours, with their covariance (the roll, pitch, yaw block from the
//! attitude filter's, [`euler_with_covariance`]), and the position is the centre of gravity's.
//! A constellation's position-only fix (no pose solved: the attitude only predicted) sends the
//! centre of gravity with the autopilot's own attitude echoed at [`ECHOED_ANGLE_VAR`], so that
//! neither autopilot takes a prediction for a measurement: ArduPilot reads one angle error
//! (the root of the three variances, clamped to VISO_YAW_M_NSE..1.5 rad, AP_VisualOdom_MAV)
//! and EKF3 fuses yaw only with EK3_SRC1_YAW 6; PX4 fuses the yaw only with EKF2_EV_CTRL's yaw
//! bit, at max(our yaw variance, EKF2_EVA_NOISE^2), and floors its EV position variance at the
//! largest angle variance when it does not (ev_pos_control.cpp, ev_height_control.cpp), so a
//! huge variance meaning "ignore" would ruin the position: an echo carries no information at
//! any variance.
//! The covariance is the 6x6 upper triangle (row-major): position variances at indices 0, 6
//! and 11 with their cross terms, and the angle variances at 15, 18 and 20 (ours, or
//! [`ECHOED_ANGLE_VAR`] when echoed: see there why it is not larger). Every builder returns
//! `None` rather than put a non-finite number on the wire.

use mavlink::dialects::common::{
    MavAutopilot, MavCmd, MavEstimatorType, MavFrame, MavMessage, MavModeFlag, MavState, MavType,
    COMMAND_LONG_DATA, HEARTBEAT_DATA, ODOMETRY_DATA, TIMESYNC_DATA, VISION_POSITION_ESTIMATE_DATA,
};
use nalgebra::{Matrix3, Rotation3, Vector3};

use super::settings::{LeverArm, OriginConfig};
use crate::fusion::{BodyAttitude, FixKind, OutgoingEstimate};
use crate::geometry::{FrdVector, FrdVelocity, NedPoint, NedVelocity, RoomToNed};

/// Variance (rad^2) sent for the attitude fields, which echo the autopilot's own attitude
/// (a single light observes none): (0.01 rad)^2. Not larger: PX4's EKF2 floors the vision
/// position variance at the largest orientation variance (ev_height_control.cpp: a 1e4 sent
/// here made it fuse our heights with a variance of 1e4 m^2, so its height drifted off by
/// metres and it could not take off). 1e-4 equals PX4's own floor of 1 cm^2, so it inflates
/// nothing; neither autopilot fuses these angles with the README's settings (EKF2_EV_CTRL 3,
/// EK3_SRC1_YAW 1).
pub const ECHOED_ANGLE_VAR: f32 = 1.0e-4;
/// MAVLink message id of ATTITUDE.
pub const ATTITUDE_ID: u32 = 30;

/// The autopilot's attitude (from ATTITUDE): body FRD relative to NED, radians.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Attitude {
    pub roll: f64,
    pub pitch: f64,
    pub yaw: f64,
}

impl Attitude {
    pub const LEVEL: Attitude = Attitude {
        roll: 0.0,
        pitch: 0.0,
        yaw: 0.0,
    };

    /// Body FRD -> NED rotation, `Rz(yaw) Ry(pitch) Rx(roll)`.
    pub fn body_to_ned(&self) -> Rotation3<f64> {
        Rotation3::from_euler_angles(self.roll, self.pitch, self.yaw)
    }

    pub fn is_finite(&self) -> bool {
        self.roll.is_finite() && self.pitch.is_finite() && self.yaw.is_finite()
    }
}

/// A vision sample in NED, ready for the wire.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct VisionSample {
    pub usec: u64,
    pub position_ned: NedPoint,
    pub covariance_ned: Matrix3<f64>,
    pub velocity_ned: NedVelocity,
    pub velocity_covariance_ned: Matrix3<f64>,
    pub attitude: Attitude,
    /// With a constellation: the covariance of `attitude`'s roll, pitch and yaw (rad^2),
    /// ours; `None` when the attitude echoes the autopilot's.
    pub attitude_covariance: Option<Matrix3<f64>>,
    /// With a constellation: the angular rate in the body frame FRD, rad/s.
    pub rate_frd: Option<Vector3<f64>>,
    /// Its covariance in the body frame FRD, (rad/s)^2, from the attitude filter.
    pub rate_covariance_frd: Option<Matrix3<f64>>,
    pub reset_counter: u8,
}

/// Tilt assumed, one sigma per axis, radians, when the lever arm is removed without the
/// autopilot's attitude (10 degrees: an indoor multirotor in normal flight).
pub const UNKNOWN_TILT_SIGMA: f64 = 0.1745;

/// The covariance (NED) of removing the lever arm `offset_frd` as if the vehicle were level
/// and heading north when its attitude is not known: a tilt of [`UNKNOWN_TILT_SIGMA`] moves a
/// vertical offset sideways, and the unknown heading spreads a horizontal offset over a circle.
pub fn unknown_attitude_covariance(offset_frd: &Vector3<f64>) -> Matrix3<f64> {
    let h2 = offset_frd.x * offset_frd.x + offset_frd.y * offset_frd.y;
    let v2 = offset_frd.z * offset_frd.z;
    let t2 = UNKNOWN_TILT_SIGMA * UNKNOWN_TILT_SIGMA;
    Matrix3::from_diagonal(&Vector3::new(
        v2 * t2 + h2 / 2.0,
        v2 * t2 + h2 / 2.0,
        h2 * t2,
    ))
}

/// Roll, pitch, yaw (ZYX, radians) of a body FRD -> NED rotation, and the covariance of those
/// angles given the covariance `cov_ned` of the rotation's small rotation on the left (NED
/// frame): `J cov J^T`, with `J` the angles' derivative by central differences.
pub fn euler_with_covariance(
    body_to_ned: &Rotation3<f64>,
    cov_ned: &Matrix3<f64>,
) -> (Attitude, Matrix3<f64>) {
    let euler = |r: &Rotation3<f64>| {
        let (roll, pitch, yaw) = r.euler_angles();
        Vector3::new(roll, pitch, yaw)
    };
    let e0 = euler(body_to_ned);
    let h = 1e-6;
    let mut j = Matrix3::zeros();
    for k in 0..3 {
        let mut d = Vector3::zeros();
        d[k] = h;
        let plus = euler(&(Rotation3::new(d) * body_to_ned));
        let minus = euler(&(Rotation3::new(-d) * body_to_ned));
        // Angles wrap at +-pi.
        let col = (plus - minus).map(crate::geometry::math::wrap_angle);
        j.set_column(k, &(col / (2.0 * h)));
    }
    (
        Attitude {
            roll: e0.x,
            pitch: e0.y,
            yaw: e0.z,
        },
        j * cov_ned * j.transpose(),
    )
}

/// Our attitude (body FRD -> room, its small rotation's covariance in the room frame) as the
/// wire has it: roll, pitch, yaw of body FRD -> NED with their covariance.
fn attitude_to_ned(room: &RoomToNed, a: &BodyAttitude) -> (Attitude, Matrix3<f64>) {
    euler_with_covariance(
        &(room.rotation() * a.body_to_room),
        &room.covariance_to_ned(&a.covariance),
    )
}

/// Converts an estimate to NED and removes the lever arm. Without the autopilot's attitude the
/// lever arm is removed as if level and its doubt added to the covariance
/// ([`unknown_attitude_covariance`]), so the sigma gate withholds the fix when that doubt is
/// too large. An estimate with its own attitude (a constellation) is the centre of gravity's
/// already: it goes out with that attitude and its covariance, and the autopilot's is not used.
pub fn vision_sample(
    est: &OutgoingEstimate,
    room: &RoomToNed,
    attitude: Option<Attitude>,
    lever: LeverArm,
    light_offset_frd: &FrdVector,
    usec: u64,
    reset_counter: u8,
) -> Option<VisionSample> {
    let mut covariance_ned = room.covariance_to_ned(&est.covariance);
    let (position_ned, att, attitude_covariance, rate_frd, rate_covariance_frd) =
        match &est.attitude {
            Some(predicted) if est.kind == FixKind::PositionOnly => {
                // The centre of gravity's, measured; the attitude only predicted, so not
                // handed over as a measurement: the autopilot's own echoed back (no
                // information: its innovation is its own lag) with ECHOED_ANGLE_VAR, as with
                // one light. Without its attitude, our prediction with the doubt it has.
                let (att, cov) = match attitude.filter(Attitude::is_finite) {
                    Some(theirs) => (theirs, None),
                    None => {
                        let (a, c) = attitude_to_ned(room, predicted);
                        (a, Some(c))
                    }
                };
                (room.point_to_ned(&est.position), att, cov, None, None)
            }
            Some(ours) => {
                // The centre of gravity's already, with our attitude.
                let (att, cov) = attitude_to_ned(room, ours);
                let rate = ours.body_to_room.inverse_transform_vector(&ours.rate_room);
                let b = ours.body_to_room.matrix();
                let rate_cov = b.transpose() * ours.rate_covariance * b;
                (
                    room.point_to_ned(&est.position),
                    att,
                    Some(cov),
                    Some(rate),
                    Some(rate_cov),
                )
            }
            None => {
                let known = attitude.filter(Attitude::is_finite);
                let att = known.unwrap_or(Attitude::LEVEL);
                let light_ned = room.point_to_ned(&est.position);
                let position_ned = match lever {
                    LeverArm::Daemon => {
                        if known.is_none() {
                            covariance_ned += unknown_attitude_covariance(&light_offset_frd.0);
                        }
                        NedPoint(light_ned.0 - att.body_to_ned() * light_offset_frd.0)
                    }
                    LeverArm::Autopilot => light_ned,
                };
                (position_ned, att, None, None, None)
            }
        };
    let s = VisionSample {
        usec,
        position_ned,
        covariance_ned,
        velocity_ned: room.velocity_to_ned(&est.velocity),
        velocity_covariance_ned: room.covariance_to_ned(&est.velocity_covariance),
        attitude: att,
        attitude_covariance,
        rate_frd,
        rate_covariance_frd,
        reset_counter,
    };
    let finite = s.position_ned.is_finite()
        && s.covariance_ned.iter().all(|v| v.is_finite())
        && s.velocity_ned.is_finite()
        && s.attitude.is_finite()
        && attitude_covariance.is_none_or(|c| c.iter().all(|v| v.is_finite()))
        && rate_frd.is_none_or(|r| r.iter().all(|v| v.is_finite()))
        && rate_covariance_frd.is_none_or(|c| c.iter().all(|v| v.is_finite()));
    finite.then_some(s)
}

/// The largest standard deviation of a position covariance (the square root of its largest
/// eigenvalue), metres; NaN when the matrix is not finite.
pub fn largest_sigma(cov: &Matrix3<f64>) -> f64 {
    if !cov.iter().all(|v| v.is_finite()) {
        return f64::NAN;
    }
    let sym = (cov + cov.transpose()) * 0.5;
    sym.symmetric_eigenvalues().max().max(0.0).sqrt()
}

/// Index of `(i, j)`, `i <= j`, in a row-major upper triangle of a 6x6 matrix.
pub const fn upper_index(i: usize, j: usize) -> usize {
    i * 6 - i * (i.saturating_sub(1)) / 2 + (j - i)
}

/// The 6x6 upper triangle: the position block, and the angles' block (ours with a
/// constellation, else [`ECHOED_ANGLE_VAR`] on the diagonal). Position and attitude are
/// filtered apart, so there are no cross terms.
fn pose_covariance(pos: &Matrix3<f64>, angles: Option<&Matrix3<f64>>) -> Option<[f32; 21]> {
    let mut c = [0.0f32; 21];
    for i in 0..3 {
        for j in i..3 {
            c[upper_index(i, j)] = pos[(i, j)] as f32;
        }
    }
    match angles {
        Some(a) => {
            for i in 0..3 {
                for j in i..3 {
                    c[upper_index(i + 3, j + 3)] = a[(i, j)] as f32;
                }
            }
        }
        None => {
            for k in 3..6 {
                c[upper_index(k, k)] = ECHOED_ANGLE_VAR;
            }
        }
    }
    c.iter().all(|v| v.is_finite()).then_some(c)
}

fn finite32(v: &[f32]) -> bool {
    v.iter().all(|x| x.is_finite())
}

/// The position (NED, metres) and its 3x3 covariance of a received VISION_POSITION_ESTIMATE:
/// the inverse of [`vision_position_estimate`]'s layout. `None` if anything is non-finite.
pub fn decode_vision_position(
    v: &VISION_POSITION_ESTIMATE_DATA,
) -> Option<(Vector3<f64>, Matrix3<f64>)> {
    let ned = Vector3::new(f64::from(v.x), f64::from(v.y), f64::from(v.z));
    let cov = Matrix3::from_fn(|i, j| f64::from(v.covariance[upper_index(i.min(j), i.max(j))]));
    (ned.iter().all(|x| x.is_finite()) && cov.iter().all(|x| x.is_finite())).then_some((ned, cov))
}

/// VISION_POSITION_ESTIMATE.
pub fn vision_position_estimate(s: &VisionSample) -> Option<MavMessage> {
    let covariance = pose_covariance(&s.covariance_ned, s.attitude_covariance.as_ref())?;
    let d = VISION_POSITION_ESTIMATE_DATA {
        usec: s.usec,
        x: s.position_ned.0.x as f32,
        y: s.position_ned.0.y as f32,
        z: s.position_ned.0.z as f32,
        roll: s.attitude.roll as f32,
        pitch: s.attitude.pitch as f32,
        yaw: s.attitude.yaw as f32,
        covariance,
        reset_counter: s.reset_counter,
    };
    finite32(&[d.x, d.y, d.z, d.roll, d.pitch, d.yaw])
        .then_some(MavMessage::VISION_POSITION_ESTIMATE(d))
}

/// ODOMETRY in MAV_FRAME_LOCAL_FRD with body-frame (FRD) velocity.
pub fn odometry(s: &VisionSample) -> Option<MavMessage> {
    let pose_covariance = pose_covariance(&s.covariance_ned, s.attitude_covariance.as_ref())?;
    let rb = s.attitude.body_to_ned();
    let v_body = FrdVelocity(rb.inverse_transform_vector(&s.velocity_ned.0));
    let vc = rb.matrix().transpose() * s.velocity_covariance_ned * rb.matrix();
    let mut velocity_covariance = [0.0f32; 21];
    for i in 0..3 {
        for j in i..3 {
            velocity_covariance[upper_index(i, j)] = vc[(i, j)] as f32;
        }
    }
    // The angular rates: ours with a constellation (the attitude filter's, at the capture
    // time); without, not observed, ECHOED_ANGLE_VAR as for the echoed angles.
    match &s.rate_covariance_frd {
        Some(rc) => {
            for i in 0..3 {
                for j in i..3 {
                    velocity_covariance[upper_index(i + 3, j + 3)] = rc[(i, j)] as f32;
                }
            }
        }
        None => {
            for k in 3..6 {
                velocity_covariance[upper_index(k, k)] = ECHOED_ANGLE_VAR;
            }
        }
    }
    let rate = s.rate_frd.unwrap_or_else(Vector3::zeros);
    let q = nalgebra::UnitQuaternion::from_rotation_matrix(&rb);
    let d = ODOMETRY_DATA {
        time_usec: s.usec,
        x: s.position_ned.0.x as f32,
        y: s.position_ned.0.y as f32,
        z: s.position_ned.0.z as f32,
        q: [q.w as f32, q.i as f32, q.j as f32, q.k as f32],
        vx: v_body.0.x as f32,
        vy: v_body.0.y as f32,
        vz: v_body.0.z as f32,
        // Angular rates: ours with a constellation; else not observed, zero with the angle
        // variances above.
        rollspeed: rate.x as f32,
        pitchspeed: rate.y as f32,
        yawspeed: rate.z as f32,
        pose_covariance,
        velocity_covariance,
        frame_id: MavFrame::MAV_FRAME_LOCAL_FRD,
        child_frame_id: MavFrame::MAV_FRAME_BODY_FRD,
        reset_counter: s.reset_counter,
        estimator_type: MavEstimatorType::MAV_ESTIMATOR_TYPE_VISION,
        quality: -1,
    };
    let ok = finite32(&[
        d.x,
        d.y,
        d.z,
        d.vx,
        d.vy,
        d.vz,
        d.rollspeed,
        d.pitchspeed,
        d.yawspeed,
    ]) && finite32(&d.q)
        && finite32(&d.velocity_covariance);
    ok.then_some(MavMessage::ODOMETRY(d))
}

/// Our HEARTBEAT: an onboard controller, not an autopilot.
pub fn heartbeat() -> MavMessage {
    MavMessage::HEARTBEAT(HEARTBEAT_DATA {
        custom_mode: 0,
        mavtype: MavType::MAV_TYPE_ONBOARD_CONTROLLER,
        autopilot: MavAutopilot::MAV_AUTOPILOT_INVALID,
        base_mode: MavModeFlag::empty(),
        system_status: MavState::MAV_STATE_ACTIVE,
        mavlink_version: 3,
    })
}

/// A TIMESYNC request (`tc1 = 0`) stamped with our time.
pub fn timesync_request(now_ns: i64, target_system: u8) -> MavMessage {
    MavMessage::TIMESYNC(TIMESYNC_DATA {
        tc1: 0,
        ts1: now_ns,
        target_system,
        target_component: 0,
    })
}

/// The answer to a TIMESYNC request.
pub fn timesync_response(now_ns: i64, their_ts1: i64, sys: u8, comp: u8) -> MavMessage {
    MavMessage::TIMESYNC(TIMESYNC_DATA {
        tc1: now_ns,
        ts1: their_ts1,
        target_system: sys,
        target_component: comp,
    })
}

/// MAV_CMD_SET_MESSAGE_INTERVAL for a message id at a rate.
pub fn set_message_interval(target_system: u8, message_id: u32, rate_hz: f64) -> MavMessage {
    MavMessage::COMMAND_LONG(COMMAND_LONG_DATA {
        param1: message_id as f32,
        param2: (1e6 / rate_hz) as f32,
        param3: 0.0,
        param4: 0.0,
        param5: 0.0,
        param6: 0.0,
        param7: 0.0,
        command: MavCmd::MAV_CMD_SET_MESSAGE_INTERVAL,
        target_system,
        target_component: 1,
        confirmation: 0,
    })
}

/// SET_GPS_GLOBAL_ORIGIN. The message set marks it superseded by MAV_CMD_DO_SET_GLOBAL_ORIGIN
/// (2025), but ArduPilot's EKF3 (4.7) takes its origin from this message, so it is still sent.
#[allow(deprecated)]
pub fn set_gps_global_origin(target_system: u8, o: &OriginConfig) -> MavMessage {
    use mavlink::dialects::common::SET_GPS_GLOBAL_ORIGIN_DATA;
    MavMessage::SET_GPS_GLOBAL_ORIGIN(SET_GPS_GLOBAL_ORIGIN_DATA {
        latitude: (o.lat_deg * 1e7).round() as i32,
        longitude: (o.lon_deg * 1e7).round() as i32,
        altitude: (o.alt_m * 1e3).round() as i32,
        target_system,
        time_usec: 0,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::geometry::RoomPoint;

    #[test]
    fn our_own_attitude_goes_out_in_ned_with_its_covariance() {
        use crate::fusion::BodyAttitude;
        // Level, heading 30 degrees from room +X toward room +Y; the room's X is north, so
        // room +Y is west and the NED yaw is -30 degrees.
        let flu_to_frd = Rotation3::from_matrix_unchecked(Matrix3::from_diagonal(&Vector3::new(
            1.0, -1.0, -1.0,
        )));
        let body_to_room = Rotation3::from_euler_angles(0.0, 0.0, 30f64.to_radians()) * flu_to_frd;
        let mut e = est(Vector3::new(1.0, 2.0, 0.5));
        e.attitude = Some(BodyAttitude {
            body_to_room,
            covariance: Matrix3::from_diagonal(&Vector3::new(1e-6, 2e-6, 4e-6)),
            rate_room: Vector3::new(0.0, 0.0, 0.5),
            rate_covariance: Matrix3::from_diagonal(&Vector3::new(1e-3, 2e-3, 3e-3)),
        });
        let room = RoomToNed::new(0.0);
        let s = vision_sample(
            &e,
            &room,
            None,
            LeverArm::Daemon,
            &FrdVector::new(0.0, 0.0, -0.03),
            7,
            0,
        )
        .unwrap();
        assert!(
            (s.attitude.yaw.to_degrees() + 30.0).abs() < 1e-9,
            "{:?}",
            s.attitude
        );
        assert!(s.attitude.roll.abs() < 1e-12 && s.attitude.pitch.abs() < 1e-12);
        // No lever arm (the pose is the centre of gravity's) and no doubt added for it.
        assert!((s.position_ned.0 - Vector3::new(1.0, -2.0, -0.5)).norm() < 1e-12);
        assert!((s.covariance_ned - room.covariance_to_ned(&e.covariance)).norm() < 1e-18);
        let c = s.attitude_covariance.unwrap();
        assert!((c[(2, 2)] - 4e-6).abs() < 1e-12, "{c}");
        // Roll and pitch take the room's x and y variances, rotated by the heading.
        assert!((c[(0, 0)] + c[(1, 1)] - 3e-6).abs() < 1e-12, "{c}");
        // Yawing left in the room is yawing left (negative) in NED: FRD rate z = -0.5.
        assert!((s.rate_frd.unwrap() - Vector3::new(0.0, 0.0, -0.5)).norm() < 1e-12);
        let Some(MavMessage::VISION_POSITION_ESTIMATE(v)) = vision_position_estimate(&s) else {
            panic!("no message");
        };
        assert!((f64::from(v.covariance[upper_index(5, 5)]) - 4e-6).abs() < 1e-10);
        assert!((f64::from(v.yaw) + 30f64.to_radians()).abs() < 1e-6);
        let Some(MavMessage::ODOMETRY(o)) = odometry(&s) else {
            panic!("no message");
        };
        assert!((f64::from(o.yawspeed) + 0.5).abs() < 1e-6);
        // The rates' covariance is the filter's, in FRD (a level body turned about room Z:
        // FRD x along the heading, y and z flipped), not a fixed 1e-4.
        let rc = |i, j| f64::from(o.velocity_covariance[upper_index(i, j)]);
        let heading = 30f64.to_radians();
        let (c, s_) = (heading.cos(), heading.sin());
        let x = c * c * 1e-3 + s_ * s_ * 2e-3;
        assert!((rc(3, 3) - x).abs() < 1e-9, "{}", rc(3, 3));
        assert!((rc(5, 5) - 3e-3).abs() < 1e-9, "{}", rc(5, 5));
        assert!(rc(3, 4).abs() > 1e-5, "the cross term is carried");
    }

    #[test]
    fn largest_sigma_is_that_of_the_longest_axis() {
        // Variances 1e-6 and 4e-6 on x and y, fully correlated: 5e-6 along the diagonal.
        let c = Matrix3::new(1e-6, 2e-6, 0.0, 2e-6, 4e-6, 0.0, 0.0, 0.0, 1e-6);
        assert!((largest_sigma(&c) - 5e-6f64.sqrt()).abs() < 1e-12);
        assert!(largest_sigma(&Matrix3::from_element(f64::NAN)).is_nan());
    }

    fn est(p: Vector3<f64>) -> OutgoingEstimate {
        OutgoingEstimate {
            seq: 1,
            capture_us: 10,
            made_us: 11,
            arrival_us: 10,
            position: RoomPoint(p),
            covariance: Matrix3::from_diagonal(&Vector3::new(1e-6, 4e-6, 9e-6)),
            velocity: crate::geometry::RoomVelocity::new(0.1, 0.0, 0.0),
            velocity_covariance: Matrix3::identity() * 1e-4,
            reset_epoch: 0,
            cameras: 2,
            attitude: None,
            kind: crate::fusion::FixKind::Light,
        }
    }

    #[test]
    fn a_position_only_fix_goes_out_at_the_centre_of_gravity_with_the_autopilots_attitude() {
        use crate::fusion::{BodyAttitude, FixKind};
        let room = RoomToNed::new(0.0);
        let ours = Rotation3::from_euler_angles(0.1, 0.0, 0.5);
        let mut e = est(Vector3::new(1.0, 2.0, 1.5));
        e.kind = FixKind::PositionOnly;
        e.attitude = Some(BodyAttitude {
            body_to_room: ours,
            covariance: Matrix3::identity() * 1e-3,
            rate_room: Vector3::new(0.0, 0.0, 1.0),
            rate_covariance: Matrix3::identity() * 1e-2,
        });
        let theirs = Attitude {
            roll: 0.02,
            pitch: -0.03,
            yaw: 1.2,
        };
        let off = FrdVector::new(0.0, 0.0, -0.5);
        let s = vision_sample(&e, &room, Some(theirs), LeverArm::Daemon, &off, 5, 0).unwrap();
        // No lever arm (the position is the centre of gravity's already), the covariance as
        // fused, the autopilot's attitude echoed at ECHOED_ANGLE_VAR, no rates of ours.
        assert!((s.position_ned.0 - Vector3::new(1.0, -2.0, -1.5)).norm() < 1e-12);
        assert!((s.covariance_ned - room.covariance_to_ned(&e.covariance)).norm() < 1e-18);
        assert_eq!(s.attitude, theirs);
        assert!(s.attitude_covariance.is_none() && s.rate_frd.is_none());
        let Some(MavMessage::VISION_POSITION_ESTIMATE(v)) = vision_position_estimate(&s) else {
            panic!("a message")
        };
        assert_eq!(v.covariance[15], ECHOED_ANGLE_VAR);
        assert_eq!(v.covariance[20], ECHOED_ANGLE_VAR);
        // Without the autopilot's attitude: our prediction, with the doubt it has.
        let s = vision_sample(&e, &room, None, LeverArm::Daemon, &off, 5, 0).unwrap();
        let (roll, pitch, yaw) = (room.rotation() * ours).euler_angles();
        assert!(
            (s.attitude.roll - roll).abs()
                + (s.attitude.pitch - pitch).abs()
                + (s.attitude.yaw - yaw).abs()
                < 1e-12
        );
        let c = s.attitude_covariance.unwrap();
        assert!((c.trace() - 3e-3).abs() < 1e-6, "{c}");
    }

    #[test]
    fn upper_triangle_indices_match_the_spec() {
        assert_eq!(upper_index(0, 0), 0);
        assert_eq!(upper_index(0, 5), 5);
        assert_eq!(upper_index(1, 1), 6);
        assert_eq!(upper_index(2, 2), 11);
        assert_eq!(upper_index(3, 3), 15);
        assert_eq!(upper_index(4, 4), 18);
        assert_eq!(upper_index(5, 5), 20);
    }

    #[test]
    fn room_to_ned_and_lever_arm() {
        // Room X points east (heading 90): room (1, 2, 1.5) is N = 2, E = 1, D = -1.5.
        let room = RoomToNed::new(90.0);
        let off = FrdVector::new(0.0, 0.0, -0.03);
        let s = vision_sample(
            &est(Vector3::new(1.0, 2.0, 1.5)),
            &room,
            None,
            LeverArm::Daemon,
            &off,
            5,
            0,
        )
        .unwrap();
        // The light is 3 cm above the centre of gravity: the CoG is 3 cm lower (larger D).
        assert!(
            (s.position_ned.0 - Vector3::new(2.0, 1.0, -1.47)).norm() < 1e-12,
            "{:?}",
            s.position_ned
        );
        // The room's x variance is east's now, plus the doubt of a level attitude assumed:
        // 3 cm up, tilted 10 degrees (one sigma), is 5.2 mm sideways.
        let lever_var = (0.03 * UNKNOWN_TILT_SIGMA).powi(2);
        assert!((s.covariance_ned[(1, 1)] - 1e-6 - lever_var).abs() < 1e-15);
        assert!((s.covariance_ned[(0, 0)] - 4e-6 - lever_var).abs() < 1e-15);
        assert!((s.covariance_ned[(2, 2)] - 9e-6).abs() < 1e-15);
        // With the autopilot's attitude there is no such doubt.
        let known = vision_sample(
            &est(Vector3::new(1.0, 2.0, 1.5)),
            &room,
            Some(Attitude::LEVEL),
            LeverArm::Daemon,
            &off,
            5,
            0,
        )
        .unwrap();
        assert!((known.covariance_ned[(1, 1)] - 1e-6).abs() < 1e-18);
        assert!((known.covariance_ned[(0, 0)] - 4e-6).abs() < 1e-18);
        assert_eq!(known.position_ned, s.position_ned);
        // Tilted 90 degrees in roll, the "up" offset points along east.
        let tilted = Attitude {
            roll: std::f64::consts::FRAC_PI_2,
            pitch: 0.0,
            yaw: 0.0,
        };
        let s2 = vision_sample(
            &est(Vector3::new(1.0, 2.0, 1.5)),
            &room,
            Some(tilted),
            LeverArm::Daemon,
            &off,
            5,
            0,
        )
        .unwrap();
        assert!(
            (s2.position_ned.0 - Vector3::new(2.0, 1.0 - 0.03, -1.5)).norm() < 1e-12,
            "{:?}",
            s2.position_ned
        );
        let s3 = vision_sample(
            &est(Vector3::new(1.0, 2.0, 1.5)),
            &room,
            None,
            LeverArm::Autopilot,
            &off,
            5,
            0,
        )
        .unwrap();
        assert!((s3.position_ned.0.z + 1.5).abs() < 1e-12);
    }

    #[test]
    fn messages_carry_covariance_and_refuse_non_finite_values() {
        let room = RoomToNed::new(0.0);
        let s = vision_sample(
            &est(Vector3::new(1.0, 2.0, 1.5)),
            &room,
            None,
            LeverArm::Daemon,
            &FrdVector::new(0.0, 0.0, 0.0),
            7,
            3,
        )
        .unwrap();
        let Some(MavMessage::VISION_POSITION_ESTIMATE(v)) = vision_position_estimate(&s) else {
            panic!("no message");
        };
        assert_eq!(v.usec, 7);
        assert_eq!(v.reset_counter, 3);
        assert!((v.covariance[0] - 1e-6).abs() < 1e-12);
        assert!((v.covariance[6] - 4e-6).abs() < 1e-12);
        assert!((v.covariance[11] - 9e-6).abs() < 1e-12);
        assert_eq!(v.covariance[15], ECHOED_ANGLE_VAR);
        let (ned, cov) = decode_vision_position(&v).unwrap();
        assert!((ned - s.position_ned.0).norm() < 1e-6);
        assert!((cov - s.covariance_ned).norm() < 1e-12);
        assert!(odometry(&s).is_some());
        let mut bad = est(Vector3::new(f64::NAN, 0.0, 0.0));
        assert!(vision_sample(
            &bad,
            &room,
            None,
            LeverArm::Daemon,
            &FrdVector::new(0.0, 0.0, 0.0),
            1,
            0
        )
        .is_none());
        bad = est(Vector3::new(1.0, 0.0, 0.0));
        bad.covariance[(0, 0)] = f64::INFINITY;
        assert!(vision_sample(
            &bad,
            &room,
            None,
            LeverArm::Daemon,
            &FrdVector::new(0.0, 0.0, 0.0),
            1,
            0
        )
        .is_none());
        let mut s_bad = s;
        s_bad.covariance_ned[(0, 0)] = 1e300; // overflows f32
        assert!(vision_position_estimate(&s_bad).is_none());
    }
}

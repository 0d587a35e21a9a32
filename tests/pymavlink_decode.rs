//! Our MAVLink bytes decoded by an independent implementation, pymavlink.
//!
//! Needs Python with pymavlink, so it is not part of the plain `cargo test`: run it with
//! `pip install pymavlink && cargo test --test pymavlink_decode -- --ignored` (CI does).
//! Set FISHEYE_MOCAP_PYTHON to choose the interpreter (default python3).

use fisheye_mocap::config::{LeverArm, OriginConfig};
use fisheye_mocap::fusion::OutgoingEstimate;
use fisheye_mocap::geometry::{FrdVector, RoomPoint, RoomToNed};
use fisheye_mocap::link::messages;
use mavlink::MavHeader;
use nalgebra::Matrix3;

#[test]
#[ignore = "needs pymavlink: pip install pymavlink && cargo test --test pymavlink_decode -- --ignored"]
fn pymavlink_decodes_our_messages() {
    let est = OutgoingEstimate {
        seq: 1,
        capture_us: 123_456_789,
        made_us: 0,
        arrival_us: 0,
        position: RoomPoint::new(1.25, -0.5, 1.1),
        covariance: Matrix3::new(1e-6, 2e-7, 0.0, 2e-7, 4e-6, 1e-7, 0.0, 1e-7, 9e-6),
        velocity: fisheye_mocap::geometry::RoomVelocity::new(0.1, 0.2, -0.05),
        velocity_covariance: Matrix3::identity() * 1e-4,
        reset_epoch: 0,
        cameras: 2,
        attitude: None,
        kind: fisheye_mocap::fusion::FixKind::Light,
    };
    let att = messages::Attitude {
        roll: 0.05,
        pitch: -0.02,
        yaw: 1.2,
    };
    let s = messages::vision_sample(
        &est,
        &RoomToNed::new(30.0),
        Some(att),
        LeverArm::Daemon,
        &FrdVector::new(0.0, 0.0, -0.03),
        est.capture_us,
        4,
    )
    .unwrap();
    let msgs = [
        messages::heartbeat(),
        messages::vision_position_estimate(&s).unwrap(),
        messages::odometry(&s).unwrap(),
        messages::timesync_request(987_654_321, 1),
        messages::set_message_interval(1, messages::ATTITUDE_ID, 50.0),
        messages::set_gps_global_origin(
            1,
            &OriginConfig {
                lat_deg: 48.1351,
                lon_deg: 11.582,
                alt_m: 0.0,
            },
        ),
    ];
    let mut bytes = Vec::new();
    for (i, m) in msgs.iter().enumerate() {
        mavlink::write_v2_msg(
            &mut bytes,
            MavHeader {
                system_id: 1,
                component_id: 197,
                sequence: i as u8,
            },
            m,
        )
        .unwrap();
    }
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("frames.bin");
    std::fs::write(&path, &bytes).unwrap();
    let python = std::env::var("FISHEYE_MOCAP_PYTHON").unwrap_or_else(|_| "python3".into());
    let out = std::process::Command::new(&python)
        .arg(concat!(
            env!("CARGO_MANIFEST_DIR"),
            "/scripts/decode_mavlink.py"
        ))
        .arg(&path)
        .output()
        .unwrap_or_else(|e| panic!("cannot run {python}: {e}"));
    assert!(
        out.status.success(),
        "pymavlink failed: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    let decoded: Vec<serde_json::Value> = String::from_utf8(out.stdout)
        .unwrap()
        .lines()
        .map(|l| serde_json::from_str(l).unwrap())
        .collect();
    let types: Vec<&str> = decoded
        .iter()
        .map(|d| d["mavpackettype"].as_str().unwrap())
        .collect();
    assert_eq!(
        types,
        [
            "HEARTBEAT",
            "VISION_POSITION_ESTIMATE",
            "ODOMETRY",
            "TIMESYNC",
            "COMMAND_LONG",
            "SET_GPS_GLOBAL_ORIGIN"
        ]
    );
    for d in &decoded {
        assert_eq!(d["_srcSystem"], 1);
        assert_eq!(d["_srcComponent"], 197);
    }
    let hb = &decoded[0];
    assert_eq!(hb["type"], 18); // MAV_TYPE_ONBOARD_CONTROLLER
    assert_eq!(hb["autopilot"], 8); // MAV_AUTOPILOT_INVALID
    let v = &decoded[1];
    let f = |k: &str| v[k].as_f64().unwrap();
    assert_eq!(v["usec"].as_u64().unwrap(), 123_456_789);
    assert!((f("x") - s.position_ned.0.x).abs() < 1e-6);
    assert!((f("y") - s.position_ned.0.y).abs() < 1e-6);
    assert!((f("z") - s.position_ned.0.z).abs() < 1e-6);
    assert!((f("yaw") - 1.2).abs() < 1e-6);
    let cov: Vec<f64> = v["covariance"]
        .as_array()
        .unwrap()
        .iter()
        .map(|c| c.as_f64().unwrap())
        .collect();
    assert_eq!(cov.len(), 21);
    assert!((cov[0] - s.covariance_ned[(0, 0)]).abs() < 1e-12);
    assert!((cov[6] - s.covariance_ned[(1, 1)]).abs() < 1e-12);
    assert!((cov[11] - s.covariance_ned[(2, 2)]).abs() < 1e-12);
    assert!((cov[1] - s.covariance_ned[(0, 1)]).abs() < 1e-12);
    assert_eq!(cov[15], f64::from(messages::ECHOED_ANGLE_VAR));
    assert_eq!(v["reset_counter"], 4);
    let o = &decoded[2];
    assert_eq!(o["frame_id"], 20); // MAV_FRAME_LOCAL_FRD
    assert_eq!(o["child_frame_id"], 12); // MAV_FRAME_BODY_FRD
    assert_eq!(decoded[3]["ts1"].as_i64().unwrap(), 987_654_321);
    assert_eq!(decoded[4]["command"], 511); // MAV_CMD_SET_MESSAGE_INTERVAL
    assert_eq!(decoded[4]["param1"].as_f64().unwrap(), 30.0);
    assert_eq!(decoded[4]["param2"].as_f64().unwrap(), 20_000.0);
    assert_eq!(decoded[5]["latitude"], 481_351_000);
}

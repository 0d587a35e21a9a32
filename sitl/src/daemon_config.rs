//! The daemon config a calibrated scenario gives: the calibrated lenses and camera poses, the
//! learned static lights, the scenario's sensor and the link to the autopilot. Every run of the
//! harness builds its daemon (in process, as a separate binary, or only its pipeline, for the
//! open-loop tables) from this one config, so that they all measure what ships.

use fisheye_mocap::camera::Lens;
use fisheye_mocap::config::{
    CameraConfig, Config, LeverArm, LinkConfig, PoseConfig, PoseSource, RoomConfig, StreamConfig,
    TimestampSource, VehicleConfig,
};
use fisheye_mocap::detect::{DetectorParams, StaticLight, TrackerParams};
use fisheye_mocap::geometry::CameraPose;
use nalgebra::UnitQuaternion;

use crate::scenario::Scenario;

/// The daemon config the calibration gives.
pub fn daemon_config(
    sc: &Scenario,
    lenses: &[Lens],
    poses: &[CameraPose],
    statics: &[Vec<StaticLight>],
    ap_port: u16,
) -> Config {
    let cameras = sc
        .cameras
        .iter()
        .zip(poses)
        .zip(statics)
        .enumerate()
        .map(|(i, ((c, pose), st))| {
            let q = UnitQuaternion::from_rotation_matrix(&pose.rot_cam_to_room);
            CameraConfig {
                name: c.name.clone(),
                id: i as u32,
                width: c.resolution,
                height: c.resolution,
                // The calibrated lens (the true one only with --true-intrinsics).
                lens: Some(lenses[i].clone()),
                lens_file: None,
                lens_resolution: Some([c.lens_resolution, c.lens_resolution]),
                pose: PoseSource::Known(PoseConfig {
                    centre_m: [pose.centre.0.x, pose.centre.0.y, pose.centre.0.z],
                    rotation_wxyz: [q.w, q.i, q.j, q.k],
                }),
                centroid_sigma_px: sc.evaluation.centroid_sigma_px,
                gain_e_per_dn: None,
                static_lights: st.clone(),
                device: None,
                pixel_format: None,
                source: Default::default(),
            }
        })
        .collect();
    Config {
        room: RoomConfig {
            heading_deg: 0.0,
            origin: None,
        },
        cameras,
        vehicle: match &sc.vehicle.lights_frd_m {
            Some(lights) => VehicleConfig {
                name: None,
                light_offset_frd_m: None,
                lights_frd_m: Some(lights.clone()),
                lever_arm: LeverArm::Daemon,
            },
            None => VehicleConfig::one_light(sc.vehicle.light_offset_frd_m, LeverArm::Daemon),
        },
        vehicles: Vec::new(),
        stream: StreamConfig {
            listen: "127.0.0.1:0".into(),
            ack: true,
            ..StreamConfig::default()
        },
        // The scenario's sensor, for the centroids' shot noise.
        detector: DetectorParams {
            gain_e_per_dn: sc.sensor.gain_e_per_dn,
            ..DetectorParams::default()
        },
        tracker: TrackerParams::default(),
        fusion: sc.fusion.clone().unwrap_or_default(),
        link: LinkConfig {
            address: format!("udpout:127.0.0.1:{ap_port}"),
            system_id: None,
            component_id: 197,
            target_system: 1,
            // Lockstep runs faster than real time: the wall-clock rate limit must not drop
            // estimates of simulated frames.
            rate_hz: 200.0,
            send_vision_position_estimate: true,
            send_odometry: false,
            lost_timeout_ms: 200,
            timestamps: TimestampSource::Source,
            max_sigma_m: 0.01,
            attitude_rate_hz: 50.0,
            signing_key: None,
        },
        pattern: None,
        ui: None,
        zenoh: None,
        vrpn: None,
    }
}

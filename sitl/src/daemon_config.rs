//! The daemon config a calibrated scenario gives: the calibrated lenses and camera poses, the
//! learned static lights, the scenario's sensor and the link to the autopilot. Every run of the
//! harness builds its daemon (in process, as a separate binary, or only its pipeline, for the
//! open-loop tables) from this one config, so that they all measure what ships.

use fisheye_mocap::camera::Lens;
use fisheye_mocap::config::{
    CameraConfig, Config, FleetVehicleConfig, LeverArm, LinkConfig, PoseConfig, PoseSource,
    RoomConfig, StreamConfig, TimestampSource, VehicleConfig,
};
use fisheye_mocap::detect::{DetectorParams, StaticLight, TrackerParams};
use fisheye_mocap::geometry::CameraPose;
use nalgebra::UnitQuaternion;

use crate::scenario::{FlownVehicle, Scenario};

/// How far from its pad the daemon looks for a single light before its first fix, metres (one
/// sigma; the pads scenario's are 0.5 m apart).
pub const PAD_SIGMA_M: f64 = 0.1;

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

/// `cfg` (one vehicle, from [`daemon_config`]) made the config of every vehicle flown: a
/// `[[vehicles]]` entry each, with its light or LEDs, the lever arm of `cfg`'s vehicle, and what
/// `pad_and_link` gives for vehicle `k`: the room position of its light on its take-off pad
/// (where a single light is looked for first, within [`PAD_SIGMA_M`]; a constellation needs
/// none) and its own link.
pub fn fleet_of(
    mut cfg: Config,
    vehicles: &[FlownVehicle],
    mut pad_and_link: impl FnMut(usize, &FlownVehicle) -> anyhow::Result<(Option<[f64; 3]>, LinkConfig)>,
) -> anyhow::Result<Config> {
    let lever_arm = cfg.vehicle.lever_arm;
    let mut entries = Vec::with_capacity(vehicles.len());
    for (k, v) in vehicles.iter().enumerate() {
        let (pad, link) = pad_and_link(k, v)?;
        let frd = crate::trajectory::flu_to_frd(&v.light_flu);
        let single = v.lights_frd_m.is_none();
        entries.push(FleetVehicleConfig {
            name: v.name.clone(),
            light_offset_frd_m: single.then_some([frd.x, frd.y, frd.z]),
            lights_frd_m: v.lights_frd_m.clone(),
            lever_arm,
            start_position_m: pad.filter(|_| single),
            start_sigma_m: PAD_SIGMA_M,
            link,
        });
    }
    cfg.vehicles = entries;
    cfg.vehicle = VehicleConfig::absent();
    cfg.link = LinkConfig::absent();
    Ok(cfg)
}

/// Where vehicle `v`'s light is at `t` on its reference trajectory (its pad at 0), room frame.
pub fn light_on_trajectory(v: &FlownVehicle, t: f64) -> [f64; 3] {
    let s = v.trajectory.state(t);
    let p = s.pos + s.att * v.light_flu;
    [p.x, p.y, p.z]
}

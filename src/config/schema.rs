//! The config file's sections as types: what each field means, its unit and its default.

use serde::{Deserialize, Serialize};

use crate::camera::Lens;
use crate::detect::{DetectorParams, StaticLight, TrackerParams};
use crate::fusion::FusionConfig;
use std::path::PathBuf;

use crate::link::settings::{LeverArm, LinkConfig, OriginConfig};

/// Where the room is on the Earth.
#[derive(Debug, Clone, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct RoomConfig {
    /// Heading of the room's +X axis, degrees clockwise from north.
    pub heading_deg: f64,
    /// EKF origin sent as SET_GPS_GLOBAL_ORIGIN (ArduPilot needs one to use vision).
    pub origin: Option<OriginConfig>,
}

/// A camera's pose in the room.
#[derive(Debug, Clone, PartialEq, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct PoseConfig {
    /// Camera centre in the room, metres.
    pub centre_m: [f64; 3],
    /// Rotation camera -> room as a unit quaternion `[w, x, y, z]`.
    pub rotation_wxyz: [f64; 4],
}

/// Where a camera's pose comes from: given (`pose = { centre_m, rotation_wxyz }`), or
/// `pose = "from pattern"`: solved when the daemon starts, from its first frames that show
/// exactly the five lights of the config's `[pattern]` (the drone's light off).
#[derive(Debug, Clone, PartialEq)]
pub enum PoseSource {
    Known(PoseConfig),
    FromPattern,
}

impl PoseSource {
    pub fn known(&self) -> Option<&PoseConfig> {
        match self {
            PoseSource::Known(p) => Some(p),
            PoseSource::FromPattern => None,
        }
    }

    pub fn known_mut(&mut self) -> Option<&mut PoseConfig> {
        match self {
            PoseSource::Known(p) => Some(p),
            PoseSource::FromPattern => None,
        }
    }
}

const FROM_PATTERN: &str = "from pattern";

impl Serialize for PoseSource {
    fn serialize<S: serde::Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
        match self {
            PoseSource::Known(p) => p.serialize(s),
            PoseSource::FromPattern => s.serialize_str(FROM_PATTERN),
        }
    }
}

impl<'de> Deserialize<'de> for PoseSource {
    fn deserialize<D: serde::Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
        struct V;
        impl<'de> serde::de::Visitor<'de> for V {
            type Value = PoseSource;
            fn expecting(&self, f: &mut std::fmt::Formatter) -> std::fmt::Result {
                f.write_str("a table { centre_m = [x, y, z], rotation_wxyz = [w, x, y, z] } or \"from pattern\"")
            }
            fn visit_str<E: serde::de::Error>(self, v: &str) -> Result<PoseSource, E> {
                if v == FROM_PATTERN {
                    Ok(PoseSource::FromPattern)
                } else {
                    Err(E::invalid_value(serde::de::Unexpected::Str(v), &self))
                }
            }
            fn visit_map<A: serde::de::MapAccess<'de>>(self, m: A) -> Result<PoseSource, A::Error> {
                PoseConfig::deserialize(serde::de::value::MapAccessDeserializer::new(m))
                    .map(PoseSource::Known)
            }
        }
        d.deserialize_any(V)
    }
}

/// The floor pattern, for cameras whose pose comes from it.
#[derive(Debug, Clone, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct PatternConfig {
    /// Index light first, then counter-clockwise seen from above; room frame, metres.
    pub lights_m: Vec<[f64; 3]>,
    /// Frames showing exactly the pattern's five lights that are averaged.
    #[serde(default = "default_pattern_frames")]
    pub frames: usize,
}

fn default_pattern_frames() -> usize {
    30
}

impl PatternConfig {
    pub fn pattern(&self) -> Result<crate::calib::LightPattern, crate::calib::PatternError> {
        crate::calib::LightPattern::from_lights_m(&self.lights_m)
    }
}

/// One camera.
#[derive(Debug, Clone, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct CameraConfig {
    pub name: String,
    /// Camera id in the frame stream's headers.
    pub id: u32,
    /// Tracking image size, pixels.
    pub width: u32,
    pub height: u32,
    /// The calibrated lens, inline; or give `lens_file`.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub lens: Option<Lens>,
    /// A calibration file written by `fisheye-mocap calibrate intrinsics` (relative paths are
    /// relative to the config file); it also gives `lens_resolution`.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub lens_file: Option<PathBuf>,
    /// Image size the lens parameters refer to (scaled to `width x height`); default: the
    /// tracking size.
    pub lens_resolution: Option<[u32; 2]>,
    pub pose: PoseSource,
    /// The floor of this camera's centroid noise, pixels (one sigma per axis): what the pixel
    /// noise does not explain (lens calibration, pixelisation), added in quadrature to each
    /// blob's own sigma, which the detector derives from the blob's signal and the frame's
    /// noise.
    #[serde(default = "default_centroid_sigma")]
    pub centroid_sigma_px: f64,
    /// This camera's sensor gain, electrons per DN, when it differs from
    /// `detector.gain_e_per_dn`.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub gain_e_per_dn: Option<f64>,
    /// Static lights to ignore, as written by `fisheye-mocap learn-static`.
    #[serde(default)]
    pub static_lights: Vec<StaticLight>,
    /// A V4L2 device to capture from (e.g. "/dev/video0"; needs a build with the `v4l2`
    /// feature); without it the camera's frames come over the frame stream.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub device: Option<PathBuf>,
    /// The device's pixel format: GREY (default), YUYV or MJPG.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub pixel_format: Option<String>,
    /// Where the daemon gets the camera's detections: `"local"` (default: its frames come to
    /// this process, over the frame stream or from `device`) or `"zenoh"` (a camera node on
    /// another host runs the camera and publishes its detections, `[zenoh]`; the camera node
    /// itself reads the frames as `"local"` would).
    #[serde(default, skip_serializing_if = "CameraSource::is_local")]
    pub source: CameraSource,
}

/// `cameras[].source`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Deserialize, Serialize)]
#[serde(rename_all = "lowercase")]
pub enum CameraSource {
    #[default]
    Local,
    Zenoh,
}

impl CameraSource {
    pub fn is_local(&self) -> bool {
        *self == CameraSource::Local
    }
}

fn default_centroid_sigma() -> f64 {
    0.05
}

#[derive(Debug, Clone, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct VehicleConfig {
    /// The vehicle's name: its VRPN tracker's ("vehicle" when absent).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub name: Option<String>,
    /// The one light's offset from the centre of gravity, body frame FRD (z down), metres.
    /// Required unless `lights_frd_m` is given.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub light_offset_frd_m: Option<[f64; 3]>,
    /// A constellation of 3 to 5 LEDs instead of one light, each from the centre of gravity,
    /// body frame FRD, metres: the daemon then estimates the attitude too
    /// (`fusion::constellation`).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub lights_frd_m: Option<Vec<[f64; 3]>>,
    #[serde(default = "default_lever_arm")]
    pub lever_arm: LeverArm,
}

impl VehicleConfig {
    /// The name its VRPN tracker goes by.
    pub fn name(&self) -> &str {
        self.name.as_deref().unwrap_or("vehicle")
    }

    /// No vehicle: what `[vehicle]` reads as when the file leaves it out (a file with
    /// `[[vehicles]]`).
    pub fn absent() -> Self {
        Self {
            name: None,
            light_offset_frd_m: None,
            lights_frd_m: None,
            lever_arm: default_lever_arm(),
        }
    }

    pub fn is_absent(&self) -> bool {
        self.name.is_none() && self.light_offset_frd_m.is_none() && self.lights_frd_m.is_none()
    }

    /// One light at `offset_frd_m`.
    pub fn one_light(offset_frd_m: [f64; 3], lever_arm: LeverArm) -> Self {
        Self {
            name: None,
            light_offset_frd_m: Some(offset_frd_m),
            lights_frd_m: None,
            lever_arm,
        }
    }

    /// The offset the link removes: the one light's; none with a constellation, whose pose is
    /// already that of the centre of gravity.
    pub fn lever_offset_frd_m(&self) -> [f64; 3] {
        match (&self.lights_frd_m, self.light_offset_frd_m) {
            (Some(_), _) | (None, None) => [0.0; 3],
            (None, Some(o)) => o,
        }
    }
}

fn default_lever_arm() -> LeverArm {
    LeverArm::Daemon
}

/// One of several vehicles (`[[vehicles]]`, issue 28): its name, its light, its take-off pad
/// and its own link (VISION_POSITION_ESTIMATE names no target system: each autopilot needs a
/// link of its own).
#[derive(Debug, Clone, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct FleetVehicleConfig {
    /// Its name: its VRPN tracker's, and how the status line and the log name it.
    pub name: String,
    /// Its one light's offset from the centre of gravity, body frame FRD, metres.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub light_offset_frd_m: Option<[f64; 3]>,
    /// A constellation (refused in a fleet for now: the field is here to say so by name).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub lights_frd_m: Option<Vec<[f64; 3]>>,
    #[serde(default = "default_lever_arm")]
    pub lever_arm: LeverArm,
    /// Its take-off pad: where its light is looked for before its first fix, and after its
    /// identity is lost (room frame, metres; the light's position, not the centre of gravity).
    /// Needed for one light; a constellation is found anywhere by its geometry and needs none.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub start_position_m: Option<[f64; 3]>,
    /// How far from the pad the light may be, metres (one sigma).
    #[serde(default = "default_start_sigma")]
    pub start_sigma_m: f64,
    /// Its link: every field of `[link]`.
    pub link: LinkConfig,
}

fn default_start_sigma() -> f64 {
    0.1
}

impl FleetVehicleConfig {
    /// As a `[vehicle]` section.
    pub fn vehicle(&self) -> VehicleConfig {
        VehicleConfig {
            name: Some(self.name.clone()),
            light_offset_frd_m: self.light_offset_frd_m,
            lights_frd_m: self.lights_frd_m.clone(),
            lever_arm: self.lever_arm,
        }
    }
}

/// One vehicle as the daemon runs it, from `[vehicle]` + `[link]` or from a `[[vehicles]]`
/// entry ([`Config::vehicle_entries`]).
#[derive(Debug, Clone)]
pub struct VehicleEntry {
    pub vehicle: VehicleConfig,
    pub link: LinkConfig,
    /// Its take-off pad and its doubt (a `[[vehicles]]` entry's), room frame, metres.
    pub start: Option<([f64; 3], f64)>,
    /// Where the config names its fields: "vehicle" / "link", or "vehicles[i]" /
    /// "vehicles[i].link".
    pub vehicle_field: String,
    pub link_field: String,
}

/// The frame stream the cameras (or the SITL) send to.
#[derive(Debug, Clone, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct StreamConfig {
    /// Listening address: `host:port` (TCP; loopback unless you name another) or
    /// `unix:PATH` (a Unix socket, mode 0660).
    #[serde(default = "default_stream_listen")]
    pub listen: String,
    /// Acknowledge each processed frame (the SITL's lockstep clock uses this).
    #[serde(default)]
    pub ack: bool,
    /// Most frame sources connected at once; one more is accepted and closed at once, logged.
    #[serde(default = "default_max_connections")]
    pub max_connections: usize,
    /// A frame must be complete this long after its first byte, or its connection is dropped.
    #[serde(default = "default_frame_timeout_ms")]
    pub frame_timeout_ms: u64,
    /// A connection that starts no frame for this long is closed.
    #[serde(default = "default_idle_timeout_s")]
    pub idle_timeout_s: u64,
    /// Listen beyond loopback. The frame stream has no authentication: whoever reaches the
    /// port can send frames that fly the vehicle, so an address other than loopback (or a
    /// Unix socket) is refused unless this says so.
    #[serde(default)]
    pub allow_remote: bool,
}

fn default_max_connections() -> usize {
    16
}

fn default_frame_timeout_ms() -> u64 {
    2000
}

fn default_idle_timeout_s() -> u64 {
    60
}

fn default_stream_listen() -> String {
    "127.0.0.1:5600".into()
}

impl Default for StreamConfig {
    fn default() -> Self {
        Self {
            listen: default_stream_listen(),
            ack: false,
            max_connections: default_max_connections(),
            frame_timeout_ms: default_frame_timeout_ms(),
            idle_timeout_s: default_idle_timeout_s(),
            allow_remote: false,
        }
    }
}

/// The whole file.
#[derive(Debug, Clone, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct Config {
    pub room: RoomConfig,
    pub cameras: Vec<CameraConfig>,
    /// The one vehicle; absent when the file has `[[vehicles]]`.
    #[serde(
        default = "VehicleConfig::absent",
        skip_serializing_if = "VehicleConfig::is_absent"
    )]
    pub vehicle: VehicleConfig,
    /// Several vehicles, each with its own link (`[[vehicles]]`, single lights for now);
    /// instead of `[vehicle]` and `[link]`.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub vehicles: Vec<FleetVehicleConfig>,
    #[serde(default)]
    pub stream: StreamConfig,
    #[serde(default)]
    pub detector: DetectorParams,
    #[serde(default)]
    pub tracker: TrackerParams,
    #[serde(default)]
    pub fusion: FusionConfig,
    /// The one vehicle's link; absent when the file has `[[vehicles]]`.
    #[serde(
        default = "LinkConfig::absent",
        skip_serializing_if = "LinkConfig::is_absent"
    )]
    pub link: LinkConfig,
    /// The floor pattern, needed by cameras with `pose = "from pattern"`.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub pattern: Option<PatternConfig>,
    /// The live view (`[ui] listen = "127.0.0.1:8080"`); off without the section.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub ui: Option<crate::ui::UiSettings>,
    /// Camera nodes on other hosts (`cameras[].source = "zenoh"`, `fisheye-mocap camera-node`).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub zenoh: Option<crate::net::ZenohSettings>,
    /// A VRPN server (`[vrpn] listen = "127.0.0.1:3883"`); off without the section.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub vrpn: Option<crate::vrpn::VrpnSettings>,
}

//! The daemon's configuration: one TOML file describing the room, the cameras, the vehicle,
//! fusion and the MAVLink link.
//!
//! Unknown fields are errors (a typo must not be silently ignored), and every error names the
//! file and the field (`cameras[1].lens.fx`). Lens parameters are validated when they are read
//! (see [`crate::camera`]). Example configs are in `config/`.

use std::path::{Path, PathBuf};

use nalgebra::{Quaternion, UnitQuaternion, Vector3};
use serde::{Deserialize, Serialize};

use crate::camera::{Camera, Lens, LensModel};
use crate::detect::{DetectorParams, StaticLight, TrackerParams};
use crate::fusion::TriangulationParams;
use crate::geometry::{CameraPose, RoomPoint};
pub use crate::link::settings::{LeverArm, LinkConfig, LinkSetup, OriginConfig, TimestampSource};

/// A configuration error: the file, the field and what was wrong.
#[derive(Debug, thiserror::Error)]
pub enum ConfigError {
    #[error("{path}: cannot read: {source}")]
    Read {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },
    #[error("{path}: {message}")]
    Parse { path: PathBuf, message: String },
    #[error("{path}: {field}: {message}")]
    Invalid {
        path: PathBuf,
        field: String,
        message: String,
    },
}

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
    pub fn pattern(&self) -> Result<crate::calib::LightPattern, String> {
        use crate::calib::LightPattern;
        LightPattern::from_lights_m(&self.lights_m).map_err(|e| LightPattern::lights_m_message(&e))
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
}

fn default_centroid_sigma() -> f64 {
    0.05
}

#[derive(Debug, Clone, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct VehicleConfig {
    /// The light's offset from the centre of gravity, body frame FRD (z down), metres.
    pub light_offset_frd_m: [f64; 3],
    #[serde(default = "default_lever_arm")]
    pub lever_arm: LeverArm,
}

fn default_lever_arm() -> LeverArm {
    LeverArm::Daemon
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
        }
    }
}

/// Fusion settings.
#[derive(Debug, Clone, Deserialize, Serialize)]
#[serde(deny_unknown_fields, default)]
pub struct FusionConfig {
    /// Rays whose capture times differ by less than this are one observation, microseconds.
    pub group_window_us: u64,
    /// How long to wait for the other cameras of a group, microseconds of capture time.
    pub group_timeout_us: u64,
    pub triangulation: TriangulationParams,
    /// White-acceleration noise of the constant-velocity filter, m/s^2 (one sigma).
    pub accel_noise: f64,
    /// Fixes further than this many sigmas from the filter's prediction are rejected.
    pub gate_sigma: f64,
}

impl Default for FusionConfig {
    fn default() -> Self {
        Self {
            group_window_us: 2_000,
            group_timeout_us: 20_000,
            triangulation: TriangulationParams::default(),
            accel_noise: 4.0,
            gate_sigma: 5.0,
        }
    }
}

/// The whole file.
#[derive(Debug, Clone, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct Config {
    pub room: RoomConfig,
    pub cameras: Vec<CameraConfig>,
    pub vehicle: VehicleConfig,
    #[serde(default)]
    pub stream: StreamConfig,
    #[serde(default)]
    pub detector: DetectorParams,
    #[serde(default)]
    pub tracker: TrackerParams,
    #[serde(default)]
    pub fusion: FusionConfig,
    pub link: LinkConfig,
    /// The floor pattern, needed by cameras with `pose = "from pattern"`.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub pattern: Option<PatternConfig>,
}

impl Config {
    /// What the link needs of this file.
    pub fn link_setup(&self) -> LinkSetup {
        LinkSetup {
            link: self.link.clone(),
            heading_deg: self.room.heading_deg,
            origin: self.room.origin,
            lever_arm: self.vehicle.lever_arm,
            light_offset_frd_m: self.vehicle.light_offset_frd_m,
        }
    }

    /// Reads and validates a config file.
    pub fn load(path: &Path) -> Result<Self, ConfigError> {
        let text = std::fs::read_to_string(path).map_err(|source| ConfigError::Read {
            path: path.to_owned(),
            source,
        })?;
        Self::parse(&text, path)
    }

    /// Parses and validates config text; `path` names it in errors.
    pub fn parse(text: &str, path: &Path) -> Result<Self, ConfigError> {
        // The path of the field at fault (`cameras[1].height`) leads the message: TOML's own
        // error gives only a line and column.
        let de = toml::Deserializer::new(text);
        let mut c: Config = serde_path_to_error::deserialize(de).map_err(|e| {
            let field = e.path().to_string();
            let message = one_line(e.inner());
            ConfigError::Parse {
                path: path.to_owned(),
                message: if field.is_empty() || field == "." {
                    message
                } else {
                    format!("{field}: {message}")
                },
            }
        })?;
        c.resolve_lens_files(path)?;
        c.validate(path)?;
        Ok(c)
    }

    /// Reads each camera's `lens_file` into `lens` (exactly one of the two must be given).
    fn resolve_lens_files(&mut self, path: &Path) -> Result<(), ConfigError> {
        let base = path.parent().unwrap_or(Path::new("."));
        for (i, c) in self.cameras.iter_mut().enumerate() {
            match (&c.lens, &c.lens_file) {
                (Some(_), Some(_)) => {
                    return Err(ConfigError::Invalid {
                        path: path.to_owned(),
                        field: format!("cameras[{i}].lens_file"),
                        message: "give either lens or lens_file, not both".into(),
                    })
                }
                (None, None) => return Err(ConfigError::Invalid {
                    path: path.to_owned(),
                    field: format!("cameras[{i}].lens"),
                    message:
                        "missing: give lens = { model = ... } or lens_file = \"calibration.toml\""
                            .into(),
                }),
                (Some(_), None) => {}
                (None, Some(f)) => {
                    let full = if f.is_absolute() {
                        f.clone()
                    } else {
                        base.join(f)
                    };
                    let cal = crate::calib::file::CalibrationFile::read(&full).map_err(|e| {
                        ConfigError::Invalid {
                            path: path.to_owned(),
                            field: format!("cameras[{i}].lens_file"),
                            message: e.to_string(),
                        }
                    })?;
                    c.lens = Some(cal.lens);
                    c.lens_resolution.get_or_insert([cal.width, cal.height]);
                }
            }
        }
        Ok(())
    }

    fn validate(&self, path: &Path) -> Result<(), ConfigError> {
        let bad = |field: String, message: String| ConfigError::Invalid {
            path: path.to_owned(),
            field,
            message,
        };
        if !self.room.heading_deg.is_finite() {
            return Err(bad(
                "room.heading_deg".into(),
                "must be a finite number of degrees".into(),
            ));
        }
        if let Some(o) = &self.room.origin {
            for (field, ok, want) in [
                ("lat_deg", o.lat_deg.abs() <= 90.0, "in [-90, 90] degrees"),
                (
                    "lon_deg",
                    o.lon_deg.abs() <= 180.0,
                    "in [-180, 180] degrees",
                ),
                ("alt_m", o.alt_m.is_finite(), "finite metres"),
            ] {
                if !ok {
                    return Err(bad(
                        format!("room.origin.{field}"),
                        format!("must be {want}"),
                    ));
                }
            }
        }
        if self.cameras.len() < 2 {
            return Err(bad(
                "cameras".into(),
                format!(
                    "at least 2 cameras are needed to triangulate, found {}",
                    self.cameras.len()
                ),
            ));
        }
        for (i, c) in self.cameras.iter().enumerate() {
            let f = |name: &str| format!("cameras[{i}].{name}");
            if c.width == 0 || c.height == 0 || c.width > 16384 || c.height > 16384 {
                return Err(bad(
                    f("width"),
                    format!(
                        "image size {}x{} must be within 1..16384",
                        c.width, c.height
                    ),
                ));
            }
            if self.cameras[..i].iter().any(|o| o.id == c.id) {
                return Err(bad(
                    f("id"),
                    format!("id {} is used by another camera", c.id),
                ));
            }
            if let Some([w, h]) = c.lens_resolution {
                if w == 0 || h == 0 {
                    return Err(bad(f("lens_resolution"), "must be positive".into()));
                }
            }
            match &c.pose {
                PoseSource::Known(p) => {
                    if !p.centre_m.iter().all(|v| v.is_finite()) {
                        return Err(bad(f("pose.centre_m"), "must be finite".into()));
                    }
                    let q = p.rotation_wxyz;
                    let n = q.iter().map(|v| v * v).sum::<f64>().sqrt();
                    if !(n.is_finite() && (n - 1.0).abs() < 1e-3) {
                        return Err(bad(
                            f("pose.rotation_wxyz"),
                            format!("must be a unit quaternion [w, x, y, z], its norm is {n}"),
                        ));
                    }
                }
                PoseSource::FromPattern => match &self.pattern {
                    None => {
                        return Err(bad(
                            f("pose"),
                            "\"from pattern\" needs a [pattern] section with lights_m".into(),
                        ))
                    }
                    Some(p) => {
                        p.pattern().map_err(|m| bad("pattern.lights_m".into(), m))?;
                        if p.frames == 0 {
                            return Err(bad("pattern.frames".into(), "must be at least 1".into()));
                        }
                    }
                },
            }
            if let Some(pf) = &c.pixel_format {
                if crate::source::v4l2::PixelFormat::parse(pf).is_none() {
                    return Err(bad(
                        f("pixel_format"),
                        format!("`{pf}`: expected GREY, YUYV or MJPG"),
                    ));
                }
                if c.device.is_none() {
                    return Err(bad(
                        f("pixel_format"),
                        "only applies to a camera with a `device`".into(),
                    ));
                }
            }
            if !(c.centroid_sigma_px.is_finite() && c.centroid_sigma_px > 0.0) {
                return Err(bad(f("centroid_sigma_px"), "must be positive".into()));
            }
            // A light whose numbers are not finite would never match a blob: the pattern's
            // light would then be taken for the drone.
            for (k, l) in c.static_lights.iter().enumerate() {
                for (name, v, lowest) in [
                    ("u", l.u, None),
                    ("v", l.v, None),
                    ("radius", l.radius, Some((0.0, false))),
                    ("flux", l.flux, Some((0.0, true))),
                    ("area", l.area, Some((0.0, true))),
                ] {
                    let ok = v.is_finite()
                        && lowest.is_none_or(|(lo, inclusive)| v > lo || (inclusive && v == lo));
                    if !ok {
                        return Err(bad(
                            f(&format!("static_lights[{k}].{name}")),
                            format!(
                                "{v} must be finite{}",
                                match lowest {
                                    None => "",
                                    Some((_, true)) => " and not negative",
                                    Some((_, false)) => " and positive",
                                }
                            ),
                        ));
                    }
                }
            }
        }
        if !self
            .vehicle
            .light_offset_frd_m
            .iter()
            .all(|v| v.is_finite() && v.abs() < 10.0)
        {
            return Err(bad(
                "vehicle.light_offset_frd_m".into(),
                "must be finite metres".into(),
            ));
        }
        let l = &self.link;
        if !(l.rate_hz.is_finite() && l.rate_hz > 0.0 && l.rate_hz <= 1000.0) {
            return Err(bad("link.rate_hz".into(), "must be in (0, 1000] Hz".into()));
        }
        if !(l.max_sigma_m.is_finite() && l.max_sigma_m > 0.0 && l.max_sigma_m <= 10.0) {
            return Err(bad(
                "link.max_sigma_m".into(),
                "must be in (0, 10] metres".into(),
            ));
        }
        if !(l.attitude_rate_hz.is_finite() && l.attitude_rate_hz > 0.0) {
            return Err(bad(
                "link.attitude_rate_hz".into(),
                "must be positive".into(),
            ));
        }
        crate::link::address::validate(&l.address).map_err(|m| bad("link.address".into(), m))?;
        if !(1..=60_000).contains(&l.lost_timeout_ms) {
            return Err(bad(
                "link.lost_timeout_ms".into(),
                format!("{} must be in 1..=60000 ms", l.lost_timeout_ms),
            ));
        }
        self.validate_parameters().map_err(|(f, m)| bad(f, m))?;
        let st = &self.stream;
        if !(1..=1024).contains(&st.max_connections) {
            return Err(bad(
                "stream.max_connections".into(),
                format!("{} must be in 1..=1024", st.max_connections),
            ));
        }
        if !(1..=60_000).contains(&st.frame_timeout_ms) {
            return Err(bad(
                "stream.frame_timeout_ms".into(),
                format!("{} must be in 1..=60000 ms", st.frame_timeout_ms),
            ));
        }
        if !(1..=86_400).contains(&st.idle_timeout_s) {
            return Err(bad(
                "stream.idle_timeout_s".into(),
                format!("{} must be in 1..=86400 s", st.idle_timeout_s),
            ));
        }
        match self.stream.listen.strip_prefix("unix:") {
            Some("") => {
                return Err(bad(
                    "stream.listen".into(),
                    "`unix:` needs a socket path, e.g. unix:/run/fisheye-mocap/frames.sock".into(),
                ))
            }
            Some(_) => {}
            None if self.stream.listen.parse::<std::net::SocketAddr>().is_err() => {
                return Err(bad(
                    "stream.listen".into(),
                    format!(
                        "`{}` is not an address:port or unix:PATH",
                        self.stream.listen
                    ),
                ))
            }
            None => {}
        }
        Ok(())
    }

    /// The detector, tracker, triangulation and fusion parameters: `(field, reason)` for the
    /// first out of range.
    fn validate_parameters(&self) -> Result<(), (String, String)> {
        fn range<T: PartialOrd + std::fmt::Display + Copy>(
            field: &str,
            v: T,
            lo: T,
            hi: T,
            unit: &str,
        ) -> Result<(), (String, String)> {
            // `!(lo <= v && v <= hi)` is also true for NaN.
            if !(lo <= v && v <= hi) {
                return Err((field.into(), format!("{v} must be in [{lo}, {hi}]{unit}")));
            }
            Ok(())
        }
        let d = &self.detector;
        if let crate::detect::Threshold::Auto { k, min_delta } = d.threshold {
            range("detector.threshold.auto.k", k, 0.5, 100.0, "")?;
            range("detector.threshold.auto.min_delta", min_delta, 1, 254, "")?;
        }
        range("detector.min_area", d.min_area, 1, 1 << 20, " pixels")?;
        range(
            "detector.max_area",
            d.max_area,
            d.min_area.max(1),
            1 << 24,
            " pixels (and >= min_area)",
        )?;
        range("detector.max_elongation", d.max_elongation, 1.0, 100.0, "")?;
        range(
            "detector.gain_e_per_dn",
            d.gain_e_per_dn,
            0.01,
            1e6,
            " electrons per DN",
        )?;
        for (i, c) in self.cameras.iter().enumerate() {
            if let Some(g) = c.gain_e_per_dn {
                range(
                    &format!("cameras[{i}].gain_e_per_dn"),
                    g,
                    0.01,
                    1e6,
                    " electrons per DN",
                )?;
            }
        }
        let t = &self.tracker;
        range("tracker.window_fraction", t.window_fraction, 0.01, 1.0, "")?;
        range("tracker.coast_frames", t.coast_frames, 0, 1000, " frames")?;
        let f = &self.fusion;
        range(
            "fusion.group_window_us",
            f.group_window_us,
            1,
            1_000_000,
            " us",
        )?;
        range(
            "fusion.group_timeout_us",
            f.group_timeout_us,
            f.group_window_us,
            10_000_000,
            " us (and >= group_window_us)",
        )?;
        range("fusion.accel_noise", f.accel_noise, 1e-3, 1e3, " m/s^2")?;
        range("fusion.gate_sigma", f.gate_sigma, 1.0, 1e3, " sigmas")?;
        let tr = &f.triangulation;
        range(
            "fusion.triangulation.min_parallax_deg",
            tr.min_parallax_deg,
            0.0,
            90.0,
            " degrees",
        )?;
        range(
            "fusion.triangulation.max_residual_deg",
            tr.max_residual_deg,
            1e-6,
            45.0,
            " degrees",
        )?;
        range(
            "fusion.triangulation.outlier_sigma",
            tr.outlier_sigma,
            1.0,
            1e3,
            " sigmas",
        )?;
        Ok(())
    }

    /// The calibrated cameras at their tracking resolution; an error while a camera's pose is
    /// still to come from the pattern.
    pub fn cameras(&self) -> Result<Vec<Camera>, String> {
        (0..self.cameras.len())
            .map(|i| {
                let (cam, known) = self.camera_at_start(i)?;
                if known {
                    Ok(cam)
                } else {
                    Err(format!(
                        "camera {}: its pose comes from the pattern when the daemon starts",
                        self.cameras[i].name
                    ))
                }
            })
            .collect()
    }

    /// Camera `i` at its tracking resolution, and whether its pose is known: a camera whose
    /// pose comes from the pattern has the identity pose at the origin until it is solved.
    pub fn camera_at_start(&self, i: usize) -> Result<(Camera, bool), String> {
        let c = self
            .cameras
            .get(i)
            .ok_or_else(|| format!("no camera {i}"))?;
        let (pose, known) = match &c.pose {
            PoseSource::Known(p) => {
                let q = p.rotation_wxyz;
                let rot = UnitQuaternion::from_quaternion(Quaternion::new(q[0], q[1], q[2], q[3]));
                (
                    CameraPose::new(
                        rot.to_rotation_matrix(),
                        RoomPoint(Vector3::from(p.centre_m)),
                    ),
                    true,
                )
            }
            PoseSource::FromPattern => (
                CameraPose::new(nalgebra::Rotation3::identity(), RoomPoint(Vector3::zeros())),
                false,
            ),
        };
        let [lw, lh] = c.lens_resolution.unwrap_or([c.width, c.height]);
        let lens = c
            .lens
            .clone()
            .ok_or_else(|| format!("camera {}: no lens", c.name))?;
        let base =
            Camera::new(lens, lw, lh, pose).map_err(|e| format!("camera {}: {e}", c.name))?;
        let cam = base
            .at_resolution(c.width, c.height)
            .map_err(|e| format!("camera {}: {e}", c.name))?;
        Ok((cam, known))
    }

    /// A human-readable account of what was understood (`fisheye-mocap check`).
    pub fn describe(&self) -> String {
        let mut s = String::new();
        s.push_str(&format!(
            "room: X axis heading {:.2} deg from north",
            self.room.heading_deg
        ));
        match &self.room.origin {
            Some(o) => s.push_str(&format!(
                ", EKF origin {:.7} {:.7} alt {:.2} m\n",
                o.lat_deg, o.lon_deg, o.alt_m
            )),
            None => s.push_str(", no EKF origin (ArduPilot needs one)\n"),
        }
        for (i, c) in self.cameras.iter().enumerate() {
            match self.camera_at_start(i) {
                Ok((cam, known)) => {
                    let pose = if known {
                        let a = *cam.pose.optical_axis().as_vector();
                        format!(
                            "centre ({:.3}, {:.3}, {:.3}) m, looking ({:.3}, {:.3}, {:.3})",
                            cam.pose.centre.0.x,
                            cam.pose.centre.0.y,
                            cam.pose.centre.0.z,
                            a.x,
                            a.y,
                            a.z
                        )
                    } else {
                        format!(
                            "pose from the pattern at start-up (its first {} frames showing exactly the 5 pattern lights)",
                            self.pattern.as_ref().map(|p| p.frames).unwrap_or(0)
                        )
                    };
                    let source = match &c.device {
                        Some(d) => format!(
                            "V4L2 {} ({}){}",
                            d.display(),
                            c.pixel_format.as_deref().unwrap_or("GREY"),
                            if cfg!(feature = "v4l2") {
                                ""
                            } else {
                                ", NOT in this build (rebuild with --features v4l2)"
                            }
                        ),
                        None => "frame stream".into(),
                    };
                    s.push_str(&format!(
                        "camera {} (id {}): {}x{} {}, field of view {}, {pose}, {} static lights, frames from {source}\n",
                        c.name,
                        c.id,
                        c.width,
                        c.height,
                        cam.lens.name(),
                        field_of_view(&cam.lens, cam.width, cam.height),
                        c.static_lights.len()
                    ));
                }
                Err(e) => s.push_str(&format!("cameras: {e}\n")),
            }
        }
        s.push_str(&format!(
            "vehicle: light at ({:.3}, {:.3}, {:.3}) m FRD from the centre of gravity, lever arm removed by the {}\n",
            self.vehicle.light_offset_frd_m[0],
            self.vehicle.light_offset_frd_m[1],
            self.vehicle.light_offset_frd_m[2],
            match self.vehicle.lever_arm {
                LeverArm::Daemon => "daemon",
                LeverArm::Autopilot => "autopilot",
            }
        ));
        s.push_str(&format!(
            "frame stream: listening on {}{}\n",
            self.stream.listen,
            if self.stream.ack {
                ", acknowledging frames"
            } else {
                ""
            }
        ));
        let l = &self.link;
        s.push_str(&format!(
            "link: {} as system {} component {}, target system {}, {} Hz, {}{}, timestamps from {:?}, {}\n",
            l.address,
            l.system_id.unwrap_or(l.target_system),
            l.component_id,
            l.target_system,
            l.rate_hz,
            if l.send_vision_position_estimate { "VISION_POSITION_ESTIMATE" } else { "" },
            if l.send_odometry { " + ODOMETRY" } else { "" },
            l.timestamps,
            if l.signing_key.is_some() { "signed" } else { "unsigned" }
        ));
        s
    }
}

/// Horizontal x vertical (diagonal) field of view seen by the sensor, from the rays through the
/// middles of its edges and its corners.
pub fn field_of_view(lens: &crate::camera::Lens, width: u32, height: u32) -> String {
    use crate::geometry::Pixel;
    let (w, h) = (f64::from(width) - 1.0, f64::from(height) - 1.0);
    let axis = crate::geometry::CamDir::new_normalize(Vector3::z());
    let ang = |u: f64, v: f64| -> Option<f64> {
        let d = lens.unproject(&Pixel::new(u, v))?;
        axis.map(|a| a.angle_to(&d).to_degrees())
    };
    let (cx, cy) = (w / 2.0, h / 2.0);
    let pair = |a: Option<f64>, b: Option<f64>| match (a, b) {
        (Some(a), Some(b)) => format!("{:.1}", a + b),
        _ => "beyond the lens model".into(),
    };
    format!(
        "{} x {} deg (diagonal {})",
        pair(ang(0.0, cy), ang(w, cy)),
        pair(ang(cx, 0.0), ang(cx, h)),
        pair(ang(0.0, 0.0), ang(w, h))
    )
}

fn one_line(e: &toml::de::Error) -> String {
    e.to_string()
        .split('\n')
        .map(str::trim)
        .filter(|l| !l.is_empty())
        .collect::<Vec<_>>()
        .join(" ")
}

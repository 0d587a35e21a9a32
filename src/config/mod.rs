//! The daemon's configuration: one TOML file describing the room, the cameras, the vehicle,
//! fusion and the MAVLink link.
//!
//! Unknown fields are errors (a typo must not be silently ignored), and every error names the
//! file and the field (`cameras[1].lens.fx`). Lens parameters are validated when they are read
//! (see [`crate::camera`]). Example configs are in `config/`.
//!
//! * [`schema`]: the file's sections as types, with their defaults;
//! * `validate`: every field's range, one check per section, each error naming the field;
//! * `describe`: what was understood, in words (`fisheye-mocap check`);
//! * [`edit`]: the one editor for commands that write into a config (poses, static lights),
//!   comments kept, the result validated before it is written.

mod describe;
pub mod edit;
pub mod schema;
mod validate;

use std::path::{Path, PathBuf};

use nalgebra::{Quaternion, UnitQuaternion, Vector3};

use crate::camera::{Camera, CameraError};
use crate::detect::DetectorParams;
use crate::fusion::Constellation;
pub use crate::fusion::FusionConfig;
use crate::geometry::{CameraPose, RoomPoint};
pub use crate::link::settings::{LeverArm, LinkConfig, LinkSetup, OriginConfig, TimestampSource};
use crate::pipeline::{CameraSetup, PipelineSetup};
pub use describe::field_of_view;
pub use schema::*;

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

/// Why the stages of a config could not be built.
#[derive(Debug, thiserror::Error)]
pub enum SetupError {
    #[error("pattern.lights_m: {}", crate::calib::LightPattern::lights_m_message(.0))]
    Pattern(crate::calib::PatternError),
    #[error(transparent)]
    Camera(#[from] CameraSetupError),
    #[error("camera {camera}: pose \"from pattern\" needs a [pattern] section")]
    NoPattern { camera: String },
    #[error("{field}.lights_frd_m: {source}")]
    Constellation {
        field: String,
        source: crate::fusion::ConstellationError,
    },
}

/// Why a camera of a (valid) config could not be built.
#[derive(Debug, thiserror::Error)]
pub enum CameraSetupError {
    #[error("no camera {0}")]
    NoSuchCamera(usize),
    #[error("camera {camera}: no lens")]
    NoLens { camera: String },
    #[error("camera {camera}: {source}")]
    Camera {
        camera: String,
        #[source]
        source: CameraError,
    },
    #[error("camera {camera}: its pose comes from the pattern when the daemon starts")]
    PoseToCome { camera: String },
}

impl Config {
    /// What the link needs of this file (its one vehicle's).
    pub fn link_setup(&self) -> LinkSetup {
        self.link_setup_of(&self.vehicle, &self.link)
    }

    /// What the link of `vehicle` needs.
    pub fn link_setup_of(&self, vehicle: &VehicleConfig, link: &LinkConfig) -> LinkSetup {
        LinkSetup {
            link: link.clone(),
            heading_deg: self.room.heading_deg,
            origin: self.room.origin,
            lever_arm: vehicle.lever_arm,
            light_offset_frd_m: vehicle.lever_offset_frd_m(),
        }
    }

    /// Whether the file has several vehicles (`[[vehicles]]`).
    pub fn is_fleet(&self) -> bool {
        !self.vehicles.is_empty()
    }

    /// Every vehicle with its link: `[vehicle]` + `[link]`, or each `[[vehicles]]` entry.
    pub fn vehicle_entries(&self) -> Vec<VehicleEntry> {
        if self.vehicles.is_empty() {
            return vec![VehicleEntry {
                vehicle: self.vehicle.clone(),
                link: self.link.clone(),
                start: None,
                vehicle_field: "vehicle".into(),
                link_field: "link".into(),
            }];
        }
        self.vehicles
            .iter()
            .enumerate()
            .map(|(i, v)| VehicleEntry {
                vehicle: v.vehicle(),
                link: v.link.clone(),
                start: v.start_position_m.map(|p| (p, v.start_sigma_m)),
                vehicle_field: format!("vehicles[{i}]"),
                link_field: format!("vehicles[{i}].link"),
            })
            .collect()
    }

    /// The vehicles as the fleet tracks them (`pipeline::Fleet`), each with its constellation
    /// or light; empty without `[[vehicles]]`.
    pub fn fleet_members(&self) -> Result<Vec<crate::pipeline::FleetMember>, SetupError> {
        self.vehicles
            .iter()
            .enumerate()
            .map(|(i, v)| {
                let constellation =
                    match &v.lights_frd_m {
                        Some(l) => Some(Constellation::new(l).map_err(|source| {
                            SetupError::Constellation {
                                field: format!("vehicles[{i}]"),
                                source,
                            }
                        })?),
                        None => None,
                    };
                Ok(crate::pipeline::FleetMember {
                    name: v.name.clone(),
                    start_m: Vector3::from(v.start_position_m.unwrap_or_default()),
                    start_sigma_m: v.start_sigma_m,
                    constellation,
                })
            })
            .collect()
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
        // The TLS files, like lens files, are relative to the config's directory.
        if let Some(t) = c.zenoh.as_mut().and_then(|z| z.tls.as_mut()) {
            let base = path.parent().unwrap_or(Path::new("."));
            for f in [&mut t.ca, &mut t.certificate, &mut t.private_key] {
                if f.is_relative() {
                    *f = base.join(&*f);
                }
            }
        }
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

    /// What the pipeline's stages are built from: each camera at its tracking resolution with
    /// its detector (its own gain, if it has one), tracker and static lights; the pattern for
    /// the poses still to solve; the fusion settings and the link's lost-track timeout.
    pub fn pipeline_setup(&self) -> Result<PipelineSetup, SetupError> {
        let pattern = match &self.pattern {
            Some(p) => Some((p.pattern().map_err(SetupError::Pattern)?, p.frames)),
            None => None,
        };
        let cameras = self
            .cameras
            .iter()
            .enumerate()
            .map(|(i, c)| {
                let (camera, pose_known) = self.camera_at_start(i)?;
                if !pose_known && pattern.is_none() {
                    return Err(SetupError::NoPattern {
                        camera: c.name.clone(),
                    });
                }
                Ok(CameraSetup {
                    name: c.name.clone(),
                    id: c.id,
                    camera,
                    pose_known,
                    detector: DetectorParams {
                        gain_e_per_dn: c.gain_e_per_dn.unwrap_or(self.detector.gain_e_per_dn),
                        ..self.detector
                    },
                    tracker: self.tracker,
                    static_lights: c.static_lights.clone(),
                    centroid_sigma_px: c.centroid_sigma_px,
                })
            })
            .collect::<Result<_, SetupError>>()?;
        Ok(PipelineSetup {
            cameras,
            pattern,
            fusion: self.fusion.clone(),
            // With several vehicles, the longest of their links' (each link withholds its own).
            lost_timeout_us: self
                .vehicle_entries()
                .iter()
                .map(|e| e.link.lost_timeout_ms)
                .max()
                .unwrap_or(self.link.lost_timeout_ms)
                .saturating_mul(1000),
            constellation: match &self.vehicle.lights_frd_m {
                Some(l) => {
                    Some(
                        Constellation::new(l).map_err(|source| SetupError::Constellation {
                            field: "vehicle".into(),
                            source,
                        })?,
                    )
                }
                None => None,
            },
            // Several single-light vehicles: every blob, shared out by the fleet.
            every_blob: self.is_fleet(),
        })
    }

    /// The calibrated cameras at their tracking resolution; an error while a camera's pose is
    /// still to come from the pattern.
    pub fn cameras(&self) -> Result<Vec<Camera>, CameraSetupError> {
        (0..self.cameras.len())
            .map(|i| {
                let (cam, known) = self.camera_at_start(i)?;
                if known {
                    Ok(cam)
                } else {
                    Err(CameraSetupError::PoseToCome {
                        camera: self.cameras[i].name.clone(),
                    })
                }
            })
            .collect()
    }

    /// Camera `i` at its tracking resolution, and whether its pose is known: a camera whose
    /// pose comes from the pattern has the identity pose at the origin until it is solved.
    pub fn camera_at_start(&self, i: usize) -> Result<(Camera, bool), CameraSetupError> {
        let c = self
            .cameras
            .get(i)
            .ok_or(CameraSetupError::NoSuchCamera(i))?;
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
        let lens = c.lens.clone().ok_or_else(|| CameraSetupError::NoLens {
            camera: c.name.clone(),
        })?;
        let bad = |source| CameraSetupError::Camera {
            camera: c.name.clone(),
            source,
        };
        let base = Camera::new(lens, lw, lh, pose).map_err(bad)?;
        let cam = base.at_resolution(c.width, c.height).map_err(bad)?;
        Ok((cam, known))
    }
}

fn one_line(e: &toml::de::Error) -> String {
    e.to_string()
        .split('\n')
        .map(str::trim)
        .filter(|l| !l.is_empty())
        .collect::<Vec<_>>()
        .join(" ")
}

//! Scenario files (`sitl/scenarios/*.toml`): room, cameras with their true lenses and poses,
//! lights, vehicle, trajectory, sensor, seed.
//!
//! Camera orientations can be given as 3ds Max XYZ Euler angles, as the seed paper does:
//! `R_max = Rz(c) Ry(b) Rx(a)` (about room X first, then Y, then Z) applied to a camera that,
//! unrotated, looks straight down (-Z) with its image up along +Y. A 3ds Max camera looks along
//! its local -Z with local +Y up the image and +X right; our (OpenCV) camera frame has y down the
//! image and z forward, so `R_cam_to_room = R_max * diag(1, -1, -1)`.

use std::path::Path;

use fisheye_mocap::camera::{Camera, Lens, LensModel};
use fisheye_mocap::geometry::rotation::rot_zyx_fixed_deg;
use fisheye_mocap::geometry::{CameraPose, RoomPoint};
use nalgebra::{Matrix3, Rotation3, Vector3};
use serde::Deserialize;

/// Why a scenario could not be loaded.
#[derive(Debug, thiserror::Error)]
pub enum ScenarioError {
    #[error("{path}: cannot read: {source}")]
    Read {
        path: String,
        #[source]
        source: std::io::Error,
    },
    #[error("{path}: {message}")]
    Parse { path: String, message: String },
    #[error("{path}: {field}: {message}")]
    Invalid {
        path: String,
        field: String,
        message: String,
    },
}

/// Sensor model shared by the cameras.
#[derive(Debug, Clone, Copy, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Sensor {
    /// Black level, DN.
    pub dark_dn: f64,
    /// Dim room background above the black level, DN.
    pub background_dn: f64,
    /// Read noise, DN (one sigma).
    pub read_noise_dn: f64,
    /// Electrons per DN (photon shot noise follows from it).
    pub gain_e_per_dn: f64,
    /// Lens point-spread function, Gaussian sigma in pixels of the rendered resolution.
    pub psf_sigma_px: f64,
    /// Sub-pixel samples per pixel side (at least; more for lights under a pixel wide).
    pub supersample: u32,
    /// Time samples across the exposure for motion blur.
    pub time_samples: u32,
}

/// One camera, as the harness knows it (the truth).
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CameraSpec {
    pub name: String,
    /// Camera centre in the room, metres.
    pub centre_m: [f64; 3],
    /// 3ds Max XYZ Euler angles, degrees (see the module doc).
    pub max_euler_xyz_deg: [f64; 3],
    /// The true lens, at `lens_resolution`.
    pub lens: Lens,
    /// Square image side the lens parameters refer to, pixels.
    pub lens_resolution: u32,
    /// Tracking frames, pixels (square).
    pub resolution: u32,
    /// Pattern (extrinsic calibration) frames, pixels (square).
    pub pattern_resolution: u32,
    pub rate_hz: f64,
    pub exposure_ms: f64,
}

/// The 5-light floor pattern.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PatternSpec {
    /// Index light first, then counter-clockwise seen from above; metres.
    pub lights_m: Vec<[f64; 3]>,
    pub radius_m: f64,
    /// Electrons collected from one light in one exposure at 1 m (falls as 1/d^2).
    pub flux_e_at_1m: f64,
    /// Pattern frames rendered per camera for the extrinsic calibration.
    pub frames: u32,
    /// Whether the pattern stays lit during the flight (as in the seed's Figure 15).
    pub lit_during_flight: bool,
}

#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct VehicleSpec {
    /// Its name where the scenario has several vehicles (`[[more_vehicles]]`); "vehicle" when
    /// absent.
    #[serde(default)]
    pub name: Option<String>,
    /// The one light's offset from the centre of gravity, body frame FRD (z down), metres
    /// (zero when absent; not used with `lights_frd_m`).
    #[serde(default)]
    pub light_offset_frd_m: [f64; 3],
    /// A constellation of LEDs instead of the one light, body FRD from the centre of gravity,
    /// metres; each is rendered with the light's radius and flux.
    #[serde(default)]
    pub lights_frd_m: Option<Vec<[f64; 3]>>,
    pub light_radius_m: f64,
    pub light_flux_e_at_1m: f64,
}

#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields, tag = "kind", rename_all = "snake_case")]
pub enum TrajectorySpec {
    /// A rising circle: centre, radius, period of one turn, height at start and end.
    Spiral {
        centre_m: [f64; 2],
        radius_m: f64,
        period_s: f64,
        z_start_m: f64,
        z_end_m: f64,
        duration_s: f64,
        yaw_deg: f64,
        /// The heading turns at this rate (degrees per second, counter-clockwise from above);
        /// 0: a fixed heading.
        #[serde(default)]
        yaw_rate_deg_s: f64,
    },
    /// Back and forth between two points, at rest at each: `from_m + (to_m - from_m) (1 -
    /// cos(2 pi t / period_s)) / 2` (a take-off from a pad at `from_m`), at a fixed heading or
    /// one turning at `yaw_rate_deg_s`.
    Shuttle {
        from_m: [f64; 3],
        to_m: [f64; 3],
        period_s: f64,
        duration_s: f64,
        yaw_deg: f64,
        /// The heading turns at this rate (degrees per second, counter-clockwise from above);
        /// 0: a fixed heading.
        #[serde(default)]
        yaw_rate_deg_s: f64,
    },
}

/// Another vehicle of the same room (`[[more_vehicles]]`), its light or LEDs rendered with
/// the `[vehicle]`'s light radius and flux.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct MoreVehicle {
    pub name: String,
    /// Its light's offset from its centre of gravity, body FRD, metres (not used with
    /// `lights_frd_m`).
    #[serde(default)]
    pub light_offset_frd_m: [f64; 3],
    /// An LED constellation instead of the one light, body FRD, metres.
    #[serde(default)]
    pub lights_frd_m: Option<Vec<[f64; 3]>>,
    pub trajectory: TrajectorySpec,
}

/// One vehicle of a scenario with several: its name, the point it is tracked by (its light,
/// or with a constellation its centre of gravity; body FLU), every light it carries (body
/// FLU), its constellation as the daemon's config gives it (body FRD) and its path.
#[derive(Debug, Clone)]
pub struct FlownVehicle {
    pub name: String,
    pub light_flu: Vector3<f64>,
    pub leds_flu: Vec<Vector3<f64>>,
    pub lights_frd_m: Option<Vec<[f64; 3]>>,
    pub trajectory: TrajectorySpec,
}

impl FlownVehicle {
    fn of(
        name: String,
        light_offset_frd_m: [f64; 3],
        lights_frd_m: &Option<Vec<[f64; 3]>>,
        trajectory: TrajectorySpec,
    ) -> Self {
        let flu = |o: [f64; 3]| crate::trajectory::frd_to_flu(&Vector3::from(o));
        let (light_flu, leds_flu) = match lights_frd_m {
            Some(l) => (Vector3::zeros(), l.iter().map(|o| flu(*o)).collect()),
            None => (flu(light_offset_frd_m), vec![flu(light_offset_frd_m)]),
        };
        Self {
            name,
            light_flu,
            leds_flu,
            lights_frd_m: lights_frd_m.clone(),
            trajectory,
        }
    }
}

#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct EvaluationSpec {
    /// The seed's accuracy figures cover this initial span of the flight, seconds.
    pub window_s: f64,
    /// Centroid noise the pipeline assumes, pixels (sets each ray's angular sigma).
    pub centroid_sigma_px: f64,
}

/// What makes a flight hard (the stress scenario); none by default.
#[derive(Debug, Clone, Default, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct Disturbances {
    /// The drone's light mirrored in a glossy floor (z = 0), as this fraction of its flux.
    pub floor_reflectance: f64,
    /// Fixed bright spots in the room (lamps, reflections of the room's lights); they are on
    /// during the flight and when the static lights are learned.
    pub static_lights: Vec<ExtraLight>,
    /// Spans in which a camera sees nothing but its own noise (covered, blinded).
    pub blackouts: Vec<Blackout>,
}

#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ExtraLight {
    pub position_m: [f64; 3],
    pub radius_m: f64,
    pub flux_e_at_1m: f64,
}

#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Blackout {
    /// The camera's name.
    pub camera: String,
    pub start_s: f64,
    pub end_s: f64,
}

/// How the run calibrates before it flies.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CalibrationSpec {
    /// Chessboard views rendered per camera for the intrinsic calibration.
    pub chessboards: usize,
}

impl Default for CalibrationSpec {
    fn default() -> Self {
        Self { chessboards: 10 }
    }
}

/// A whole scenario.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Scenario {
    pub name: String,
    pub description: String,
    pub seed: u64,
    pub sensor: Sensor,
    pub cameras: Vec<CameraSpec>,
    pub pattern: PatternSpec,
    pub vehicle: VehicleSpec,
    pub trajectory: TrajectorySpec,
    pub evaluation: EvaluationSpec,
    #[serde(default)]
    pub calibration: CalibrationSpec,
    #[serde(default)]
    pub disturbances: Disturbances,
    /// The daemon's `[fusion]` for this scenario (its defaults when absent), e.g.
    /// `[fusion.constellation] merged_blobs = false` to measure without merged blobs.
    #[serde(default)]
    pub fusion: Option<fisheye_mocap::fusion::FusionConfig>,
    /// More single-light vehicles beside `[vehicle]` (issue 28): the scenario then measures
    /// the several vehicles' tracking open loop (`measure::fleet`).
    #[serde(default)]
    pub more_vehicles: Vec<MoreVehicle>,
}

/// The conversion of the module doc: 3ds Max Euler angles to our camera -> room rotation.
pub fn max_euler_to_cam_to_room(euler_deg: [f64; 3]) -> Rotation3<f64> {
    let r_max = rot_zyx_fixed_deg(euler_deg[0], euler_deg[1], euler_deg[2]);
    let flip = Matrix3::from_diagonal(&Vector3::new(1.0, -1.0, -1.0));
    Rotation3::from_matrix_unchecked(r_max.matrix() * flip)
}

impl VehicleSpec {
    /// The vehicle's lights in the body frame FLU (the trajectory's and the renderer's):
    /// every LED of the constellation, or the one light.
    pub fn lights_flu(&self) -> Vec<Vector3<f64>> {
        let frd: Vec<[f64; 3]> = match &self.lights_frd_m {
            Some(l) => l.clone(),
            None => vec![self.light_offset_frd_m],
        };
        frd.iter()
            .map(|b| crate::trajectory::frd_to_flu(&Vector3::from(*b)))
            .collect()
    }
}

impl CameraSpec {
    pub fn pose(&self) -> CameraPose {
        CameraPose::new(
            max_euler_to_cam_to_room(self.max_euler_xyz_deg),
            RoomPoint(Vector3::from(self.centre_m)),
        )
    }

    /// The true camera at a square resolution.
    pub fn camera_at(&self, side: u32) -> Camera {
        let s = f64::from(side) / f64::from(self.lens_resolution);
        Camera {
            lens: self.lens.scaled(s, s),
            width: side,
            height: side,
            pose: self.pose(),
        }
    }
}

impl Scenario {
    pub fn load(path: &Path) -> Result<Self, ScenarioError> {
        let p = path.display().to_string();
        let text = std::fs::read_to_string(path).map_err(|source| ScenarioError::Read {
            path: p.clone(),
            source,
        })?;
        let s: Scenario = toml::from_str(&text).map_err(|e| ScenarioError::Parse {
            path: p.clone(),
            message: e.to_string().replace('\n', " "),
        })?;
        s.validate(&p)?;
        Ok(s)
    }

    fn validate(&self, path: &str) -> Result<(), ScenarioError> {
        let bad = |field: String, message: &str| ScenarioError::Invalid {
            path: path.to_owned(),
            field,
            message: message.to_owned(),
        };
        if self.cameras.len() < 2 {
            return Err(bad("cameras".into(), "at least two cameras are needed"));
        }
        for (i, c) in self.cameras.iter().enumerate() {
            for (field, v) in [("rate_hz", c.rate_hz), ("exposure_ms", c.exposure_ms)] {
                if !(v.is_finite() && v > 0.0) {
                    return Err(bad(
                        format!("cameras[{i}].{field}"),
                        "must be a positive number",
                    ));
                }
            }
            for (field, v) in [
                ("resolution", c.resolution),
                ("pattern_resolution", c.pattern_resolution),
                ("lens_resolution", c.lens_resolution),
            ] {
                if v < 16 {
                    return Err(bad(
                        format!("cameras[{i}].{field}"),
                        "must be at least 16 pixels",
                    ));
                }
            }
            if c.exposure_ms * 1e-3 >= 1.0 / c.rate_hz {
                return Err(bad(
                    format!("cameras[{i}].exposure_ms"),
                    "must be shorter than the frame period",
                ));
            }
        }
        if self.pattern.lights_m.len() != 5 {
            return Err(bad(
                "pattern.lights_m".into(),
                "the pattern has exactly 5 lights",
            ));
        }
        let s = &self.sensor;
        if !(s.gain_e_per_dn > 0.0
            && s.psf_sigma_px > 0.0
            && s.supersample >= 1
            && s.time_samples >= 1)
        {
            return Err(bad(
                "sensor".into(),
                "gain, psf_sigma_px must be positive; supersample, time_samples at least 1",
            ));
        }
        let d = &self.disturbances;
        if !(0.0..=1.0).contains(&d.floor_reflectance) {
            return Err(bad(
                "disturbances.floor_reflectance".into(),
                "must be between 0 and 1",
            ));
        }
        for (i, b) in d.blackouts.iter().enumerate() {
            if !self.cameras.iter().any(|c| c.name == b.camera) {
                return Err(bad(
                    format!("disturbances.blackouts[{i}].camera"),
                    "names no camera of the scenario",
                ));
            }
            if !(b.start_s.is_finite() && b.end_s.is_finite() && b.start_s < b.end_s) {
                return Err(bad(
                    format!("disturbances.blackouts[{i}]"),
                    "start_s must be before end_s",
                ));
            }
        }
        for (i, l) in d.static_lights.iter().enumerate() {
            if !(l.radius_m > 0.0
                && l.flux_e_at_1m > 0.0
                && l.position_m.iter().all(|v| v.is_finite()))
            {
                return Err(bad(
                    format!("disturbances.static_lights[{i}]"),
                    "needs a finite position and a positive radius and flux",
                ));
            }
        }
        let trajectories = std::iter::once(("trajectory".to_string(), &self.trajectory)).chain(
            self.more_vehicles
                .iter()
                .enumerate()
                .map(|(i, v)| (format!("more_vehicles[{i}].trajectory"), &v.trajectory)),
        );
        for (field, t) in trajectories {
            let (period_s, duration_s) = match *t {
                TrajectorySpec::Spiral {
                    period_s,
                    duration_s,
                    ..
                }
                | TrajectorySpec::Shuttle {
                    period_s,
                    duration_s,
                    ..
                } => (period_s, duration_s),
            };
            if !(period_s > 0.0 && duration_s > 0.0) {
                return Err(bad(field, "period_s and duration_s must be positive"));
            }
        }
        if !self.more_vehicles.is_empty() {
            let mut names = vec![self
                .vehicle
                .name
                .clone()
                .unwrap_or_else(|| "vehicle".into())];
            for (i, v) in self.more_vehicles.iter().enumerate() {
                if names.contains(&v.name) {
                    return Err(bad(
                        format!("more_vehicles[{i}].name"),
                        "names another vehicle already",
                    ));
                }
                names.push(v.name.clone());
            }
        }
        Ok(())
    }

    /// Every vehicle: `[vehicle]` on `[trajectory]` first, then `[[more_vehicles]]`.
    pub fn flown_vehicles(&self) -> Vec<FlownVehicle> {
        std::iter::once(FlownVehicle::of(
            self.vehicle
                .name
                .clone()
                .unwrap_or_else(|| "vehicle".into()),
            self.vehicle.light_offset_frd_m,
            &self.vehicle.lights_frd_m,
            self.trajectory.clone(),
        ))
        .chain(self.more_vehicles.iter().map(|v| {
            FlownVehicle::of(
                v.name.clone(),
                v.light_offset_frd_m,
                &v.lights_frd_m,
                v.trajectory.clone(),
            )
        }))
        .collect()
    }

    /// Every camera as it takes its tracking frames (true lens and pose).
    pub fn tracking_cameras(&self) -> Vec<Camera> {
        self.cameras
            .iter()
            .map(|c| c.camera_at(c.resolution))
            .collect()
    }

    /// Whether camera `i` is blacked out at `t` seconds.
    pub fn blacked_out(&self, i: usize, t: f64) -> bool {
        let Some(name) = self.cameras.get(i).map(|c| c.name.as_str()) else {
            return false;
        };
        self.disturbances
            .blackouts
            .iter()
            .any(|b| b.camera == name && t >= b.start_s && t < b.end_s)
    }

    pub fn pattern_points(&self) -> Vec<RoomPoint> {
        self.pattern
            .lights_m
            .iter()
            .map(|p| RoomPoint(Vector3::from(*p)))
            .collect()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use fisheye_mocap::geometry::rotation::rotation_angle;

    #[test]
    fn paper_camera_angles_match_the_seeds_absolute_angles() {
        // The seed's "absolute angle" rows are the rotation angles of R_max itself.
        let r1 = rot_zyx_fixed_deg(99.9874, 0.9607, -88.1316);
        let r2 = rot_zyx_fixed_deg(94.9884, -2.7586, 0.9413);
        assert!((rotation_angle(&r1).to_degrees() - 125.555).abs() < 1e-3);
        assert!((rotation_angle(&r2).to_degrees() - 95.045).abs() < 1e-3);
        // In our frame: camera 1 looks along +X, 10 degrees up; camera 2 along +Y, 5 up; image
        // up (-y) is about room +Z.
        let c1 = max_euler_to_cam_to_room([99.9874, 0.9607, -88.1316]);
        let c2 = max_euler_to_cam_to_room([94.9884, -2.7586, 0.9413]);
        let a1 = c1 * Vector3::z();
        let a2 = c2 * Vector3::z();
        assert!(a1.x > 0.98 && (a1.z.asin().to_degrees() - 10.0).abs() < 0.1);
        assert!(a2.y > 0.99 && (a2.z.asin().to_degrees() - 5.0).abs() < 0.1);
        assert!((c1 * -Vector3::y()).z > 0.98);
        assert!((c1.matrix().determinant() - 1.0).abs() < 1e-12);
    }
}

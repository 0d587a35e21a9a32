//! What a report is made from, and its time alignment.
//!
//! CSV files are read by their header, so the SITL's logs, `fisheye-mocap replay`'s output and a
//! user's own files all work:
//! * time: `t_s` (seconds) or `timestamp_us` / `capture_us` (microseconds);
//! * truth: the centre of gravity in `x_m, y_m, z_m` (or `true_x, true_y, true_z`), optionally
//!   the light in `light_x_m, light_y_m, light_z_m`, the reference path in `ref_x, ref_y,
//!   ref_z` and the attitude as a quaternion `qw, qx, qy, qz` (body FRD -> room,
//!   docs/conventions.md);
//! * estimates: `x_m, y_m, z_m` (centre of gravity) or `light_x_m, light_y_m, light_z_m` (the
//!   light, compared with the truth's light), an optional `method` column, an optional covariance
//!   (`cxx, cxy, cxz, cyy, cyz, czz`, or `sigma_x_m, sigma_y_m, sigma_z_m`), optional `cameras`;
//!   with a constellation the attitude `qw, qx, qy, qz` (body FRD -> room) and its covariance
//!   `theta_cxx, theta_cxy, theta_cxz, theta_cyy, theta_cyz, theta_czz` (rad^2, of the small
//!   rotation on the left in the room frame). Attitude cells may be empty (no attitude there).
//!
//! [`EstimateCsv`] writes the estimates CSV that `replay` and `run --estimates` give, and the
//! readers here read it back.
//!
//! Telemetry logs (`.tlog`, as MAVProxy and QGroundControl write them: an 8-byte big-endian
//! microsecond timestamp before each MAVLink packet) give estimates from our
//! VISION_POSITION_ESTIMATE and truth from the simulator's SIM_STATE (lat_int/lon_int in degE7,
//! falling back to lat/lon), mapped to NED about an origin as ArduPilot does
//! ([`crate::geometry::geodetic`]) and into the room through its heading;
//! both are timed by the log's receive timestamps, so the link's latency is part of the error,
//! and degE7 latitudes quantise the truth to about 1.1 cm (3.2 mm RMS).

use std::collections::HashMap;
use std::path::{Path, PathBuf};

use mavlink::dialects::common::MavMessage;
use mavlink::MavlinkVersion;
use nalgebra::{Matrix3, Quaternion, UnitQuaternion, Vector3};

use crate::geometry::geodetic::{self, Geodetic, Projection};
use crate::geometry::RoomToNed;
use crate::link::messages;

/// Why an input could not be read.
#[derive(Debug, thiserror::Error)]
pub enum InputError {
    #[error("{path}: cannot read: {source}")]
    Read {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },
    #[error("{path}: {message}")]
    Format { path: PathBuf, message: String },
}

/// One truth sample (room frame).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Truth {
    pub t_us: u64,
    pub cog: Vector3<f64>,
    pub light: Option<Vector3<f64>>,
    pub reference: Option<Vector3<f64>>,
    /// Body FRD -> room, when the truth has it.
    pub attitude: Option<UnitQuaternion<f64>>,
}

/// Which point an estimate is of.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Point {
    CentreOfGravity,
    Light,
}

/// One estimate (room frame).
#[derive(Debug, Clone, PartialEq)]
pub struct Estimate {
    pub t_us: u64,
    pub method: String,
    pub pos: Vector3<f64>,
    pub point: Point,
    pub cov: Option<Matrix3<f64>>,
    pub cameras: Option<u32>,
    /// Time from the frame's arrival to this estimate's output, microseconds, when logged.
    pub latency_us: Option<f64>,
    /// The estimate's reset counter (MAVLink `reset_counter`), when logged.
    pub reset_counter: Option<u32>,
    /// Body FRD -> room, with a constellation.
    pub attitude: Option<UnitQuaternion<f64>>,
    /// The attitude's covariance: its small rotation on the left, room frame, rad^2.
    pub attitude_cov: Option<Matrix3<f64>>,
}

struct Csv {
    path: PathBuf,
    cols: HashMap<String, usize>,
    rows: Vec<Vec<String>>,
}

impl Csv {
    fn read(path: &Path) -> Result<Csv, InputError> {
        let text = std::fs::read_to_string(path).map_err(|source| InputError::Read {
            path: path.to_owned(),
            source,
        })?;
        let mut lines = text
            .lines()
            .filter(|l| !l.trim().is_empty() && !l.starts_with('#'));
        let header = lines.next().ok_or_else(|| InputError::Format {
            path: path.to_owned(),
            message: "empty file".into(),
        })?;
        let cols = header
            .split(',')
            .enumerate()
            .map(|(i, c)| (c.trim().to_string(), i))
            .collect();
        let rows = lines
            .map(|l| l.split(',').map(|f| f.trim().to_string()).collect())
            .collect();
        Ok(Csv {
            path: path.to_owned(),
            cols,
            rows,
        })
    }

    fn has(&self, c: &str) -> bool {
        self.cols.contains_key(c)
    }

    fn num(&self, row: usize, c: &str) -> Result<f64, InputError> {
        let i = self.cols[c];
        let v = self.rows[row].get(i).map(String::as_str).unwrap_or("");
        v.parse::<f64>().map_err(|_| InputError::Format {
            path: self.path.clone(),
            message: format!("line {}: column `{c}`: `{v}` is not a number", row + 2),
        })
    }

    fn time_us(&self, row: usize) -> Result<u64, InputError> {
        let t = if self.has("t_s") {
            self.num(row, "t_s")? * 1e6
        } else if self.has("timestamp_us") {
            self.num(row, "timestamp_us")?
        } else if self.has("capture_us") {
            self.num(row, "capture_us")?
        } else {
            return Err(InputError::Format {
                path: self.path.clone(),
                message: "no time column (t_s, timestamp_us or capture_us)".into(),
            });
        };
        if !(t.is_finite() && t >= 0.0) {
            return Err(InputError::Format {
                path: self.path.clone(),
                message: format!("line {}: time {t} is not a non-negative number", row + 2),
            });
        }
        Ok(t.round() as u64)
    }

    /// A number, or `None` where the column is absent or the cell empty.
    fn opt_num(&self, row: usize, c: &str) -> Result<Option<f64>, InputError> {
        match self.cols.get(c).and_then(|i| self.rows[row].get(*i)) {
            Some(v) if !v.is_empty() => self.num(row, c).map(Some),
            _ => Ok(None),
        }
    }

    /// The attitude `qw, qx, qy, qz`; `None` where absent or empty; an error for a quaternion
    /// that is no rotation (norm far from 1).
    fn quaternion(&self, row: usize) -> Result<Option<UnitQuaternion<f64>>, InputError> {
        let mut q = [0.0; 4];
        for (k, c) in ["qw", "qx", "qy", "qz"].iter().enumerate() {
            match self.opt_num(row, c)? {
                Some(v) => q[k] = v,
                None => return Ok(None),
            }
        }
        let q = Quaternion::new(q[0], q[1], q[2], q[3]);
        let n = q.norm();
        if !(n.is_finite() && (0.9..=1.1).contains(&n)) {
            return Err(InputError::Format {
                path: self.path.clone(),
                message: format!(
                    "line {}: qw, qx, qy, qz has norm {n:.4}, not a rotation (a unit quaternion)",
                    row + 2
                ),
            });
        }
        Ok(Some(UnitQuaternion::from_quaternion(q)))
    }

    /// A symmetric 3x3 from its upper triangle `{prefix}cxx .. {prefix}czz`; `None` where a
    /// cell is absent, empty or not finite.
    fn upper(&self, row: usize, prefix: &str) -> Result<Option<Matrix3<f64>>, InputError> {
        let mut v = [0.0; 6];
        for (k, c) in ["cxx", "cxy", "cxz", "cyy", "cyz", "czz"]
            .iter()
            .enumerate()
        {
            match self.opt_num(row, &format!("{prefix}{c}"))? {
                Some(x) if x.is_finite() => v[k] = x,
                _ => return Ok(None),
            }
        }
        let [xx, xy, xz, yy, yz, zz] = v;
        Ok(Some(Matrix3::new(xx, xy, xz, xy, yy, yz, xz, yz, zz)))
    }

    fn vec3(&self, row: usize, names: [&str; 3]) -> Result<Option<Vector3<f64>>, InputError> {
        if !names.iter().all(|n| self.has(n)) {
            return Ok(None);
        }
        let v = Vector3::new(
            self.num(row, names[0])?,
            self.num(row, names[1])?,
            self.num(row, names[2])?,
        );
        Ok(v.iter().all(|x| x.is_finite()).then_some(v))
    }
}

/// Reads a truth CSV, sorted by time.
pub fn read_truth(path: &Path) -> Result<Vec<Truth>, InputError> {
    let csv = Csv::read(path)?;
    let cog_cols = if csv.has("x_m") {
        ["x_m", "y_m", "z_m"]
    } else {
        ["true_x", "true_y", "true_z"]
    };
    if !cog_cols.iter().all(|c| csv.has(c)) {
        return Err(InputError::Format {
            path: path.to_owned(),
            message: "no position columns (x_m, y_m, z_m or true_x, true_y, true_z)".into(),
        });
    }
    let mut out = Vec::with_capacity(csv.rows.len());
    for r in 0..csv.rows.len() {
        let Some(cog) = csv.vec3(r, cog_cols)? else {
            continue;
        };
        out.push(Truth {
            t_us: csv.time_us(r)?,
            cog,
            light: csv.vec3(r, ["light_x_m", "light_y_m", "light_z_m"])?,
            reference: csv.vec3(r, ["ref_x", "ref_y", "ref_z"])?,
            attitude: csv.quaternion(r)?,
        });
    }
    out.sort_by_key(|t| t.t_us);
    Ok(out)
}

/// The rows of `cols` in file order (rows with a non-finite value skipped), for files that
/// carry a truth beside each estimate.
pub fn read_truth_columns(path: &Path, cols: [&str; 3]) -> Result<Vec<Vector3<f64>>, InputError> {
    let csv = Csv::read(path)?;
    if !cols.iter().all(|c| csv.has(c)) {
        return Err(InputError::Format {
            path: path.to_owned(),
            message: format!("no columns {}", cols.join(", ")),
        });
    }
    let mut out = Vec::with_capacity(csv.rows.len());
    for r in 0..csv.rows.len() {
        if let Some(v) = csv.vec3(r, cols)? {
            out.push(v);
        }
    }
    Ok(out)
}

/// A covariance as the six CSV cells `cxx,cxy,cxz,cyy,cyz,czz` that [`read_estimates`] reads.
pub fn cov_upper_csv(c: &Matrix3<f64>) -> String {
    format!(
        "{:.4e},{:.4e},{:.4e},{:.4e},{:.4e},{:.4e}",
        c[(0, 0)],
        c[(0, 1)],
        c[(0, 2)],
        c[(1, 1)],
        c[(1, 2)],
        c[(2, 2)]
    )
}

/// The columns every estimates CSV of a single light starts with (`replay`, `run
/// --estimates`), as [`EstimateCsv`] fills them.
pub const ESTIMATE_CSV_COLUMNS: &str =
    "capture_us,light_x_m,light_y_m,light_z_m,vx_mps,vy_mps,vz_mps,cxx,cxy,cxz,cyy,cyz,czz,cameras";

/// With a constellation: the centre of gravity, the attitude (body FRD -> room) and its
/// covariance, roll, pitch, yaw (NED, degrees), and `fix`: `pose`, or `position only` (the
/// attitude then predicted, not measured; the report leaves it out).
pub const BODY_ESTIMATE_CSV_COLUMNS: &str = "capture_us,x_m,y_m,z_m,vx_mps,vy_mps,vz_mps,cxx,cxy,cxz,cyy,cyz,czz,cameras,qw,qx,qy,qz,theta_cxx,theta_cxy,theta_cxz,theta_cyy,theta_cyz,theta_czz,roll_deg,pitch_deg,yaw_deg,fix";

/// `estimates.csv` -> `estimates-NAME.csv` (the vehicle's name, unsafe characters as `_`): where
/// the daemon and `replay` write each vehicle's estimates, and the SITL recorder its truth.
pub fn per_vehicle_path(path: &std::path::Path, name: &str) -> std::path::PathBuf {
    let safe: String = name
        .chars()
        .map(|c| {
            if c.is_ascii_alphanumeric() || c == '-' || c == '_' {
                c
            } else {
                '_'
            }
        })
        .collect();
    let stem = path
        .file_stem()
        .map(|s| s.to_string_lossy().into_owned())
        .unwrap_or_else(|| "estimates".into());
    let name = match path.extension() {
        Some(ext) => format!("{stem}-{safe}.{}", ext.to_string_lossy()),
        None => format!("{stem}-{safe}"),
    };
    path.with_file_name(name)
}

/// The estimates CSV's first columns, for a config: a light's, or a constellation's.
#[derive(Debug, Clone)]
pub struct EstimateCsv {
    /// With a constellation: the room's place on the Earth, for roll, pitch and yaw.
    body: Option<RoomToNed>,
}

impl EstimateCsv {
    pub fn new(cfg: &crate::config::Config) -> Self {
        Self::of_vehicle(cfg, &cfg.vehicle)
    }

    /// For one vehicle of the config (`[vehicle]` or a `[[vehicles]]` entry).
    pub fn of_vehicle(cfg: &crate::config::Config, vehicle: &crate::config::VehicleConfig) -> Self {
        Self {
            body: vehicle
                .lights_frd_m
                .is_some()
                .then(|| RoomToNed::new(cfg.room.heading_deg)),
        }
    }

    /// The header's first columns.
    pub fn columns(&self) -> &'static str {
        if self.body.is_some() {
            BODY_ESTIMATE_CSV_COLUMNS
        } else {
            ESTIMATE_CSV_COLUMNS
        }
    }

    /// One estimate as the cells of [`Self::columns`]: the position to the last bit (the
    /// shortest decimal that reads back to the same `f64`), so that two runs can be compared
    /// exactly; velocities to 10 um/s, covariances to 5 digits, the quaternion to 1e-9 (about
    /// 2e-9 rad). An estimate without an attitude leaves the attitude's cells empty.
    pub fn fields(&self, est: &crate::fusion::OutgoingEstimate) -> String {
        let (p, v) = (est.position.0, est.velocity.0);
        let mut row = format!(
            "{},{},{},{},{:.5},{:.5},{:.5},{},{}",
            est.capture_us,
            p.x,
            p.y,
            p.z,
            v.x,
            v.y,
            v.z,
            cov_upper_csv(&est.covariance),
            est.cameras
        );
        if let Some(ned) = &self.body {
            match &est.attitude {
                Some(a) => {
                    let q = UnitQuaternion::from_rotation_matrix(&a.body_to_room);
                    let (roll, pitch, yaw) = (ned.rotation() * a.body_to_room).euler_angles();
                    row.push_str(&format!(
                        ",{:.9},{:.9},{:.9},{:.9},{},{:.5},{:.5},{:.5}",
                        q.w,
                        q.i,
                        q.j,
                        q.k,
                        cov_upper_csv(&a.covariance),
                        roll.to_degrees(),
                        pitch.to_degrees(),
                        yaw.to_degrees()
                    ));
                }
                None => row.push_str(",,,,,,,,,,,,,"),
            }
            row.push(',');
            row.push_str(est.kind.name());
        }
        row
    }
}

/// Reads an estimates CSV; `default_method` names rows without a `method` column. Rows a
/// replay marked as held back by the link (`sent` 0) are left out: see
/// [`read_sent_estimates`].
pub fn read_estimates(path: &Path, default_method: &str) -> Result<Vec<Estimate>, InputError> {
    read_sent_estimates(path, default_method).map(|(e, _)| e)
}

/// [`read_estimates`], and how many rows were left out because the link would not have sent
/// them (a `replay` CSV's `sent` column 0: more uncertain than the link's `max_sigma_m`): what
/// the autopilot got is what is scored.
pub fn read_sent_estimates(
    path: &Path,
    default_method: &str,
) -> Result<(Vec<Estimate>, usize), InputError> {
    let csv = Csv::read(path)?;
    let sent_col = csv.cols.get("sent").copied();
    let mut held_back = 0;
    let (cols, point) = if csv.has("light_x_m") {
        (["light_x_m", "light_y_m", "light_z_m"], Point::Light)
    } else {
        (["x_m", "y_m", "z_m"], Point::CentreOfGravity)
    };
    if !cols.iter().all(|c| csv.has(c)) {
        return Err(InputError::Format {
            path: path.to_owned(),
            message: "no position columns (x_m, y_m, z_m or light_x_m, light_y_m, light_z_m)"
                .into(),
        });
    }
    let mut out = Vec::with_capacity(csv.rows.len());
    for r in 0..csv.rows.len() {
        if sent_col
            .and_then(|i| csv.rows[r].get(i))
            .is_some_and(|v| v.trim() == "0")
        {
            held_back += 1;
            continue;
        }
        let Some(pos) = csv.vec3(r, cols)? else {
            continue;
        };
        let cov = if csv.has("cxx") {
            let g = |c: &str| csv.num(r, c);
            let (xx, xy, xz, yy, yz, zz) = (
                g("cxx")?,
                g("cxy")?,
                g("cxz")?,
                g("cyy")?,
                g("cyz")?,
                g("czz")?,
            );
            Some(Matrix3::new(xx, xy, xz, xy, yy, yz, xz, yz, zz))
        } else {
            csv.vec3(r, ["sigma_x_m", "sigma_y_m", "sigma_z_m"])?
                .map(|s| Matrix3::from_diagonal(&s.component_mul(&s)))
        };
        let method = match csv.cols.get("method") {
            Some(i) => csv.rows[r].get(*i).cloned().unwrap_or_default(),
            None => default_method.to_string(),
        };
        let opt = |c: &str| -> Result<Option<f64>, InputError> {
            if csv.has(c) {
                Ok(Some(csv.num(r, c)?).filter(|v| v.is_finite() && *v >= 0.0))
            } else {
                Ok(None)
            }
        };
        let cameras = opt("cameras")?.map(|v| v as u32);
        // A position-only fix's attitude is a prediction: not an attitude estimate.
        let predicted_only = csv
            .cols
            .get("fix")
            .and_then(|i| csv.rows[r].get(*i))
            .is_some_and(|f| f == crate::fusion::FixKind::PositionOnly.name());
        let (attitude, attitude_cov) = if predicted_only {
            (None, None)
        } else {
            (csv.quaternion(r)?, csv.upper(r, "theta_")?)
        };
        let latency_us = opt("latency_us")?;
        let reset_counter = opt("reset_counter")?.map(|v| v as u32);
        out.push(Estimate {
            t_us: csv.time_us(r)?,
            method,
            pos,
            point,
            cov: cov.filter(|c| c.iter().all(|v| v.is_finite())),
            cameras,
            latency_us,
            reset_counter,
            attitude,
            attitude_cov,
        });
    }
    Ok((out, held_back))
}

/// The truth at `t_us`, interpolated linearly; `None` outside the truth's span.
pub fn truth_at(truth: &[Truth], t_us: u64) -> Option<Truth> {
    let i = truth.partition_point(|s| s.t_us < t_us);
    if i < truth.len() && truth[i].t_us == t_us {
        return Some(truth[i]);
    }
    if i == 0 || i >= truth.len() {
        return None;
    }
    let (a, b) = (&truth[i - 1], &truth[i]);
    let f = (t_us - a.t_us) as f64 / (b.t_us - a.t_us) as f64;
    let lerp = |x: Vector3<f64>, y: Vector3<f64>| x + (y - x) * f;
    Some(Truth {
        t_us,
        cog: lerp(a.cog, b.cog),
        light: a.light.zip(b.light).map(|(x, y)| lerp(x, y)),
        reference: a.reference.zip(b.reference).map(|(x, y)| lerp(x, y)),
        attitude: a
            .attitude
            .zip(b.attitude)
            .map(|(x, y)| x.try_slerp(&y, f, 1e-12).unwrap_or(x)),
    })
}

/// ArduPilot's SIMSTATE (ardupilotmega dialect): lat/lng without altitude.
const SIMSTATE_ID: u32 = 164;

/// What [`read_tlog`] read: the truth, our estimates, and where the truth's origin came from.
#[derive(Debug, Clone)]
pub struct Tlog {
    pub truth: Vec<Truth>,
    pub estimates: Vec<Estimate>,
    /// One line on the truth's reference (the report shows it).
    pub reference: String,
}

/// Reads a telemetry log: our VISION_POSITION_ESTIMATE as estimates (method `tlog`) and the
/// simulator's SIM_STATE as truth, referenced as the flight is: north and east about the EKF
/// origin our estimates are relative to (`origin`, the config's `[room] origin`, else the
/// autopilot's own GPS_GLOBAL_ORIGIN in the log, else the first SIM_STATE); down from the
/// vehicle's start (the first SIM_STATE: the room's floor where the vehicle stood, as the SITL
/// harness places the room). The EKF origin's altitude is not used: the daemon sends what the
/// config says (the harness writes 0), while SIM_STATE's altitude is above the simulator's sea
/// level (584 m at ArduPilot's default home), so the two need not agree. The log must begin
/// before take-off. A log with only ArduPilot's SIMSTATE (164) is refused with that reason: it
/// has no altitude.
pub fn read_tlog(
    path: &Path,
    heading_deg: f64,
    origin: Option<(f64, f64)>,
) -> Result<Tlog, InputError> {
    let bytes = std::fs::read(path).map_err(|source| InputError::Read {
        path: path.to_owned(),
        source,
    })?;
    let room = RoomToNed::new(heading_deg);
    let mut est = Vec::new();
    let mut sims: Vec<(u64, Geodetic)> = Vec::new();
    let mut gps_origin: Option<(f64, f64)> = None;
    let mut t0: Option<u64> = None;
    let mut simstate = 0usize;
    let mut i = 0usize;
    while i + 8 < bytes.len() {
        let mut ts = [0u8; 8];
        ts.copy_from_slice(&bytes[i..i + 8]);
        let t_abs = u64::from_be_bytes(ts);
        let p = i + 8;
        let len = match bytes[p] {
            0xFD if p + 10 <= bytes.len() => {
                12 + bytes[p + 1] as usize + if bytes[p + 2] & 1 != 0 { 13 } else { 0 }
            }
            0xFE if p + 6 <= bytes.len() => 8 + bytes[p + 1] as usize,
            _ => {
                i += 1;
                continue;
            }
        };
        if p + len > bytes.len() {
            break;
        }
        let version = if bytes[p] == 0xFD {
            MavlinkVersion::V2
        } else {
            MavlinkVersion::V1
        };
        let msg_id = if version == MavlinkVersion::V2 {
            u32::from(bytes[p + 7]) | u32::from(bytes[p + 8]) << 8 | u32::from(bytes[p + 9]) << 16
        } else {
            u32::from(bytes[p + 5])
        };
        if msg_id == SIMSTATE_ID {
            simstate += 1;
        }
        let mut r = mavlink::MavlinkReader::new(&bytes[p..p + len]);
        if let Ok((_, msg)) = r.read_message::<MavMessage>(version) {
            let t_rel = t_abs.saturating_sub(*t0.get_or_insert(t_abs));
            match msg {
                MavMessage::VISION_POSITION_ESTIMATE(v) => {
                    // A message with a non-finite position is not an estimate; a non-finite
                    // covariance only loses the covariance.
                    let ned = Vector3::new(f64::from(v.x), f64::from(v.y), f64::from(v.z));
                    if ned.iter().all(|x| x.is_finite()) {
                        est.push(Estimate {
                            t_us: t_rel,
                            method: "tlog".into(),
                            pos: room.vector_from_ned(&ned),
                            point: Point::CentreOfGravity,
                            cov: messages::decode_vision_position(&v)
                                .map(|(_, c)| room.covariance_from_ned(&c)),
                            cameras: None,
                            latency_us: None,
                            reset_counter: Some(u32::from(v.reset_counter)),
                            attitude: None,
                            attitude_cov: None,
                        });
                    }
                }
                MavMessage::SIM_STATE(s) => {
                    let g = Geodetic {
                        lat_deg: geodetic::sim_state_degrees(s.lat_int, s.lat),
                        lon_deg: geodetic::sim_state_degrees(s.lon_int, s.lon),
                        alt_m: f64::from(s.alt),
                    };
                    if [g.lat_deg, g.lon_deg, g.alt_m]
                        .iter()
                        .all(|v| v.is_finite())
                    {
                        sims.push((t_rel, g));
                    }
                }
                MavMessage::GPS_GLOBAL_ORIGIN(o) if gps_origin.is_none() => {
                    gps_origin =
                        Some((f64::from(o.latitude) * 1e-7, f64::from(o.longitude) * 1e-7));
                }
                _ => {}
            }
        }
        i = p + len;
    }
    let Some(start) = sims.first().map(|s| s.1) else {
        let message = if simstate > 0 {
            format!("no SIM_STATE messages, only {simstate} of ArduPilot's SIMSTATE (id 164), which carries latitude and longitude but no altitude and so cannot be a 3D truth; request SIM_STATE (id 108) with MAV_CMD_SET_MESSAGE_INTERVAL")
        } else {
            "no SIM_STATE messages (request them with MAV_CMD_SET_MESSAGE_INTERVAL, id 108)".into()
        };
        return Err(InputError::Format {
            path: path.to_owned(),
            message,
        });
    };
    let (horizontal, whence) = match (origin, gps_origin) {
        (Some(o), _) => (o, "the config's [room] origin"),
        (None, Some(o)) => (o, "the autopilot's GPS_GLOBAL_ORIGIN in the log"),
        (None, None) => ((start.lat_deg, start.lon_deg), "the first SIM_STATE"),
    };
    let o = Geodetic {
        lat_deg: horizontal.0,
        lon_deg: horizontal.1,
        alt_m: start.alt_m,
    };
    let mut truth: Vec<Truth> = sims
        .iter()
        .map(|(t, g)| Truth {
            t_us: *t,
            cog: room.vector_from_ned(&geodetic::to_ned(Projection::ArduPilot, g, &o)),
            light: None,
            reference: None,
            attitude: None,
        })
        .collect();
    truth.sort_by_key(|t| t.t_us);
    Ok(Tlog {
        truth,
        estimates: est,
        reference: format!(
            "The truth (SIM_STATE) is referenced as the flight is: north and east about {whence} ({:.7}, {:.7}), down from the vehicle's start (the first SIM_STATE, {:.2} m above the simulator's sea level).",
            o.lat_deg, o.lon_deg, o.alt_m
        ),
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn truth_interpolates_and_csv_columns_are_found_by_name() {
        let dir = std::env::temp_dir().join(format!("fm-inputs-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let t = dir.join("truth.csv");
        std::fs::write(&t, "timestamp_us,x_m,y_m,z_m,light_x_m,light_y_m,light_z_m\n0,0,0,1,0,0,1.03\n100,1,0,1,1,0,1.03\n").unwrap();
        let truth = read_truth(&t).unwrap();
        let mid = truth_at(&truth, 25).unwrap();
        assert!((mid.cog - Vector3::new(0.25, 0.0, 1.0)).norm() < 1e-12);
        assert!(truth_at(&truth, 101).is_none());
        let e = dir.join("est.csv");
        std::fs::write(&e, "capture_us,light_x_m,light_y_m,light_z_m,cxx,cxy,cxz,cyy,cyz,czz,cameras\n50,0.5,0,1.03,1e-6,0,0,1e-6,0,1e-6,2\n").unwrap();
        let est = read_estimates(&e, "replay").unwrap();
        assert_eq!(est[0].point, Point::Light);
        assert_eq!(est[0].method, "replay");
        assert_eq!(est[0].cameras, Some(2));
        assert!((est[0].cov.unwrap()[(1, 1)] - 1e-6).abs() < 1e-18);
        std::fs::write(&e, "t_s,method,x_m,y_m,z_m\n0.1,a,abc,0,0\n").unwrap();
        let err = read_estimates(&e, "x").unwrap_err().to_string();
        assert!(err.contains("line 2") && err.contains("x_m"), "{err}");
        // A replay's rows its link would have held back (`sent` 0) are not scored, and counted.
        std::fs::write(
            &e,
            "capture_us,light_x_m,light_y_m,light_z_m,latency_us,sent\n10,0,0,1,5.0,1\n20,0,0,9,5.0,0\n30,0,0,1.1,5.0,1\n",
        )
        .unwrap();
        let (kept, held_back) = read_sent_estimates(&e, "replay").unwrap();
        assert_eq!(held_back, 1);
        let t: Vec<u64> = kept.iter().map(|e| e.t_us).collect();
        assert_eq!(t, [10, 30]);
        assert_eq!(read_estimates(&e, "replay").unwrap().len(), 2);
        std::fs::remove_dir_all(&dir).unwrap();
    }

    #[test]
    fn a_constellation_estimate_reads_back_with_its_attitude() {
        use crate::fusion::{BodyAttitude, OutgoingEstimate};
        use crate::geometry::{RoomPoint, RoomVelocity};
        use nalgebra::Rotation3;
        let mut cfg = crate::config::Config::load(
            &std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("config/paper-lab.toml"),
        )
        .unwrap();
        assert_eq!(EstimateCsv::new(&cfg).columns(), ESTIMATE_CSV_COLUMNS);
        cfg.vehicle.lights_frd_m = Some(vec![[0.2, 0.0, 0.0], [0.0, 0.2, 0.0], [-0.2, 0.0, 0.0]]);
        cfg.room.heading_deg = 30.0;
        let w = EstimateCsv::new(&cfg);
        let r = Rotation3::from_euler_angles(0.1, -0.2, 2.5);
        let theta_cov = Matrix3::new(4e-6, 1e-7, 0.0, 1e-7, 5e-6, 0.0, 0.0, 0.0, 9e-6);
        let est = OutgoingEstimate {
            seq: 1,
            capture_us: 1_000,
            made_us: 1_000,
            arrival_us: 1_000,
            position: RoomPoint::new(1.0, 2.0, 0.5),
            covariance: Matrix3::identity() * 1e-6,
            velocity: RoomVelocity::new(0.0, 0.0, 0.0),
            velocity_covariance: Matrix3::identity(),
            reset_epoch: 0,
            cameras: 3,
            attitude: Some(BodyAttitude {
                body_to_room: r,
                covariance: theta_cov,
                rate_room: Vector3::zeros(),
                rate_covariance: Matrix3::identity(),
            }),
            kind: crate::fusion::FixKind::Pose,
        };
        let dir = std::env::temp_dir().join(format!("fm-body-csv-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let e = dir.join("est.csv");
        let none = OutgoingEstimate {
            attitude: None,
            capture_us: 2_000,
            ..est
        };
        let predicted = OutgoingEstimate {
            kind: crate::fusion::FixKind::PositionOnly,
            capture_us: 3_000,
            ..est
        };
        std::fs::write(
            &e,
            format!(
                "{}\n{}\n{}\n{}\n",
                w.columns(),
                w.fields(&est),
                w.fields(&none),
                w.fields(&predicted)
            ),
        )
        .unwrap();
        let back = read_estimates(&e, "replay").unwrap();
        assert_eq!(back[0].point, Point::CentreOfGravity);
        let q = back[0].attitude.unwrap().to_rotation_matrix();
        assert!(crate::geometry::rotation::rotation_angle(&(q * r.inverse())) < 1e-8);
        assert!((back[0].attitude_cov.unwrap() - theta_cov).norm() < 1e-10);
        assert!(back[1].attitude.is_none() && back[1].attitude_cov.is_none());
        assert!(
            back[2].attitude.is_none(),
            "a predicted attitude is no estimate"
        );
        assert!((back[2].pos - back[0].pos).norm() == 0.0);
        std::fs::write(&e, "t_s,x_m,y_m,z_m,qw,qx,qy,qz\n0,0,0,0,0.5,0,0,0\n").unwrap();
        let err = read_truth(&e).unwrap_err().to_string();
        assert!(
            err.contains("line 2") && err.contains("not a rotation"),
            "{err}"
        );
        std::fs::remove_dir_all(&dir).unwrap();
    }
}

//! From aligned inputs to every number the report shows.

use std::path::Path;

use nalgebra::{Matrix3, Vector3};
use serde::Serialize;

use super::inputs::{self, Estimate, InputError, Point, Truth};
use super::metrics::{
    binned, Bin, Consistency, Dropouts, ErrorTable, Latency, Moments, Percentiles, Resets,
};
use crate::config::Config;
use crate::geometry::math::wrap_angle;
use crate::geometry::rotation::rotation_angle;
use crate::geometry::RoomToNed;

/// A camera's place, for the distance breakdown and the placement figure.
#[derive(Debug, Clone, Serialize)]
pub struct CameraInfo {
    pub name: String,
    pub centre: [f64; 3],
    pub axis: [f64; 3],
}

/// The closed loop's log (the SITL's `closed_loop.csv`).
#[derive(Debug, Clone, Default)]
pub struct ClosedLoopLog {
    pub t_us: Vec<u64>,
    pub truth: Vec<Vector3<f64>>,
    pub reference: Vec<Vector3<f64>>,
    pub autopilot: Vec<Vector3<f64>>,
    pub vision: Vec<Option<Vector3<f64>>>,
    /// Every estimate the autopilot received (`vision.csv`), with the truth at its capture time.
    pub received: Vec<Received>,
}

/// One estimate as the closed loop's autopilot received it.
#[derive(Debug, Clone, PartialEq)]
pub struct Received {
    pub estimate: Estimate,
    pub truth: Vector3<f64>,
}

/// Everything a report is made from.
#[derive(Debug, Clone, Default)]
pub struct ReportInput {
    pub title: String,
    pub notes: Vec<String>,
    pub truth: Vec<Truth>,
    pub estimates: Vec<Estimate>,
    pub cameras: Vec<CameraInfo>,
    /// The seed's evaluation window, seconds from the start, if it applies.
    pub window_s: Option<f64>,
    /// Camera pose errors (the seed's Tables 2 to 5 form), passed through from a SITL run.
    pub calibration: Option<serde_json::Value>,
    pub closed_loop: Option<ClosedLoopLog>,
    /// The room's heading (degrees clockwise from north), for roll, pitch and yaw as the
    /// autopilot has them (NED); 0 when no config says.
    pub heading_deg: f64,
}

/// One method's results.
#[derive(Debug, Clone, Serialize)]
pub struct MethodResult {
    pub name: String,
    pub compared_with: String,
    pub n: usize,
    /// Estimates outside the truth's time span.
    pub unmatched: usize,
    pub flight: ErrorTable,
    pub window: Option<ErrorTable>,
    pub percentiles: Percentiles,
    pub consistency: Option<Consistency>,
    pub by_distance: Vec<Bin>,
    pub by_cameras: Vec<Bin>,
    pub dropouts: Dropouts,
    /// Frame arrival to estimate output, when the estimates log it.
    pub latency: Option<Latency>,
    /// Reset-counter changes, when the estimates log the counter.
    pub resets: Option<Resets>,
    /// The attitude's errors, when both the estimates and the truth carry an attitude.
    pub attitude: Option<AttitudeResult>,
}

/// One method's attitude errors against the interpolated truth: roll, pitch and yaw as the
/// autopilot has them (NED, degrees), the total angle between the rotations, and the
/// consistency of the 3x3 attitude covariance (of the small rotation on the left, room frame).
#[derive(Debug, Clone, Serialize)]
pub struct AttitudeResult {
    pub n: usize,
    pub roll_deg: Moments,
    pub pitch_deg: Moments,
    pub yaw_deg: Moments,
    /// The angle of `R_est R_true^T`, degrees.
    pub angle_rms_deg: f64,
    pub angle_deg: Percentiles,
    /// Mean NEES 3 when the covariance is right.
    pub consistency: Option<Consistency>,
}

/// One estimate's attitude error: time, roll / pitch / yaw differences (NED, rad), the small
/// rotation `log(R_est R_true^T)` (room frame, rad) and the estimate's covariance.
pub type AlignedAttitude = Vec<(u64, Vector3<f64>, Vector3<f64>, Option<Matrix3<f64>>)>;

/// The attitude errors of one method (estimates with an attitude, at times the truth has one).
pub fn align_attitude(input: &ReportInput, method: &str) -> AlignedAttitude {
    let ned = RoomToNed::new(input.heading_deg);
    let euler = |r: &nalgebra::Rotation3<f64>| {
        let (roll, pitch, yaw) = (ned.rotation() * r).euler_angles();
        Vector3::new(roll, pitch, yaw)
    };
    input
        .estimates
        .iter()
        .filter(|e| e.method == method)
        .filter_map(|e| {
            let est = e.attitude?.to_rotation_matrix();
            let truth = inputs::truth_at(&input.truth, e.t_us)?
                .attitude?
                .to_rotation_matrix();
            let d = (euler(&est) - euler(&truth)).map(wrap_angle);
            let theta = (est * truth.inverse()).scaled_axis();
            Some((e.t_us, d, theta, e.attitude_cov))
        })
        .collect()
}

impl AttitudeResult {
    fn of(a: &AlignedAttitude) -> Option<Self> {
        if a.is_empty() {
            return None;
        }
        let axis = |k: usize| -> Vec<f64> { a.iter().map(|x| x.1[k].to_degrees()).collect() };
        let angles: Vec<f64> = a
            .iter()
            .map(|x| rotation_angle(&nalgebra::Rotation3::new(x.2)).to_degrees())
            .collect();
        let with_cov: Vec<(Vector3<f64>, Matrix3<f64>)> =
            a.iter().filter_map(|x| x.3.map(|c| (x.2, c))).collect();
        Some(Self {
            n: a.len(),
            roll_deg: Moments::of(&axis(0)),
            pitch_deg: Moments::of(&axis(1)),
            yaw_deg: Moments::of(&axis(2)),
            angle_rms_deg: Moments::of(&angles).rms,
            angle_deg: Percentiles::of(&angles),
            consistency: (!with_cov.is_empty()).then(|| Consistency::of(&with_cov)),
        })
    }
}

/// The closed loop's tables.
#[derive(Debug, Clone, Serialize)]
pub struct ClosedLoopResult {
    pub tracking: ErrorTable,
    pub autopilot_estimate: ErrorTable,
    pub vision: ErrorTable,
    /// Of every received estimate: frame written to the socket -> message read by the autopilot.
    pub latency: Option<Latency>,
    pub resets: Option<Resets>,
    pub consistency: Option<Consistency>,
}

/// The seed paper's published figures that the issues quote.
#[derive(Debug, Clone, Serialize)]
pub struct SeedPublished {
    pub pose_from_p3p_total_rms_m: f64,
    pub mean_error_m: f64,
    pub camera_position_error_m: [f64; 2],
    pub camera_orientation_error_max_deg: f64,
}

pub const SEED: SeedPublished = SeedPublished {
    pose_from_p3p_total_rms_m: 0.0423,
    mean_error_m: 0.04,
    camera_position_error_m: [0.0152, 0.0071],
    camera_orientation_error_max_deg: 0.1,
};

/// Every number of the report.
#[derive(Debug, Clone, Serialize)]
pub struct Summary {
    pub title: String,
    pub notes: Vec<String>,
    pub window_s: Option<f64>,
    pub seed_published: SeedPublished,
    pub methods: Vec<MethodResult>,
    pub calibration: Option<serde_json::Value>,
    pub closed_loop: Option<ClosedLoopResult>,
}

/// Aligned errors of one method: time, error, covariance, cameras, estimate.
pub type Aligned = Vec<(
    u64,
    Vector3<f64>,
    Option<Matrix3<f64>>,
    Option<u32>,
    Vector3<f64>,
)>;

/// The method names in order of first appearance.
pub fn methods(input: &ReportInput) -> Vec<String> {
    let mut names: Vec<String> = Vec::new();
    for e in &input.estimates {
        if !names.contains(&e.method) {
            names.push(e.method.clone());
        }
    }
    names
}

/// Errors of one method against the interpolated truth.
pub fn align(input: &ReportInput, method: &str) -> (Aligned, usize, Point) {
    let mut out = Vec::new();
    let mut unmatched = 0;
    let mut point = Point::CentreOfGravity;
    for e in input.estimates.iter().filter(|e| e.method == method) {
        point = e.point;
        let Some(t) = inputs::truth_at(&input.truth, e.t_us) else {
            unmatched += 1;
            continue;
        };
        let want = match e.point {
            Point::CentreOfGravity => Some(t.cog),
            Point::Light => t.light,
        };
        match want {
            Some(w) => out.push((e.t_us, e.pos - w, e.cov, e.cameras, e.pos)),
            None => unmatched += 1,
        }
    }
    (out, unmatched, point)
}

fn t0(input: &ReportInput) -> u64 {
    input.truth.first().map(|t| t.t_us).unwrap_or(0)
}

/// Computes the summary.
pub fn analyse(input: &ReportInput) -> Summary {
    let start = t0(input);
    let methods = methods(input)
        .into_iter()
        .map(|name| {
            let (a, unmatched, point) = align(input, &name);
            let errs: Vec<Vector3<f64>> = a.iter().map(|x| x.1).collect();
            let norms: Vec<f64> = errs.iter().map(|e| e.norm()).collect();
            let window = input.window_s.map(|w| {
                let v: Vec<Vector3<f64>> = a
                    .iter()
                    .filter(|x| (x.0.saturating_sub(start)) as f64 * 1e-6 <= w)
                    .map(|x| x.1)
                    .collect();
                ErrorTable::of(&v)
            });
            let with_cov: Vec<(Vector3<f64>, Matrix3<f64>)> =
                a.iter().filter_map(|x| x.2.map(|c| (x.1, c))).collect();
            let by_distance = if input.cameras.is_empty() {
                Vec::new()
            } else {
                let pairs: Vec<(f64, f64)> = a
                    .iter()
                    .map(|x| {
                        let d = input
                            .cameras
                            .iter()
                            .map(|c| (x.4 - Vector3::from(c.centre)).norm())
                            .fold(f64::INFINITY, f64::min);
                        (d, x.1.norm())
                    })
                    .collect();
                binned(&pairs, 0.5, "m")
            };
            let cams: Vec<(f64, f64)> = a
                .iter()
                .filter_map(|x| x.3.map(|c| (f64::from(c), x.1.norm())))
                .collect();
            let times: Vec<u64> = a.iter().map(|x| x.0).collect();
            let mine: Vec<&Estimate> = input
                .estimates
                .iter()
                .filter(|e| e.method == name)
                .collect();
            let latencies: Vec<f64> = mine.iter().filter_map(|e| e.latency_us).collect();
            let mut counters: Vec<(u64, u32)> = mine
                .iter()
                .filter_map(|e| e.reset_counter.map(|r| (e.t_us, r)))
                .collect();
            counters.sort_by_key(|c| c.0);
            let attitude = AttitudeResult::of(&align_attitude(input, &name));
            MethodResult {
                compared_with: match point {
                    Point::CentreOfGravity => "true centre of gravity".into(),
                    Point::Light => "true light position".into(),
                },
                name,
                n: a.len(),
                unmatched,
                flight: ErrorTable::of(&errs),
                window,
                percentiles: Percentiles::of(&norms),
                consistency: (!with_cov.is_empty()).then(|| Consistency::of(&with_cov)),
                by_distance,
                by_cameras: binned(&cams, 1.0, ""),
                dropouts: Dropouts::of(&times, 2.5),
                latency: Latency::of(&latencies),
                resets: (!counters.is_empty()).then(|| Resets::of(&counters, start)),
                attitude,
            }
        })
        .collect();
    let closed_loop = input.closed_loop.as_ref().map(|c| {
        let after = |i: usize| c.t_us[i].saturating_sub(c.t_us[0]) >= 1_000_000;
        let idx: Vec<usize> = (0..c.t_us.len()).filter(|i| after(*i)).collect();
        ClosedLoopResult {
            tracking: ErrorTable::of(
                &idx.iter()
                    .map(|&i| c.truth[i] - c.reference[i])
                    .collect::<Vec<_>>(),
            ),
            autopilot_estimate: ErrorTable::of(
                &idx.iter()
                    .map(|&i| c.autopilot[i] - c.truth[i])
                    .collect::<Vec<_>>(),
            ),
            vision: ErrorTable::of(
                &idx.iter()
                    .filter_map(|&i| c.vision[i].map(|v| v - c.truth[i]))
                    .collect::<Vec<_>>(),
            ),
            latency: Latency::of(
                &c.received
                    .iter()
                    .filter_map(|r| r.estimate.latency_us)
                    .collect::<Vec<_>>(),
            ),
            resets: (!c.received.is_empty()).then(|| {
                let v: Vec<(u64, u32)> = c
                    .received
                    .iter()
                    .filter_map(|r| r.estimate.reset_counter.map(|k| (r.estimate.t_us, k)))
                    .collect();
                Resets::of(&v, c.t_us.first().copied().unwrap_or(0))
            }),
            consistency: {
                let v: Vec<(Vector3<f64>, Matrix3<f64>)> = c
                    .received
                    .iter()
                    .filter_map(|r| r.estimate.cov.map(|k| (r.estimate.pos - r.truth, k)))
                    .collect();
                (!v.is_empty()).then(|| Consistency::of(&v))
            },
        }
    });
    Summary {
        title: input.title.clone(),
        notes: input.notes.clone(),
        window_s: input.window_s,
        seed_published: SEED,
        methods,
        calibration: input.calibration.clone(),
        closed_loop,
    }
}

/// Camera places from a daemon config.
pub fn cameras_from_config(path: &Path) -> Result<Vec<CameraInfo>, super::ReportError> {
    let cfg = Config::load(path)?;
    let cams = cfg.cameras()?;
    Ok(cfg
        .cameras
        .iter()
        .zip(cams)
        .map(|(c, cam)| {
            let a = cam.pose.optical_axis();
            let a = a.as_vector();
            CameraInfo {
                name: c.name.clone(),
                centre: [
                    cam.pose.centre.0.x,
                    cam.pose.centre.0.y,
                    cam.pose.centre.0.z,
                ],
                axis: [a.x, a.y, a.z],
            }
        })
        .collect())
}

/// Reads the SITL's `closed_loop.csv`.
pub fn read_closed_loop(path: &Path) -> Result<ClosedLoopLog, InputError> {
    let text = std::fs::read_to_string(path).map_err(|source| InputError::Read {
        path: path.to_owned(),
        source,
    })?;
    let mut log = ClosedLoopLog::default();
    for (i, line) in text.lines().enumerate().skip(1) {
        let f: Vec<f64> = line
            .split(',')
            .map(|v| v.trim().parse::<f64>().unwrap_or(f64::NAN))
            .collect();
        if f.len() < 14 || !f[0].is_finite() {
            return Err(InputError::Format {
                path: path.to_owned(),
                message: format!("line {}: expected 14 numeric columns", i + 1),
            });
        }
        let v = |k: usize| Vector3::new(f[k], f[k + 1], f[k + 2]);
        log.t_us.push((f[0] * 1e6).round() as u64);
        log.truth.push(v(1));
        log.reference.push(v(4));
        log.autopilot.push(v(7));
        let vis = v(10);
        log.vision
            .push(vis.iter().all(|x| x.is_finite()).then_some(vis));
    }
    Ok(log)
}

/// Reads the SITL's `vision.csv`: an estimates file with the truth in `true_x, true_y, true_z`.
pub fn read_received(path: &Path) -> Result<Vec<Received>, InputError> {
    let est = inputs::read_estimates(path, "received")?;
    let truth = inputs::read_truth_columns(path, ["true_x", "true_y", "true_z"])?;
    if truth.len() != est.len() {
        return Err(InputError::Format {
            path: path.to_owned(),
            message: format!(
                "{} rows with an estimate but {} with a truth",
                est.len(),
                truth.len()
            ),
        });
    }
    Ok(est
        .into_iter()
        .zip(truth)
        .map(|(estimate, truth)| Received { estimate, truth })
        .collect())
}

/// A SITL run directory: truth.csv, estimates.csv, daemon.toml, summary.json, closed_loop.csv
/// and vision.csv (what the closed loop's autopilot received, with latency and reset counter).
pub fn from_run_dir(dir: &Path) -> Result<ReportInput, super::ReportError> {
    let truth = inputs::read_truth(&dir.join("truth.csv"))?;
    let estimates = inputs::read_estimates(&dir.join("estimates.csv"), "estimates")?;
    let (cameras, heading_deg) = if dir.join("daemon.toml").exists() {
        let path = dir.join("daemon.toml");
        let heading = Config::load(&path)?.room.heading_deg;
        (cameras_from_config(&path)?, heading)
    } else {
        (Vec::new(), 0.0)
    };
    let summary: Option<serde_json::Value> = std::fs::read_to_string(dir.join("summary.json"))
        .ok()
        .and_then(|t| serde_json::from_str(&t).ok());
    let open = summary
        .as_ref()
        .map(|s| s.get("open_loop").unwrap_or(s).clone());
    let notes = open
        .as_ref()
        .and_then(|o| o["notes"].as_array().cloned())
        .map(|a| {
            a.iter()
                .filter_map(|n| n.as_str().map(String::from))
                .collect()
        })
        .unwrap_or_default();
    let closed_loop = if dir.join("closed_loop.csv").exists() {
        let mut log = read_closed_loop(&dir.join("closed_loop.csv"))?;
        if dir.join("vision.csv").exists() {
            log.received = read_received(&dir.join("vision.csv"))?;
        }
        Some(log)
    } else {
        None
    };
    Ok(ReportInput {
        title: format!(
            "SITL run {}",
            open.as_ref()
                .and_then(|o| o["scenario"].as_str())
                .unwrap_or("?")
        ),
        notes,
        truth,
        estimates,
        cameras,
        window_s: open.as_ref().and_then(|o| o["window_s"].as_f64()),
        calibration: open.as_ref().map(|o| o["calibration"].clone()),
        closed_loop,
        heading_deg,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    /// An estimate of the centre of gravity with nothing else logged.
    fn estimate(t_us: u64, method: &str, pos: Vector3<f64>) -> Estimate {
        Estimate {
            t_us,
            method: method.into(),
            pos,
            point: Point::CentreOfGravity,
            cov: None,
            cameras: None,
            latency_us: None,
            reset_counter: None,
            attitude: None,
            attitude_cov: None,
        }
    }

    #[test]
    fn known_errors_give_known_tables() {
        // Truth along x; two methods, one 1 mm high, one 2 mm east with a 1 mm sigma.
        let truth: Vec<Truth> = (0..=10)
            .map(|k| Truth {
                t_us: k * 100_000,
                cog: Vector3::new(k as f64 * 0.1, 0.0, 1.0),
                light: None,
                reference: None,
                attitude: None,
            })
            .collect();
        let mut estimates = Vec::new();
        for k in 0..10u64 {
            let t = k * 100_000 + 50_000;
            let p = Vector3::new(k as f64 * 0.1 + 0.05, 0.0, 1.0);
            estimates.push(Estimate {
                cameras: Some(2),
                latency_us: Some(1000.0 + k as f64),
                reset_counter: Some(u32::from(k >= 5)),
                ..estimate(t, "high", p + Vector3::new(0.0, 0.0, 0.001))
            });
            estimates.push(Estimate {
                cov: Some(Matrix3::identity() * 1e-6),
                cameras: Some(3),
                ..estimate(t, "east", p + Vector3::new(0.0, 0.002, 0.0))
            });
        }
        estimates.push(estimate(5_000_000, "high", Vector3::zeros()));
        let input = ReportInput {
            truth,
            estimates,
            window_s: Some(0.5),
            ..ReportInput::default()
        };
        let s = analyse(&input);
        assert_eq!(s.methods.len(), 2);
        let high = &s.methods[0];
        assert_eq!((high.n, high.unmatched), (10, 1));
        assert!((high.flight.z.mean - 0.001).abs() < 1e-12);
        assert!((high.flight.total.rms - 0.001).abs() < 1e-12);
        assert!(high.flight.x.rms < 1e-12);
        assert_eq!(high.window.unwrap().n, 5);
        assert!(high.consistency.is_none());
        // Latencies 1.000..1.009 ms and the one unmatched row (none); one reset at 0.55 s.
        let l = high.latency.unwrap();
        assert_eq!(l.n, 10);
        assert!((l.p50_ms - 1.004).abs() < 1e-12, "{l:?}");
        let r = high.resets.as_ref().unwrap();
        assert_eq!(r.count, 1);
        assert!((r.times_s[0] - 0.55).abs() < 1e-12);
        assert!(s.methods[1].latency.is_none() && s.methods[1].resets.is_none());
        let east = &s.methods[1];
        // Every error is 2 sigma: NEES 4, all outside 1 sigma, inside 3.
        let c = east.consistency.unwrap();
        assert!((c.mean_nees - 4.0).abs() < 1e-9);
        assert_eq!(c.inside[0], 0.0);
        assert_eq!(c.inside[2], 1.0);
        assert_eq!(east.by_cameras.len(), 1);
        assert_eq!(east.by_cameras[0].label, "3");
    }

    #[test]
    fn a_known_roll_error_is_a_roll_error_whatever_the_yaw_and_heading() {
        use nalgebra::{Rotation3, UnitQuaternion};
        // Level, yawing about the room's Z; the estimate rolled 0.5 deg about the body's
        // forward axis, with a 0.25 deg sigma on every axis: NEES 4.
        let delta = 0.5_f64.to_radians();
        let frd_level = Rotation3::from_matrix_unchecked(Matrix3::from_diagonal(&Vector3::new(
            1.0, -1.0, -1.0,
        )));
        let at =
            |k: u64| Rotation3::from_axis_angle(&Vector3::z_axis(), 0.3 * k as f64) * frd_level;
        for heading_deg in [0.0, 90.0, -37.0] {
            let truth: Vec<Truth> = (0..=10)
                .map(|k| Truth {
                    t_us: k * 100_000,
                    cog: Vector3::zeros(),
                    light: None,
                    reference: None,
                    attitude: Some(UnitQuaternion::from_rotation_matrix(&at(k))),
                })
                .collect();
            let estimates: Vec<Estimate> = (0..=10)
                .map(|k| Estimate {
                    attitude: Some(UnitQuaternion::from_rotation_matrix(
                        &(at(k) * Rotation3::from_axis_angle(&Vector3::x_axis(), delta)),
                    )),
                    attitude_cov: Some(Matrix3::identity() * (delta / 2.0).powi(2)),
                    ..estimate(k * 100_000, "rolled", Vector3::zeros())
                })
                .collect();
            let input = ReportInput {
                truth,
                estimates,
                heading_deg,
                ..ReportInput::default()
            };
            let a = analyse(&input).methods[0].attitude.clone().unwrap();
            assert_eq!(a.n, 11);
            assert!((a.roll_deg.mean - 0.5).abs() < 1e-9, "{a:?}");
            assert!(a.pitch_deg.rms < 1e-9 && a.yaw_deg.rms < 1e-9, "{a:?}");
            assert!((a.angle_rms_deg - 0.5).abs() < 1e-9);
            assert!((a.consistency.unwrap().mean_nees - 4.0).abs() < 1e-6);
        }
    }
}

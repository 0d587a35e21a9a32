//! The open-loop measurement of a vehicle carrying a constellation (`vehicle.lights_frd_m`,
//! `sitl/scenarios/paper-6dof.toml`): every LED rendered in every camera, the shipped pipeline
//! (`CameraStage`s and the `Fuser`'s rigid-body path) built from the daemon config the
//! calibrated poses (P3P + LM on the pattern) give, and its poses against the truth:
//! the centre of gravity's position error, the roll, pitch and yaw errors as the autopilot
//! sees them (NED), and the NEES of the 6-DoF covariance (6 when it is right), both for each
//! frame's raw pose and for the filtered estimate the link sends. It writes `poses.csv` (both
//! series with their roll / pitch / yaw), and `truth.csv` (with the attitude), `estimates.csv`
//! (as `replay` writes them) and `daemon.toml`, which `fisheye-mocap report --run` reads.

use std::fmt::Write as _;
use std::path::Path;
use std::time::Instant;

use anyhow::Context;
use fisheye_mocap::camera::Lens;
use fisheye_mocap::detect::Frame;
use fisheye_mocap::geometry::math::wrap_angle;
use fisheye_mocap::geometry::RoomToNed;
use fisheye_mocap::pipeline::{CameraStage, Fuser};
use fisheye_mocap::report::metrics::{ErrorTable, Moments};
use nalgebra::{Matrix3, Matrix6, Rotation3, Vector3, Vector6};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use serde::Serialize;

use super::{
    flight_pattern_lights, scene_lights_of, seen_by, CameraCalibration, RunOptions, Setup,
};
use crate::daemon_config::daemon_config;
use crate::render::Renderer;
use crate::scenario::Scenario;
use crate::trajectory::State;

/// Errors of one series of poses over one span.
#[derive(Debug, Clone, Serialize)]
pub struct PoseErrors {
    pub position: ErrorTable,
    /// Of roll, pitch and yaw (NED, as the autopilot has them), degrees.
    pub roll_deg: Moments,
    pub pitch_deg: Moments,
    pub yaw_deg: Moments,
    pub yaw_max_abs_deg: f64,
    /// Mean NEES of the 6-DoF covariance (6 when it is right).
    pub mean_nees: f64,
}

/// A series over the seed's window and the whole flight.
#[derive(Debug, Clone, Serialize)]
pub struct PoseSeries {
    pub name: String,
    pub description: String,
    pub window: PoseErrors,
    pub flight: PoseErrors,
    /// Frames without a pose.
    pub missing: usize,
}

/// Everything the run measured.
#[derive(Debug, Clone, Serialize)]
pub struct BodyRunSummary {
    pub scenario: String,
    pub notes: Vec<String>,
    pub flight_s: f64,
    pub frames: usize,
    pub window_s: f64,
    pub leds: usize,
    pub calibration: Vec<CameraCalibration>,
    pub series: Vec<PoseSeries>,
    /// Poses without a usable prediction: labelled from the LEDs' distances, or from a
    /// three-ray pose verified on the other rays.
    pub cold_starts: u64,
    /// Of them, from a three-ray pose (no three LEDs triangulated).
    pub cold_from_rays: u64,
    /// Cold starts refused because two poses fit the rays alike.
    pub ambiguous: u64,
    /// Tracked frames refused because two labellings fit the rays and the prediction alike.
    pub ambiguous_tracked: u64,
    /// Position-only estimates (no pose: the centre of gravity from the rays and the predicted
    /// attitude): their position errors and the mean NEES of their 3x3 covariance (3 ideal).
    /// They are not in the series above.
    pub position_only: ErrorTable,
    pub position_only_nees: f64,
    /// The issue-27 targets' denominators, counted from the truth ([`Visibility`]).
    pub coverage: Coverage,
    pub wall_s: f64,
}

/// LEDs whose projections in one camera lie closer than this merge into one blob, pixels: the
/// detector splits a blob of two of the renderer's 1 px PSF spots into one centre each from
/// about 3.3 px apart (half of them at 3.3 px, 93 to 96 % at 3.5, all from 4:
/// `detect::split`'s tests, with the small-6dof scenario's LED flux at 5 m). Blobs per camera
/// frame over 40 s, the truth at 3 px against the detector: small-6dof 3.75 / 3.79 (at 5 px
/// the truth counts 2.98; before the split the detector found 2.77).
pub const MERGE_PX: f64 = 3.0;

/// What the truth says one frame offered: the cameras that see any LED of the vehicle (on the
/// sensor, not blacked out), the blobs they see in all (LEDs within [`MERGE_PX`] of each other
/// in one camera counted as one), and the distinct LEDs in those blobs.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Visibility {
    pub cameras: usize,
    pub blobs: usize,
    pub leds: usize,
}

impl Visibility {
    /// Each camera's LED pixels (`None` where an LED is off the sensor or the camera dark).
    pub fn of(per_camera: &[Vec<Option<(f64, f64)>>]) -> Self {
        let mut v = Visibility {
            cameras: 0,
            blobs: 0,
            leds: 0,
        };
        let n = per_camera.iter().map(Vec::len).max().unwrap_or(0);
        let mut any = vec![false; n];
        for px in per_camera {
            // Single linkage: LEDs closer than MERGE_PX, directly or through others, are one.
            let mut root: Vec<usize> = (0..px.len()).collect();
            fn find(r: &mut [usize], i: usize) -> usize {
                let mut i = i;
                while r[i] != i {
                    r[i] = r[r[i]];
                    i = r[i];
                }
                i
            }
            for i in 0..px.len() {
                for j in 0..i {
                    if let (Some(a), Some(b)) = (px[i], px[j]) {
                        if (a.0 - b.0).hypot(a.1 - b.1) < MERGE_PX {
                            let (ri, rj) = (find(&mut root, i), find(&mut root, j));
                            root[ri] = rj;
                        }
                    }
                }
            }
            let mut blobs = 0;
            for i in 0..px.len() {
                if px[i].is_some() {
                    any[i] = true;
                    if find(&mut root, i) == i {
                        blobs += 1;
                    }
                }
            }
            if blobs > 0 {
                v.cameras += 1;
                v.blobs += blobs;
            }
        }
        v.leds = any.iter().filter(|a| **a).count();
        v
    }

    /// Two cameras see the vehicle: the target wants an estimate (pose or position only).
    pub fn seen(&self) -> bool {
        self.cameras >= 2
    }

    /// The rays would determine a pose: at least four rays (a minimal three-ray pose and one
    /// to choose among its solutions) through at least three distinct LEDs, from any cameras
    /// (one camera resolving three LEDs and another seeing two merged blobs does).
    pub fn determines_pose(&self) -> bool {
        self.blobs >= 4 && self.leds >= 3
    }
}

/// The frames the targets count, and what the pipeline sent in them.
#[derive(Debug, Clone, Default, Serialize)]
pub struct Coverage {
    /// Frames in which two cameras see any LED, and of them those with a pose sent and those
    /// with a position-only estimate.
    pub seen: usize,
    pub seen_pose: usize,
    pub seen_position_only: usize,
    /// Frames whose rays would determine a pose, and of them those with a pose sent.
    pub determined: usize,
    pub determined_pose: usize,
    /// Blobs per camera frame: what the truth says at [`MERGE_PX`], and what the detector
    /// found (its static lights left out), summed over every camera frame.
    pub truth_blobs: usize,
    pub detected_blobs: usize,
    pub camera_frames: usize,
}

impl Coverage {
    fn add(&mut self, v: Visibility, kind: Option<fisheye_mocap::fusion::FixKind>) {
        use fisheye_mocap::fusion::FixKind;
        if v.seen() {
            self.seen += 1;
            match kind {
                Some(FixKind::PositionOnly) => self.seen_position_only += 1,
                Some(_) => self.seen_pose += 1,
                None => {}
            }
        }
        if v.determines_pose() {
            self.determined += 1;
            if kind.is_some_and(|k| k != FixKind::PositionOnly) {
                self.determined_pose += 1;
            }
        }
    }

    fn pct(a: usize, b: usize) -> f64 {
        100.0 * a as f64 / b.max(1) as f64
    }
}

/// One frame's error of a pose: position (m), roll/pitch/yaw (rad) and the NEES.
#[derive(Debug, Clone, Copy)]
struct FrameError {
    t: f64,
    position: Vector3<f64>,
    euler: Vector3<f64>,
    nees: f64,
}

/// Body FRD -> room of the trajectory's state (its attitude is body FLU -> room).
pub fn body_to_room(s: &State) -> Rotation3<f64> {
    let flu_to_frd = Matrix3::from_diagonal(&Vector3::new(1.0, -1.0, -1.0));
    Rotation3::from_matrix_unchecked(s.att.matrix() * flu_to_frd)
}

/// Roll, pitch, yaw (NED) of a body FRD -> room rotation, radians.
pub(crate) fn euler_ned(ned: &RoomToNed, r: &Rotation3<f64>) -> Vector3<f64> {
    let (roll, pitch, yaw) = (ned.rotation() * r).euler_angles();
    Vector3::new(roll, pitch, yaw)
}

fn frame_error(
    t: f64,
    truth: &State,
    position: &Vector3<f64>,
    attitude: &Rotation3<f64>,
    covariance: &Matrix6<f64>,
    ned: &RoomToNed,
) -> FrameError {
    let r_true = body_to_room(truth);
    let dp = position - truth.pos;
    let theta = (attitude * r_true.inverse()).scaled_axis();
    let e6 = Vector6::new(dp.x, dp.y, dp.z, theta.x, theta.y, theta.z);
    let nees = covariance
        .try_inverse()
        .map_or(f64::NAN, |inv| e6.dot(&(inv * e6)));
    let (a, b) = (euler_ned(ned, attitude), euler_ned(ned, &r_true));
    FrameError {
        t,
        position: dp,
        euler: (a - b).map(wrap_angle),
        nees,
    }
}

fn errors_of(e: &[FrameError]) -> PoseErrors {
    let col = |k: usize| -> Vec<f64> { e.iter().map(|f| f.euler[k].to_degrees()).collect() };
    let nees: Vec<f64> = e.iter().map(|f| f.nees).filter(|v| v.is_finite()).collect();
    PoseErrors {
        position: ErrorTable::of(&e.iter().map(|f| f.position).collect::<Vec<_>>()),
        roll_deg: Moments::of(&col(0)),
        pitch_deg: Moments::of(&col(1)),
        yaw_deg: Moments::of(&col(2)),
        yaw_max_abs_deg: col(2).iter().fold(0.0, |a: f64, v| a.max(v.abs())),
        mean_nees: nees.iter().sum::<f64>() / nees.len().max(1) as f64,
    }
}

/// Runs the scenario's constellation open loop and writes the run directory.
pub fn run(
    sc: &Scenario,
    opts: &RunOptions,
    lenses: &[Lens],
    setup: &Setup,
    intrinsics_note: &str,
) -> anyhow::Result<BodyRunSummary> {
    let wall = Instant::now();
    anyhow::ensure!(
        sc.vehicle.lights_frd_m.is_some(),
        "scenario {}: no vehicle.lights_frd_m",
        sc.name
    );
    let leds_flu = sc.vehicle.lights_flu();
    let mut rng = ChaCha8Rng::seed_from_u64(sc.seed);
    let mut renderer = Renderer::new(sc.sensor, &mut rng);
    std::fs::create_dir_all(&opts.out)
        .with_context(|| format!("{}: cannot create", opts.out.display()))?;
    let cfg = daemon_config(sc, lenses, &setup.calibrated.ours, &setup.statics, 14550);
    let pipeline = cfg
        .pipeline_setup()
        .context("the daemon config of the calibrated poses")?;
    let mut stages = CameraStage::all(&pipeline);
    let mut fuser = Fuser::new(&pipeline);
    let ned = RoomToNed::new(cfg.room.heading_deg);

    let track_cams = sc.tracking_cameras();
    let rate = sc.cameras[0].rate_hz;
    let exposure = sc.cameras[0].exposure_ms * 1e-3;
    let duration = sc.trajectory.flown(opts.duration);
    let n_frames = (duration * rate).floor() as usize;
    let fixed = flight_pattern_lights(sc);
    let mut frame = Frame::new();
    let (mut raw, mut filtered) = (Vec::new(), Vec::new());
    let (mut raw_missing, mut filtered_missing) = (0usize, 0usize);
    let mut position_only: Vec<(Vector3<f64>, Matrix3<f64>)> = Vec::new();
    let mut coverage = Coverage::default();
    let mut csv = String::from(
        "t_s,series,x_m,y_m,z_m,roll_deg,pitch_deg,yaw_deg,true_roll_deg,true_pitch_deg,true_yaw_deg,nees\n",
    );
    // What `fisheye-mocap report` reads: the truth with its attitude, the estimates as sent.
    let mut truth_csv = String::from("timestamp_us,x_m,y_m,z_m,qw,qx,qy,qz\n");
    let est_columns = fisheye_mocap::report::inputs::EstimateCsv::new(&cfg);
    let mut est_csv = format!("{}\n", est_columns.columns());
    let mut progress = crate::progress::Progress::new("open loop (6 DoF)", duration, opts.progress);
    for k in 0..n_frames {
        let t = k as f64 / rate;
        let t_us = (t * 1e6).round() as u64;
        let st = sc.trajectory.state(t);
        let (s0, s1) = (
            sc.trajectory.state(t - exposure / 2.0),
            sc.trajectory.state(t + exposure / 2.0),
        );
        let at = |s: &State, b: &Vector3<f64>| s.pos + s.att * b;
        let drone: Vec<(Vector3<f64>, Vector3<f64>)> =
            leds_flu.iter().map(|b| (at(&s0, b), at(&s1, b))).collect();
        let lights = scene_lights_of(sc, &fixed, &drone);
        let mut fused = Vec::new();
        for (ci, cam) in track_cams.iter().enumerate() {
            renderer.render(cam, seen_by(sc, ci, t, &lights), &mut rng, &mut frame);
            frame.seq = k as u64;
            frame.timestamp_us = t_us;
            let o = stages[ci].process(&frame, t_us);
            coverage.detected_blobs += o.lights.len();
            coverage.camera_frames += 1;
            fused.extend(fuser.push(o, t_us));
        }
        let this = fused.iter().find(|f| f.estimate.capture_us == t_us);
        let leds_now: Vec<Vector3<f64>> = leds_flu.iter().map(|b| at(&st, b)).collect();
        let per_camera: Vec<Vec<Option<(f64, f64)>>> = track_cams
            .iter()
            .enumerate()
            .map(|(ci, cam)| {
                leds_now
                    .iter()
                    .map(|p| {
                        (!sc.blacked_out(ci, t))
                            .then(|| cam.project_room(&fisheye_mocap::geometry::RoomPoint(*p)))
                            .flatten()
                            .filter(|px| cam.in_image(px))
                            .map(|px| (px.u, px.v))
                    })
                    .collect()
            })
            .collect();
        let visible = Visibility::of(&per_camera);
        coverage.truth_blobs += visible.blobs;
        coverage.add(visible, this.map(|f| f.estimate.kind));
        let q = nalgebra::UnitQuaternion::from_rotation_matrix(&body_to_room(&st));
        let _ = writeln!(
            truth_csv,
            "{t_us},{:.6},{:.6},{:.6},{:.9},{:.9},{:.9},{:.9}",
            st.pos.x, st.pos.y, st.pos.z, q.w, q.i, q.j, q.k
        );
        for f in &fused {
            let _ = writeln!(est_csv, "{}", est_columns.fields(&f.estimate));
        }
        let truth_euler = euler_ned(&ned, &body_to_room(&st));
        let mut row = |series: &str, e: &FrameError, p: &Vector3<f64>| {
            let eu = (e.euler + truth_euler).map(wrap_angle);
            let _ = writeln!(
                csv,
                "{t:.6},{series},{:.6},{:.6},{:.6},{:.4},{:.4},{:.4},{:.4},{:.4},{:.4},{:.3}",
                p.x,
                p.y,
                p.z,
                eu.x.to_degrees(),
                eu.y.to_degrees(),
                eu.z.to_degrees(),
                truth_euler.x.to_degrees(),
                truth_euler.y.to_degrees(),
                truth_euler.z.to_degrees(),
                e.nees
            );
        };
        match this.and_then(|f| f.pose.as_ref()) {
            Some(pose) => {
                let e = frame_error(
                    t,
                    &st,
                    &pose.position.0,
                    &pose.body_to_room,
                    &pose.covariance,
                    &ned,
                );
                row("raw", &e, &pose.position.0);
                raw.push(e);
            }
            None => raw_missing += 1,
        }
        let position_only_fix = this
            .map(|f| f.estimate)
            .filter(|e| e.kind == fisheye_mocap::fusion::FixKind::PositionOnly);
        if let Some(est) = position_only_fix {
            position_only.push((est.position.0 - st.pos, est.covariance));
        }
        match this
            .filter(|_| position_only_fix.is_none())
            .and_then(|f| f.estimate.attitude.map(|a| (f.estimate, a)))
        {
            Some((est, a)) => {
                let mut cov = Matrix6::zeros();
                cov.fixed_view_mut::<3, 3>(0, 0).copy_from(&est.covariance);
                cov.fixed_view_mut::<3, 3>(3, 3).copy_from(&a.covariance);
                let e = frame_error(t, &st, &est.position.0, &a.body_to_room, &cov, &ned);
                row("filtered", &e, &est.position.0);
                filtered.push(e);
            }
            None => filtered_missing += 1,
        }
        if k % 15 == 0 {
            let rms = (raw.iter().map(|e| e.position.norm_squared()).sum::<f64>()
                / raw.len().max(1) as f64)
                .sqrt();
            progress.update(t, "position RMS (raw pose)", rms);
        }
    }
    progress.finish();
    let window_s = sc.evaluation.window_s;
    let series = |name: &str, description: &str, e: &[FrameError], missing: usize| {
        let win: Vec<FrameError> = e.iter().filter(|f| f.t <= window_s).copied().collect();
        PoseSeries {
            name: name.into(),
            description: description.into(),
            window: errors_of(&win),
            flight: errors_of(e),
            missing,
        }
    };
    let summary = BodyRunSummary {
        scenario: sc.name.clone(),
        notes: vec![
            intrinsics_note.to_string(),
            "Open loop: the vehicle follows the reference trajectory exactly; every LED is rendered in every camera; the pipeline is the daemon's (its config from the calibrated lenses and the camera poses from the pattern, P3P + LM).".into(),
        ],
        flight_s: duration,
        frames: n_frames,
        window_s,
        leds: leds_flu.len(),
        calibration: setup.calibrated.report.clone(),
        series: vec![
            series("pose per frame", "each frame's pose: labelled rays, Horn, LM; its 6x6 covariance", &raw, raw_missing),
            series("as sent (filtered)", "the position and attitude filters' estimate the link sends", &filtered, filtered_missing),
        ],
        cold_starts: fuser.body_stats().map_or(0, |b| b.cold),
        cold_from_rays: fuser.body_stats().map_or(0, |b| b.cold_from_rays),
        ambiguous: fuser.body_stats().map_or(0, |b| b.ambiguous),
        ambiguous_tracked: fuser.body_stats().map_or(0, |b| b.ambiguous_tracked),
        position_only: ErrorTable::of(&position_only.iter().map(|x| x.0).collect::<Vec<_>>()),
        position_only_nees: fisheye_mocap::report::metrics::Consistency::of(&position_only)
            .mean_nees,
        coverage,
        wall_s: wall.elapsed().as_secs_f64(),
    };
    write(&opts.out, &summary, &csv)?;
    let w = |name: &str, text: &str| -> anyhow::Result<()> {
        let p = opts.out.join(name);
        std::fs::write(&p, text).with_context(|| format!("{}: cannot write", p.display()))
    };
    w("truth.csv", &truth_csv)?;
    w("estimates.csv", &est_csv)?;
    w("daemon.toml", &toml::to_string(&cfg)?)?;
    Ok(summary)
}

fn write(dir: &Path, s: &BodyRunSummary, csv: &str) -> anyhow::Result<()> {
    let w = |name: &str, text: &str| -> anyhow::Result<()> {
        let p = dir.join(name);
        std::fs::write(&p, text).with_context(|| format!("{}: cannot write", p.display()))
    };
    w("poses.csv", csv)?;
    w("summary.json", &serde_json::to_string_pretty(s)?)?;
    w("summary.md", &markdown(s))
}

/// The summary as Markdown.
pub fn markdown(s: &BodyRunSummary) -> String {
    let mut m = String::new();
    for n in &s.notes {
        let _ = writeln!(m, "> {n}");
    }
    let _ = writeln!(
        m,
        "\n# Scenario `{}`: {} LEDs, {} frames over {:.2} s\n",
        s.scenario, s.leds, s.frames, s.flight_s
    );
    for (label, window) in [
        (format!("first {:.2} s", s.window_s), true),
        ("whole flight".to_string(), false),
    ] {
        let _ = writeln!(m, "## Pose error, {label}\n");
        let _ = writeln!(m, "| series | n | position RMS mm | x / y / z mean mm | roll RMS deg | pitch RMS deg | yaw RMS deg | yaw max abs deg | mean NEES (6 DoF) | no pose |");
        let _ = writeln!(m, "|---|---|---|---|---|---|---|---|---|---|");
        for c in &s.series {
            let e = if window { &c.window } else { &c.flight };
            let mm = |v: f64| v * 1e3;
            let _ = writeln!(
                m,
                "| {} | {} | {:.3} | {:.3} / {:.3} / {:.3} | {:.4} | {:.4} | {:.4} | {:.4} | {:.2} | {} |",
                c.name,
                e.position.n,
                mm(e.position.total.rms),
                mm(e.position.x.mean),
                mm(e.position.y.mean),
                mm(e.position.z.mean),
                e.roll_deg.rms,
                e.pitch_deg.rms,
                e.yaw_deg.rms,
                e.yaw_max_abs_deg,
                e.mean_nees,
                c.missing
            );
        }
        let _ = writeln!(m);
    }
    let _ = writeln!(
        m,
        "Position-only estimates (no pose: the centre of gravity from the rays and the predicted attitude; not in the series above): {}, position RMS {:.3} mm, mean NEES {:.2} (3 ideal).\n",
        s.position_only.n,
        s.position_only.total.rms * 1e3,
        s.position_only_nees
    );
    let c = &s.coverage;
    let _ = writeln!(
        m,
        "Coverage (from the truth; LEDs within {MERGE_PX} px in one camera count as one blob): two cameras see the vehicle in {} frames, an estimate in {:.2} % of them ({:.2} % a pose, {:.2} % position only); the rays would determine a pose (4 or more blobs through 3 or more LEDs) in {} frames, a pose sent in {:.2} % of them. Blobs per camera frame: {:.2} by the truth, {:.2} detected.\n",
        c.seen,
        Coverage::pct(c.seen_pose + c.seen_position_only, c.seen),
        Coverage::pct(c.seen_pose, c.seen),
        Coverage::pct(c.seen_position_only, c.seen),
        c.determined,
        Coverage::pct(c.determined_pose, c.determined),
        c.truth_blobs as f64 / c.camera_frames.max(1) as f64,
        c.detected_blobs as f64 / c.camera_frames.max(1) as f64
    );
    let _ = writeln!(
        m,
        "Cold starts (no prediction): {}, of them {} from three-ray poses (no three LEDs triangulated); {} refused as ambiguous (two poses fit the rays). Tracked frames refused as ambiguous (two labellings fit the rays and the prediction): {}. Wall clock {:.1} s.",
        s.cold_starts, s.cold_from_rays, s.ambiguous, s.ambiguous_tracked, s.wall_s
    );
    m
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn merged_leds_count_as_one_blob_and_dark_cameras_as_none() {
        let p = |u: f64, v: f64| Some((u, v));
        // cam A: LEDs 0 and 1 merged (2 px), 2 apart, 3 off the sensor; cam B: 0, 1 resolved.
        let v = Visibility::of(&[
            vec![p(100.0, 100.0), p(102.0, 100.0), p(110.0, 100.0), None],
            vec![p(50.0, 50.0), p(60.0, 50.0), None, None],
        ]);
        assert_eq!(
            v,
            Visibility {
                cameras: 2,
                blobs: 4,
                leds: 3
            }
        );
        assert!(v.seen() && v.determines_pose());
        // A chain 0-1-2, each 2 px from the next: one blob (single linkage).
        let v = Visibility::of(&[vec![p(0.0, 0.0), p(2.0, 0.0), p(4.0, 0.0)], vec![None; 3]]);
        assert_eq!(
            v,
            Visibility {
                cameras: 1,
                blobs: 1,
                leds: 3
            }
        );
        assert!(!v.seen() && !v.determines_pose());
        // Three blobs of two LEDs: not enough to determine a pose.
        let v = Visibility::of(&[vec![p(0.0, 0.0), p(9.0, 0.0)], vec![p(5.0, 5.0), None]]);
        assert_eq!(v.blobs, 3);
        assert!(v.seen() && !v.determines_pose());
    }
}

//! A measured run: calibrate the camera poses from rendered pattern images, fly the reference
//! trajectory, render every camera's frames, run the library's pipeline on them (tracker,
//! unprojection, triangulation, lever arm) and compare with the truth.
//!
//! This is the open-loop part of the SITL: the vehicle follows the reference exactly. The
//! built-in autopilot and the MAVLink link (issues 4 and 5) will close the loop around it.

use std::fmt::Write as _;
use std::io::Write as _;
use std::path::{Path, PathBuf};
use std::time::Instant;

use anyhow::Context;
use fisheye_mocap::calib::LightPattern;
use fisheye_mocap::camera::{Camera, Lens, LensModel};
use fisheye_mocap::detect::{static_lights, BlobDetector, DetectorParams, Frame};
use fisheye_mocap::fusion::{nearest_point_seed, Observation, Ray};
use fisheye_mocap::geometry::CameraPose;
use fisheye_mocap::pipeline::{CameraStage, FusedEstimate, Fuser};
use nalgebra::Vector3;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use serde::Serialize;

use crate::daemon_config::daemon_config;
use crate::render::{LightInstance, Renderer};
use crate::scenario::Scenario;
use crate::trajectory::frd_to_flu;
use fisheye_mocap::report::metrics::ErrorTable;

/// Options of a run.
#[derive(Debug, Clone)]
pub struct RunOptions {
    /// Fly only this many seconds (default: the whole trajectory).
    pub duration: Option<f64>,
    pub out: PathBuf,
    /// Log progress lines to standard error.
    pub progress: bool,
}

/// Pose errors of one camera for each method.
#[derive(Debug, Clone, Serialize)]
pub struct CameraCalibration {
    pub camera: String,
    /// Seed's P3P averaging: position error (m), orientation error (deg).
    pub seed_p3p_average: (f64, f64),
    /// Seed's second method as specified (pseudo-inverse): orientation error (deg) of its
    /// matrix's nearest rotation, and how far the matrix is from orthogonal (Frobenius).
    pub seed_pseudo_inverse_deg: f64,
    pub seed_pseudo_inverse_orthogonality: f64,
    /// Kabsch with the position known: orientation error (deg).
    pub kabsch_deg: f64,
    /// Ours (P3P + LM over all frames): position error (m), orientation error (deg).
    pub ours: (f64, f64),
    /// Ours: predicted one-sigma position (m, largest axis) and rotation (deg).
    pub ours_sigma: (f64, f64),
    /// RMS angular residual of ours, degrees.
    pub ours_rms_residual_deg: f64,
}

/// One method's position errors.
#[derive(Debug, Clone, Serialize)]
pub struct CaseResult {
    pub name: String,
    pub description: String,
    /// Over the seed's evaluation window.
    pub window: ErrorTable,
    /// Over the whole flight.
    pub flight: ErrorTable,
    /// Frames where the method produced no fix.
    pub missing: usize,
}

/// Everything a run measured.
#[derive(Debug, Clone, Serialize)]
pub struct RunSummary {
    pub scenario: String,
    pub notes: Vec<String>,
    pub flight_s: f64,
    pub frames: usize,
    pub window_s: f64,
    pub calibration: Vec<CameraCalibration>,
    pub cases: Vec<CaseResult>,
    /// Mean NEES of ours (pose from P3P) over the flight: 3 when the covariance is right.
    pub ours_mean_nees: f64,
    /// The same of the filtered estimates (what the link sends).
    pub ours_filtered_mean_nees: f64,
    /// Wall-clock seconds of the run.
    pub wall_s: f64,
}

/// Calibration errors and the three estimated pose sets: seed's P3P averaging, Kabsch with the
/// position known, ours.
#[derive(Debug, Clone)]
pub struct Calibrated {
    pub report: Vec<CameraCalibration>,
    pub seed: Vec<CameraPose>,
    pub kabsch: Vec<CameraPose>,
    pub ours: Vec<CameraPose>,
}

struct CasePoses {
    name: &'static str,
    description: &'static str,
    poses: Vec<CameraPose>,
    seed_style: bool,
}

/// The index of the P3P case (ours) in the case list.
const P3P_CASE: usize = 2;
const FILTERED_NAME: &str = "pose from P3P as sent (filtered)";
const FILTERED_DESCRIPTION: &str =
    "ours as the link sends it: the filter's estimate of the capture time, lever arm applied";

/// One frame's output of a case: the light's position in the room, with its covariance when
/// the method gives one.
struct CaseOutput {
    light: Vector3<f64>,
    covariance: Option<nalgebra::Matrix3<f64>>,
    cameras: usize,
    rms_residual: f64,
}

/// One case's pipeline: the shipped stages built from the daemon config its poses give.
struct CasePipeline {
    stages: Vec<CameraStage>,
    /// `None` for the seed's method, which triangulates the rays itself.
    fuser: Option<Fuser>,
    /// This frame time's observations and estimates.
    observations: Vec<Observation>,
    fused: Vec<FusedEstimate>,
}

impl CasePipeline {
    fn new(
        sc: &Scenario,
        lenses: &[Lens],
        setup: &Setup,
        case: &CasePoses,
    ) -> anyhow::Result<Self> {
        let cfg = daemon_config(sc, lenses, &case.poses, &setup.statics, 14550);
        let pipeline = cfg
            .pipeline_setup()
            .with_context(|| format!("the daemon config of case {:?}", case.name))?;
        Ok(Self {
            stages: CameraStage::all(&pipeline),
            fuser: (!case.seed_style).then(|| Fuser::new(&pipeline)),
            observations: Vec::new(),
            fused: Vec::new(),
        })
    }

    fn start_frame(&mut self) {
        self.observations.clear();
        self.fused.clear();
    }

    fn process(&mut self, camera: usize, frame: &Frame, t_us: u64) {
        let Some(stage) = self.stages.get_mut(camera) else {
            return;
        };
        let o = stage.process(frame, t_us);
        self.observations.push(o);
        if let Some(f) = self.fuser.as_mut() {
            self.fused.extend(f.push(o, t_us));
        }
    }

    /// The frame's raw fix: the seed's nearest point of the rays, or the Fuser's triangulation.
    fn frame_fix(&self, t_us: u64) -> Option<CaseOutput> {
        if self.fuser.is_none() {
            let rays: Vec<Ray> = self.observations.iter().filter_map(|o| o.ray).collect();
            return nearest_point_seed(&rays).ok().map(|p| CaseOutput {
                light: p.0,
                covariance: None,
                cameras: rays.len(),
                rms_residual: 0.0,
            });
        }
        let f = self.fused.iter().find(|f| f.estimate.capture_us == t_us)?;
        let fix = f.fix.as_ref()?;
        Some(CaseOutput {
            light: fix.position.0,
            covariance: Some(fix.covariance),
            cameras: f.cameras.len(),
            rms_residual: fix.rms_residual(),
        })
    }

    /// The frame's filtered estimate (what the link sends, before the lever arm).
    fn frame_estimate(&self, t_us: u64) -> Option<CaseOutput> {
        let f = self.fused.iter().find(|f| f.estimate.capture_us == t_us)?;
        Some(CaseOutput {
            light: f.estimate.position.0,
            covariance: Some(f.estimate.covariance),
            cameras: f.cameras.len(),
            rms_residual: f.fix.as_ref().map_or(f64::NAN, |x| x.rms_residual()),
        })
    }
}

/// The pipeline's lens of camera `i` at a square resolution: the calibrated (or, when asked,
/// true) lens given at the camera's `lens_resolution`, scaled.
pub fn pipeline_lens(sc: &Scenario, lenses: &[Lens], i: usize, side: u32) -> Lens {
    let s = f64::from(side) / f64::from(sc.cameras[i].lens_resolution);
    lenses[i].scaled(s, s)
}

/// The true lenses at their `lens_resolution` (for `--true-intrinsics`).
pub fn true_lenses(sc: &Scenario) -> Vec<Lens> {
    sc.cameras.iter().map(|c| c.lens.clone()).collect()
}

pub fn calibrate(
    sc: &Scenario,
    renderer: &mut Renderer,
    rng: &mut ChaCha8Rng,
    lenses: &[Lens],
) -> anyhow::Result<Calibrated> {
    use fisheye_mocap::calib::extrinsics;
    let pattern = LightPattern::from_lights_m(&sc.pattern.lights_m).context("pattern.lights_m")?;
    let lights = pattern_lights(sc);
    let mut det = extrinsics::pattern_detector();
    let (mut out, mut seed_poses, mut kabsch_poses, mut ours_poses) =
        (vec![], vec![], vec![], vec![]);
    let mut frame = Frame::new();
    for (ci, spec) in sc.cameras.iter().enumerate() {
        let cam = spec.camera_at(spec.pattern_resolution);
        let lens = pipeline_lens(sc, lenses, ci, spec.pattern_resolution);
        let truth = cam.pose;
        let sigma = sc.evaluation.centroid_sigma_px / lens.intrinsics().fx;
        let mut obs = Vec::new();
        for k in 0..sc.pattern.frames {
            renderer.render(&cam, &lights, rng, &mut frame);
            obs.push(extrinsics::observe(
                &format!("camera {} pattern frame {k}", spec.name),
                &frame,
                &lens,
                &pattern,
                &mut det,
            )?);
        }
        // The measured centre stands in for the truth here (the seed's second method).
        let (r, ours) = extrinsics::solve(&obs, &pattern, Some(truth.centre), sigma)?;
        let kp = r
            .known_position
            .as_ref()
            .ok_or_else(|| anyhow::anyhow!("known-position result missing"))?;
        let seed = r.seed_p3p_average;
        let deg = |p: &CameraPose| p.difference(&truth).1.to_degrees();
        out.push(CameraCalibration {
            camera: spec.name.clone(),
            seed_p3p_average: (seed.difference(&truth).0, deg(&seed)),
            seed_pseudo_inverse_deg: deg(&kp.seed_pseudo_inverse),
            seed_pseudo_inverse_orthogonality: kp.seed_orthogonality_error,
            kabsch_deg: deg(&kp.kabsch),
            ours: (ours.pose.difference(&truth).0, deg(&ours.pose)),
            ours_sigma: (
                ours.position_sigma().max(),
                ours.rotation_sigma().to_degrees(),
            ),
            ours_rms_residual_deg: ours.rms.to_degrees(),
        });
        seed_poses.push(seed);
        kabsch_poses.push(kp.kabsch);
        ours_poses.push(ours.pose);
    }
    Ok(Calibrated {
        report: out,
        seed: seed_poses,
        kabsch: kabsch_poses,
        ours: ours_poses,
    })
}

/// The pattern's five lights, lit.
pub fn pattern_lights(sc: &Scenario) -> Vec<LightInstance> {
    sc.pattern_points()
        .iter()
        .map(|p| LightInstance::still(p.0, sc.pattern.radius_m, sc.pattern.flux_e_at_1m))
        .collect()
}

/// The fixed lights of the flight: the pattern when it stays lit, and the scenario's extra
/// static lights.
pub fn flight_pattern_lights(sc: &Scenario) -> Vec<LightInstance> {
    let mut v: Vec<LightInstance> = if sc.pattern.lit_during_flight {
        pattern_lights(sc)
    } else {
        Vec::new()
    };
    v.extend(
        sc.disturbances
            .static_lights
            .iter()
            .map(|l| LightInstance::still(Vector3::from(l.position_m), l.radius_m, l.flux_e_at_1m)),
    );
    v
}

/// Every light of one exposure: the fixed ones, the drone's, and the drone's reflection in
/// the floor when the scenario has one.
pub fn scene_lights(
    sc: &Scenario,
    fixed: &[LightInstance],
    drone_start: Vector3<f64>,
    drone_end: Vector3<f64>,
) -> Vec<LightInstance> {
    let mut v = fixed.to_vec();
    let drone = LightInstance {
        start: drone_start,
        end: drone_end,
        radius: sc.vehicle.light_radius_m,
        flux_e_at_1m: sc.vehicle.light_flux_e_at_1m,
    };
    let r = sc.disturbances.floor_reflectance;
    if r > 0.0 {
        let mirror = |p: Vector3<f64>| Vector3::new(p.x, p.y, -p.z);
        v.push(LightInstance {
            start: mirror(drone.start),
            end: mirror(drone.end),
            radius: drone.radius,
            flux_e_at_1m: drone.flux_e_at_1m * r,
        });
    }
    v.push(drone);
    v
}

/// What camera `i` sees of `lights` at `t`: all of them, or nothing while it is blacked out.
pub fn seen_by<'a>(
    sc: &Scenario,
    i: usize,
    t: f64,
    lights: &'a [LightInstance],
) -> &'a [LightInstance] {
    if sc.blacked_out(i, t) {
        &[]
    } else {
        lights
    }
}

/// Static lights learned per camera from three frames with the drone's light off.
pub fn learn_static_lights(
    cams: &[Camera],
    lights: &[LightInstance],
    renderer: &mut Renderer,
    rng: &mut ChaCha8Rng,
) -> Vec<Vec<fisheye_mocap::detect::StaticLight>> {
    let mut frame = Frame::new();
    cams.iter()
        .map(|cam| {
            let mut frames = Vec::new();
            for k in 0..3u64 {
                renderer.render(cam, lights, rng, &mut frame);
                frame.timestamp_us = k;
                frames.push(frame.clone());
            }
            let mut det = BlobDetector::new(DetectorParams::default());
            static_lights::learn(&frames, &mut det, None, 2.0)
        })
        .collect()
}

/// What a run does once before it flies, as a user would, and what the open-loop pass, the
/// closed loop and `record` then share: the camera poses from rendered pattern images, and
/// each camera's static lights learned from frames with the drone's light off.
#[derive(Debug, Clone)]
pub struct Setup {
    pub calibrated: Calibrated,
    pub statics: Vec<Vec<fisheye_mocap::detect::StaticLight>>,
}

/// Calibrates the camera poses and learns the static lights (deterministic for the scenario's
/// seed).
pub fn prepare(sc: &Scenario, lenses: &[Lens]) -> anyhow::Result<Setup> {
    let mut rng = ChaCha8Rng::seed_from_u64(sc.seed ^ 0x005e_700b);
    let mut renderer = Renderer::new(sc.sensor, &mut rng);
    let calibrated = calibrate(sc, &mut renderer, &mut rng, lenses)?;
    let track_cams: Vec<Camera> = sc.tracking_cameras();
    let statics = learn_static_lights(
        &track_cams,
        &flight_pattern_lights(sc),
        &mut renderer,
        &mut rng,
    );
    Ok(Setup {
        calibrated,
        statics,
    })
}

/// Runs the scenario and writes the run directory.
pub fn run(
    sc: &Scenario,
    opts: &RunOptions,
    lenses: &[Lens],
    setup: &Setup,
    intrinsics_note: &str,
) -> anyhow::Result<RunSummary> {
    let wall = Instant::now();
    let mut rng = ChaCha8Rng::seed_from_u64(sc.seed);
    let mut renderer = Renderer::new(sc.sensor, &mut rng);
    std::fs::create_dir_all(&opts.out)
        .with_context(|| format!("{}: cannot create", opts.out.display()))?;

    let Calibrated {
        report: calibration,
        seed: seed_poses,
        kabsch: kabsch_poses,
        ours: ours_poses,
    } = setup.calibrated.clone();
    let truth_poses: Vec<CameraPose> = sc.cameras.iter().map(|c| c.pose()).collect();
    let cases = [
        CasePoses {
            name: "pose known",
            description: "true camera poses (the seed's Table 6 case)",
            poses: truth_poses,
            seed_style: false,
        },
        CasePoses {
            name: "rotation estimated (position known)",
            description: "Kabsch/Wahba rotation from the pattern, measured centre (Table 7 case)",
            poses: kabsch_poses,
            seed_style: false,
        },
        CasePoses {
            name: "pose from P3P",
            description: "ours: P3P + Levenberg-Marquardt on the pattern (Table 8 case)",
            poses: ours_poses,
            seed_style: false,
        },
        CasePoses {
            name: "seed method reproduced",
            description: "seed's P3P averaging, unweighted nearest point, no lever-arm correction",
            poses: seed_poses,
            seed_style: true,
        },
    ];

    // Each case runs the shipped pipeline (one `CameraStage` per camera: tracker, ray through
    // the calibrated lens with its sigma; one `Fuser`: grouping, triangulation with the
    // outlier ray rejected, filter) built from the daemon config its poses give, the config
    // the closed loop and the fault suite run the daemon on. The seed case takes the same
    // stages' rays to its own unweighted nearest point, as the seed method does.
    let mut pipes: Vec<CasePipeline> = cases
        .iter()
        .map(|case| CasePipeline::new(sc, lenses, setup, case))
        .collect::<anyhow::Result<_>>()?;
    let track_cams: Vec<Camera> = sc.tracking_cameras();
    let rate = sc.cameras[0].rate_hz;
    let exposure = sc.cameras[0].exposure_ms * 1e-3;
    let duration = opts
        .duration
        .unwrap_or_else(|| sc.trajectory.duration())
        .min(sc.trajectory.duration());
    let n_frames = (duration * rate).floor() as usize;

    let pattern_lights = flight_pattern_lights(sc);
    let mut frame = Frame::new();

    let offset_flu = frd_to_flu(&Vector3::from(sc.vehicle.light_offset_frd_m));
    // One table per case, and the P3P case's filtered estimates (what the link sends).
    let n_tables = cases.len() + 1;
    let mut errors: Vec<Vec<(f64, Vector3<f64>)>> = vec![Vec::new(); n_tables];
    let mut missing = vec![0usize; n_tables];
    let mut nees = [(0.0, 0usize); 2];
    let mut truth_csv =
        String::from("t_s,x_m,y_m,z_m,light_x_m,light_y_m,light_z_m,roll_deg,pitch_deg,yaw_deg\n");
    let mut est_csv = String::from(
        "t_s,method,x_m,y_m,z_m,sigma_x_m,sigma_y_m,sigma_z_m,cameras,rms_residual_deg\n",
    );
    let mut progress = crate::progress::Progress::new("open loop", duration, opts.progress);
    for k in 0..n_frames {
        let t = k as f64 / rate;
        let t_us = (t * 1e6).round() as u64;
        let st = sc.trajectory.state(t);
        let s0 = sc.trajectory.state(t - exposure / 2.0);
        let s1 = sc.trajectory.state(t + exposure / 2.0);
        let light_at = |s: &crate::trajectory::State| s.pos + s.att * offset_flu;
        let (roll, pitch, yaw) = st.att.euler_angles();
        let lp = light_at(&st);
        let _ = writeln!(
            truth_csv,
            "{t:.6},{:.6},{:.6},{:.6},{:.6},{:.6},{:.6},{:.4},{:.4},{:.4}",
            st.pos.x,
            st.pos.y,
            st.pos.z,
            lp.x,
            lp.y,
            lp.z,
            roll.to_degrees(),
            pitch.to_degrees(),
            yaw.to_degrees()
        );
        let lights = scene_lights(sc, &pattern_lights, light_at(&s0), light_at(&s1));
        for p in pipes.iter_mut() {
            p.start_frame();
        }
        for (ci, cam) in track_cams.iter().enumerate() {
            renderer.render(cam, seen_by(sc, ci, t, &lights), &mut rng, &mut frame);
            frame.seq = k as u64;
            frame.timestamp_us = t_us;
            for p in pipes.iter_mut() {
                p.process(ci, &frame, t_us);
            }
        }
        // Lever arm: the light is offset from the centre of gravity; the true attitude stands
        // in for the autopilot's ATTITUDE message, so that every case sees the same flight.
        let lever = st.att * offset_flu;
        for (ci, p) in pipes.iter().enumerate() {
            let mut outputs = vec![(ci, p.frame_fix(t_us))];
            if ci == P3P_CASE {
                outputs.push((cases.len(), p.frame_estimate(t_us)));
            }
            for (table, out) in outputs {
                let Some(out) = out else {
                    missing[table] += 1;
                    continue;
                };
                // The seed method applies no lever arm.
                let pos = if cases.get(table).is_some_and(|c| c.seed_style) {
                    out.light
                } else {
                    out.light - lever
                };
                let e = pos - st.pos;
                errors[table].push((t, e));
                let sig = out
                    .covariance
                    .map(|c| c.diagonal().map(f64::sqrt))
                    .unwrap_or_else(|| Vector3::repeat(f64::NAN));
                let nees_slot = match table {
                    P3P_CASE => Some(0),
                    t if t == cases.len() => Some(1),
                    _ => None,
                };
                if let (Some(slot), Some(inv)) =
                    (nees_slot, out.covariance.and_then(|c| c.try_inverse()))
                {
                    nees[slot].0 += e.dot(&(inv * e));
                    nees[slot].1 += 1;
                }
                let name = if table == cases.len() {
                    FILTERED_NAME
                } else {
                    cases[table].name
                };
                let _ = writeln!(
                    est_csv,
                    "{t:.6},{name},{:.6},{:.6},{:.6},{:.6},{:.6},{:.6},{},{:.6}",
                    pos.x,
                    pos.y,
                    pos.z,
                    sig.x,
                    sig.y,
                    sig.z,
                    out.cameras,
                    out.rms_residual.to_degrees()
                );
            }
        }
        if k % 15 == 0 {
            let e = &errors[P3P_CASE];
            let rms = e.iter().map(|(_, e)| e.norm_squared()).sum::<f64>() / e.len().max(1) as f64;
            progress.update(t, "RMS (pose from P3P)", rms.sqrt());
        }
    }
    progress.finish();
    let window_s = sc.evaluation.window_s;
    let names = cases
        .iter()
        .map(|c| (c.name, c.description))
        .chain([(FILTERED_NAME, FILTERED_DESCRIPTION)]);
    let case_results: Vec<CaseResult> = names
        .zip(&errors)
        .zip(&missing)
        .map(|(((name, description), e), m)| {
            let win: Vec<Vector3<f64>> = e
                .iter()
                .filter(|(t, _)| *t <= window_s)
                .map(|(_, v)| *v)
                .collect();
            let all: Vec<Vector3<f64>> = e.iter().map(|(_, v)| *v).collect();
            CaseResult {
                name: name.into(),
                description: description.into(),
                window: ErrorTable::of(&win),
                flight: ErrorTable::of(&all),
                missing: *m,
            }
        })
        .collect();
    let mean = |(sum, n): (f64, usize)| if n > 0 { sum / n as f64 } else { f64::NAN };
    let summary = RunSummary {
        scenario: sc.name.clone(),
        notes: vec![
            intrinsics_note.to_string(),
            "These tables are from the open-loop pass: the vehicle follows the reference trajectory exactly and the lever arm uses the true attitude, so that the four pose cases see the same flight. The closed loop (built-in autopilot flying on the daemon's MAVLink) is reported separately.".into(),
        ],
        flight_s: duration,
        frames: n_frames,
        window_s,
        calibration,
        cases: case_results,
        ours_mean_nees: mean(nees[0]),
        ours_filtered_mean_nees: mean(nees[1]),
        wall_s: wall.elapsed().as_secs_f64(),
    };
    write_outputs(&opts.out, &summary, &truth_csv, &est_csv)?;
    Ok(summary)
}

fn write_outputs(dir: &Path, s: &RunSummary, truth: &str, est: &str) -> anyhow::Result<()> {
    let w = |name: &str, text: &str| -> anyhow::Result<()> {
        let p = dir.join(name);
        let mut f =
            std::fs::File::create(&p).with_context(|| format!("{}: cannot create", p.display()))?;
        f.write_all(text.as_bytes())
            .with_context(|| format!("{}: cannot write", p.display()))
    };
    w("truth.csv", truth)?;
    w("estimates.csv", est)?;
    w("summary.json", &serde_json::to_string_pretty(s)?)?;
    w("summary.md", &markdown(s))?;
    Ok(())
}

/// The summary as Markdown: calibration (Tables 2 to 5 form) and errors (Tables 6 to 8 form).
pub fn markdown(s: &RunSummary) -> String {
    let mut m = String::new();
    for n in &s.notes {
        let _ = writeln!(m, "> {n}");
    }
    let _ = writeln!(
        m,
        "\n# Scenario `{}`: {} frames over {:.2} s\n",
        s.scenario, s.frames, s.flight_s
    );
    let _ = writeln!(m, "## Camera pose from the pattern (error against truth)\n");
    let _ = writeln!(m, "| camera | seed P3P average: position mm, angle deg | seed pseudo-inverse: angle deg (orthogonality error) | Kabsch, position known: angle deg | ours P3P+LM: position mm, angle deg | ours predicted 1-sigma: mm, deg |");
    let _ = writeln!(m, "|---|---|---|---|---|---|");
    for c in &s.calibration {
        let _ = writeln!(
            m,
            "| {} | {:.2}, {:.4} | {:.4} ({:.1e}) | {:.4} | {:.2}, {:.4} | {:.2}, {:.4} |",
            c.camera,
            c.seed_p3p_average.0 * 1e3,
            c.seed_p3p_average.1,
            c.seed_pseudo_inverse_deg,
            c.seed_pseudo_inverse_orthogonality,
            c.kabsch_deg,
            c.ours.0 * 1e3,
            c.ours.1,
            c.ours_sigma.0 * 1e3,
            c.ours_sigma.1
        );
    }
    let _ = writeln!(m, "\nSeed paper, for comparison: camera position errors 15.2 mm and 7.1 mm, orientation errors up to 0.1 deg.\n");
    for (label, pick) in [
        ("first {w} s (the seed's window)", true),
        ("whole flight", false),
    ] {
        let _ = writeln!(
            m,
            "## Drone position error, {}\n",
            label.replace("{w}", &format!("{:.2}", s.window_s))
        );
        let _ = writeln!(m, "| method | n | x mean / RMS / std mm | y mean / RMS / std mm | z mean / RMS / std mm | total mean / RMS / var mm^2 / std mm | no fix |");
        let _ = writeln!(m, "|---|---|---|---|---|---|---|");
        for c in &s.cases {
            let t = if pick { &c.window } else { &c.flight };
            let mm = |v: f64| v * 1e3;
            let _ = writeln!(
                m,
                "| {} | {} | {:.2} / {:.2} / {:.2} | {:.2} / {:.2} / {:.2} | {:.2} / {:.2} / {:.2} | {:.2} / {:.2} / {:.3} / {:.2} | {} |",
                c.name,
                t.n,
                mm(t.x.mean), mm(t.x.rms), mm(t.x.std),
                mm(t.y.mean), mm(t.y.rms), mm(t.y.std),
                mm(t.z.mean), mm(t.z.rms), mm(t.z.std),
                mm(t.total.mean), mm(t.total.rms), t.total.var * 1e6, mm(t.total.std),
                c.missing
            );
        }
        let _ = writeln!(m, "\nSeed paper, for comparison (pose from P3P): total RMS 42.3 mm, about 4 cm mean, mostly a vertical bias from the light sitting above the centre of gravity.\n");
    }
    let _ = writeln!(m, "Mean NEES of ours (pose from P3P) over the flight: {:.2} per frame's fix, {:.2} filtered (3 when the reported covariance is right; camera pose errors are not in it).\n", s.ours_mean_nees, s.ours_filtered_mean_nees);
    let _ = writeln!(m, "Wall-clock time: {:.1} s.", s.wall_s);
    m
}

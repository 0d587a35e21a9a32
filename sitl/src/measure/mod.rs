//! A measured run: calibrate the camera poses from rendered pattern images (`setup.rs`), fly the
//! reference trajectory, render every camera's frames, run the shipped pipeline on them for
//! each pose case (`case.rs`: `CameraStage`, `Fuser`, then the lever arm) and compare with the
//! truth (`markdown.rs` writes the tables).
//!
//! This is the open-loop part of the SITL: the vehicle follows the reference exactly. The
//! closed loop (`closed_loop.rs`, the built-in autopilot on the daemon's MAVLink) is separate.

pub mod body;
mod case;
pub mod fleet;
mod markdown;
mod setup;

use case::{CasePipeline, CasePoses, FILTERED_DESCRIPTION, FILTERED_NAME, P3P_CASE};
pub use markdown::markdown;
pub use setup::{
    calibrate, flight_pattern_lights, learn_static_lights, pattern_lights, pipeline_lens, prepare,
    scene_lights, scene_lights_of, seen_by, true_lenses, Calibrated, CameraCalibration, Setup,
};

use std::fmt::Write as _;
use std::io::Write as _;
use std::path::{Path, PathBuf};
use std::time::Instant;

use anyhow::Context;
use fisheye_mocap::camera::{Camera, Lens};
use fisheye_mocap::detect::Frame;
use fisheye_mocap::geometry::CameraPose;
use nalgebra::Vector3;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use serde::Serialize;

use crate::render::Renderer;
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
    let duration = sc.trajectory.flown(opts.duration);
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

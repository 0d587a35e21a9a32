//! `fisheye-mocap-sitl run`: the main job: calibrate, fly the scenario open loop and closed
//! loop on the built-in autopilot, write the tables and the report.

use std::path::PathBuf;
use std::process::ExitCode;

use anyhow::Context;

use super::lenses_for;
use fisheye_mocap_sitl::closed_loop::{self, ClosedLoopOptions, HeadingSource};
use fisheye_mocap_sitl::measure::{self, RunOptions};
use fisheye_mocap_sitl::scenario::Scenario;

#[derive(clap::Args)]
pub struct RunArgs {
    /// Scenario file, e.g. sitl/scenarios/paper.toml.
    scenario: PathBuf,
    /// Output directory (default: a new folder under runs/).
    #[arg(long)]
    out: Option<PathBuf>,
    /// Fly only the first this many seconds.
    #[arg(long)]
    duration: Option<f64>,
    /// No progress lines.
    #[arg(long)]
    quiet: bool,
    /// Only the open-loop measurement (the seed's tables), no closed loop.
    #[arg(long)]
    open_loop_only: bool,
    /// Give the pipeline the true lens parameters instead of calibrating them from rendered
    /// chessboards (faster; the report says so).
    #[arg(long)]
    true_intrinsics: bool,
    /// Serve the daemon's live view on this loopback address (e.g. 127.0.0.1:8080) during the
    /// closed loop. Lockstep runs faster than real time, so the view moves fast.
    #[arg(long)]
    ui: Option<String>,
    /// Serve VRPN from the closed loop's daemon on this loopback address (e.g.
    /// 127.0.0.1:3883), a tracker per vehicle: Crazyswarm2, ROS 2 or a script watch the
    /// simulated flight as they would a real one (at lockstep's pace).
    #[arg(long)]
    vrpn: Option<String>,
    /// Run each camera of the closed loop in a `fisheye-mocap camera-node` process of its own
    /// (the binary beside this one), publishing its detections over Zenoh on loopback to the
    /// daemon, the fusion node (issue 16).
    #[arg(long)]
    distributed: bool,
}

pub fn run(args: RunArgs) -> anyhow::Result<ExitCode> {
    let RunArgs {
        scenario,
        out,
        duration,
        quiet,
        open_loop_only,
        true_intrinsics,
        ui,
        vrpn,
        distributed,
    } = args;
    if let Some(d) = duration {
        anyhow::ensure!(
            d.is_finite() && d > 0.0,
            "--duration must be a positive number of seconds, got {d}"
        );
    }
    if let Some(a) = &vrpn {
        // Checked before anything flies: the harness serves VRPN on loopback only.
        let ok = fisheye_mocap::vrpn::VrpnSettings {
            listen: a.clone(),
            allow_remote: false,
        }
        .address()
        .is_ok();
        anyhow::ensure!(
            ok,
            "--vrpn {a}: give a loopback address and port (e.g. 127.0.0.1:3883); the harness serves VRPN on loopback only"
        );
    }
    let sc = Scenario::load(&scenario)?;
    let out = out.unwrap_or_else(|| {
        let stamp = std::time::SystemTime::now()
            .duration_since(std::time::UNIX_EPOCH)
            .map(|d| d.as_secs())
            .unwrap_or(0);
        PathBuf::from("runs").join(format!("{}-{stamp}", sc.name))
    });
    let (lenses, note, checks) = lenses_for(&sc, true_intrinsics)?;
    if !quiet {
        eprintln!("{note}");
    }
    let setup = measure::prepare(&sc, &lenses)
        .with_context(|| format!("scenario {}: calibration", scenario.display()))?;
    let opts = RunOptions {
        duration,
        out: out.clone(),
        progress: !quiet,
    };
    // The built-in autopilot in closed loop, its run written to `dir`.
    let fly = |heading: HeadingSource, dir: PathBuf| {
        closed_loop::run(
            &sc,
            &ClosedLoopOptions {
                heading,
                duration,
                out: dir,
                progress: !quiet,
                faults: Default::default(),
                ui: ui.clone(),
                vrpn: vrpn.clone(),
                distributed: distributed.then(fisheye_mocap_sitl::faults::binary::default_daemon),
            },
            &lenses,
            &setup,
        )
        .with_context(|| format!("scenario {}: closed loop", scenario.display()))
    };
    let write_summary = |json: serde_json::Value, md: &str| -> anyhow::Result<()> {
        std::fs::write(
            out.join("summary.json"),
            serde_json::to_string_pretty(&json)?,
        )
        .with_context(|| format!("{}: cannot write summary.json", out.display()))?;
        std::fs::write(out.join("summary.md"), md)
            .with_context(|| format!("{}: cannot write summary.md", out.display()))
    };
    if !sc.more_vehicles.is_empty() {
        // Several single-light vehicles: the fleet's open-loop measurement.
        let summary = measure::fleet::run(&sc, &opts, &lenses, &setup, &note)
            .with_context(|| format!("scenario {}", scenario.display()))?;
        let mut md = measure::fleet::markdown(&summary);
        if !open_loop_only {
            // Every vehicle on its own built-in autopilot, together.
            let cl = fisheye_mocap_sitl::closed_loop_fleet::run(
                &sc,
                duration,
                &out.join("closed-loop"),
                !quiet,
                &lenses,
                &setup,
                vrpn.as_deref(),
            )
            .with_context(|| format!("scenario {}: closed loop", scenario.display()))?;
            md.push_str(&fisheye_mocap_sitl::closed_loop_fleet::markdown(&cl));
            write_summary(
                serde_json::json!({ "open_loop": summary, "closed_loop": cl }),
                &md,
            )?;
        }
        print!("{md}");
        println!("\nRun written to {}", out.display());
        return Ok(ExitCode::SUCCESS);
    }
    if sc.vehicle.lights_frd_m.is_some() {
        // A constellation: the 6-DoF open-loop measurement.
        let summary = measure::body::run(&sc, &opts, &lenses, &setup, &note)
            .with_context(|| format!("scenario {}", scenario.display()))?;
        let mut md = measure::body::markdown(&summary);
        if !open_loop_only {
            // The built-in autopilot twice: with a compass, and on our yaw alone.
            let mut closed = Vec::new();
            for (heading, dir) in [
                (HeadingSource::Compass, "closed-loop-compass"),
                (HeadingSource::Vision, "closed-loop-our-yaw"),
            ] {
                let cl = fly(heading, out.join(dir))?;
                md.push('\n');
                md.push_str(&closed_loop::markdown(&cl));
                closed.push(cl);
            }
            write_summary(
                serde_json::json!({ "open_loop": summary, "closed_loop": closed }),
                &md,
            )?;
        }
        // The report of the open loop: position and attitude tables and figures.
        let report_dir = out.join("report");
        let input = fisheye_mocap::report::from_run_dir(&out).map_err(anyhow::Error::msg)?;
        fisheye_mocap::report::build(&input, &report_dir).map_err(anyhow::Error::msg)?;
        print!("{md}");
        println!(
            "\nRun written to {}; report: {}",
            out.display(),
            report_dir.join("index.html").display()
        );
        return Ok(ExitCode::SUCCESS);
    }
    let summary = measure::run(&sc, &opts, &lenses, &setup, &note)
        .with_context(|| format!("scenario {}", scenario.display()))?;
    let mut md = measure::markdown(&summary);
    if !checks.is_empty() {
        md.push_str("\n## Intrinsics from rendered chessboards (against the true lens)\n\n| camera | px | boards used | RMS px | focal error | principal point error px | worst ray error deg |\n|---|---|---|---|---|---|---|\n");
        for c in &checks {
            md.push_str(&format!(
                "| {} | {} | {} | {:.3} | {:.4}% | {:.3} | {:.4} |\n",
                c.camera,
                c.resolution,
                c.views - c.images_dropped,
                c.rms_px,
                c.focal_error_rel * 100.0,
                c.principal_point_error_px,
                c.max_ray_error_deg
            ));
        }
    }
    if !open_loop_only {
        let cl = fly(HeadingSource::Compass, out.clone())?;
        md.push('\n');
        md.push_str(&closed_loop::markdown(&cl));
        write_summary(
            serde_json::json!({ "open_loop": summary, "closed_loop": cl, "intrinsics": checks }),
            &md,
        )?;
    }
    // The report of the run (issue 6's format): index.html with figures.
    let report_dir = out.join("report");
    let input = fisheye_mocap::report::from_run_dir(&out).map_err(anyhow::Error::msg)?;
    fisheye_mocap::report::build(&input, &report_dir).map_err(anyhow::Error::msg)?;
    print!("{md}");
    println!(
        "\nRun written to {}; report: {}",
        out.display(),
        report_dir.join("index.html").display()
    );
    Ok(ExitCode::SUCCESS)
}

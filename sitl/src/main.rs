//! The `fisheye-mocap-sitl` harness.

use std::path::PathBuf;
use std::process::ExitCode;

use anyhow::Context;
use clap::{Parser, Subcommand};
use fisheye_mocap_sitl::measure::{self, RunOptions};
use fisheye_mocap_sitl::scenario::Scenario;

#[derive(Parser)]
#[command(
    name = "fisheye-mocap-sitl",
    version,
    about = "SITL harness for fisheye-mocap"
)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// Write the offline dataset (frames, index.csv, truth.csv, daemon.toml) that
    /// `fisheye-mocap replay` reads.
    Record {
        scenario: PathBuf,
        #[arg(long)]
        out: PathBuf,
        /// Record only the first this many seconds.
        #[arg(long)]
        duration: Option<f64>,
    },
    /// Calibrate the cameras from rendered pattern images, fly the scenario's trajectory,
    /// render every frame, run the pipeline and report its accuracy against the truth.
    Run {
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
    },
}

fn main() -> ExitCode {
    match real_main() {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("error: {e:#}");
            ExitCode::from(2)
        }
    }
}

fn real_main() -> anyhow::Result<()> {
    match Cli::parse().command {
        Command::Record {
            scenario,
            out,
            duration,
        } => {
            if let Some(d) = duration {
                anyhow::ensure!(
                    d.is_finite() && d > 0.0,
                    "--duration must be a positive number of seconds, got {d}"
                );
            }
            let sc = Scenario::load(&scenario)?;
            let r = fisheye_mocap_sitl::record::record(&sc, &out, duration)?;
            println!("{} frames written to {}", r.frames, r.dir.display());
            Ok(())
        }
        Command::Run {
            scenario,
            out,
            duration,
            quiet,
            open_loop_only,
        } => {
            if let Some(d) = duration {
                anyhow::ensure!(
                    d.is_finite() && d > 0.0,
                    "--duration must be a positive number of seconds, got {d}"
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
            let summary = measure::run(
                &sc,
                &RunOptions {
                    duration,
                    out: out.clone(),
                    progress: !quiet,
                },
            )
            .with_context(|| format!("scenario {}", scenario.display()))?;
            let mut md = measure::markdown(&summary);
            if !open_loop_only {
                let cl = fisheye_mocap_sitl::closed_loop::run(
                    &sc,
                    &fisheye_mocap_sitl::closed_loop::ClosedLoopOptions {
                        duration,
                        out: out.clone(),
                        progress: !quiet,
                    },
                )
                .with_context(|| format!("scenario {}: closed loop", scenario.display()))?;
                md.push('\n');
                md.push_str(&fisheye_mocap_sitl::closed_loop::markdown(&cl));
                let json = serde_json::json!({ "open_loop": summary, "closed_loop": cl });
                std::fs::write(
                    out.join("summary.json"),
                    serde_json::to_string_pretty(&json)?,
                )
                .with_context(|| format!("{}: cannot write summary.json", out.display()))?;
                std::fs::write(out.join("summary.md"), &md)
                    .with_context(|| format!("{}: cannot write summary.md", out.display()))?;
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
            Ok(())
        }
    }
}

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
        Command::Run {
            scenario,
            out,
            duration,
            quiet,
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
            print!("{}", measure::markdown(&summary));
            println!("\nRun written to {}", out.display());
            Ok(())
        }
    }
}

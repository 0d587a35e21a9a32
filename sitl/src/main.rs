//! The `fisheye-mocap-sitl` harness.

use std::path::PathBuf;
use std::process::ExitCode;

use anyhow::Context;
use clap::{Parser, Subcommand};
use fisheye_mocap_sitl::measure;
use fisheye_mocap_sitl::scenario::Scenario;

mod cli;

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
    /// Write rendered images of the 5-light pattern seen by one camera, and pattern.toml, for
    /// `fisheye-mocap calibrate extrinsics`.
    Pattern {
        scenario: PathBuf,
        #[arg(long, default_value_t = 0)]
        camera: usize,
        /// Image side, pixels (default: the camera's pattern_resolution).
        #[arg(long)]
        resolution: Option<u32>,
        #[arg(long, default_value_t = 3)]
        count: usize,
        #[arg(long)]
        out: PathBuf,
    },
    /// Write rendered chessboard images of one camera (9x6 inner corners, 60 mm squares) for
    /// `fisheye-mocap calibrate intrinsics`.
    Boards {
        scenario: PathBuf,
        /// Camera index in the scenario.
        #[arg(long, default_value_t = 0)]
        camera: usize,
        /// Image side, pixels (default: the camera's lens_resolution).
        #[arg(long)]
        resolution: Option<u32>,
        #[arg(long, default_value_t = 10)]
        count: usize,
        #[arg(long)]
        out: PathBuf,
    },
    /// Fly a scripted mission on a real PX4 or ArduPilot SITL: the harness renders the frames of
    /// its simulated vehicle (truth read over MAVLink), the daemon feeds that autopilot, our
    /// pilot flies it, and the run is recorded, reported and judged. See the README.
    External(cli::external::ExternalArgs),
    /// Every vehicle of a scenario with several (`sitl/scenarios/crossing.toml`) beside an
    /// ArduPilot SITL instance of its own (-I0, -I1, ...), each on its own crossing mission,
    /// one daemon with [[vehicles]] feeding them all; each flight judged as `external` judges
    /// one.
    ExternalFleet(cli::external_fleet::ExternalFleetArgs),
    /// The fault suite: lockstep closed-loop flights with cameras going dark, moving
    /// reflections, a camera's clock jumping, frames reordered or duplicated and the link cut;
    /// then the daemon binary in real time with its frame stream attacked, its MAVLink link
    /// garbled, cut and restored (UDP, TCP, serial), the autopilot rebooting and every numeric
    /// config field out of range. Prints one table (case, expectation, measured, pass) and
    /// exits 1 if a case fails.
    Faults {
        /// Run only these cases (names as in the table, repeat or separate with commas; an
        /// unknown name lists them).
        #[arg(long, value_delimiter = ',')]
        case: Vec<String>,
        /// Where each case's flight, config and daemon log are written.
        #[arg(long, default_value = "runs/faults")]
        out: PathBuf,
        /// The daemon binary the stream, link and config cases run (default: the
        /// `fisheye-mocap` beside this binary, which `cargo build --release` puts there).
        #[arg(long)]
        daemon: Option<PathBuf>,
    },
    /// Write the offline dataset (frames, index.csv, truth.csv, daemon.toml) that
    /// `fisheye-mocap replay` reads.
    Record {
        scenario: PathBuf,
        #[arg(long)]
        out: PathBuf,
        /// Record only the first this many seconds.
        #[arg(long)]
        duration: Option<f64>,
        /// Give the pipeline the true lens parameters instead of calibrating them.
        #[arg(long)]
        true_intrinsics: bool,
    },
    /// Calibrate the cameras from rendered pattern images, fly the scenario's trajectory,
    /// render every frame, run the pipeline and report its accuracy against the truth.
    Run(cli::run::RunArgs),
}

fn main() -> ExitCode {
    match real_main() {
        Ok(code) => code,
        Err(e) => {
            eprintln!("error: {}", fisheye_mocap::error_line(e.as_ref()));
            ExitCode::from(2)
        }
    }
}

/// The camera `--camera` names and the image side (`--resolution`, or `default` of the
/// camera), checked, with the output directory created: what `pattern` and `boards` share.
fn image_camera<'a>(
    sc: &'a Scenario,
    camera: usize,
    resolution: Option<u32>,
    default: fn(&fisheye_mocap_sitl::scenario::CameraSpec) -> u32,
    out: &std::path::Path,
) -> anyhow::Result<(&'a fisheye_mocap_sitl::scenario::CameraSpec, u32)> {
    let spec = sc.cameras.get(camera).ok_or_else(|| {
        anyhow::anyhow!(
            "--camera {camera}: the scenario has {} cameras",
            sc.cameras.len()
        )
    })?;
    let side = resolution.unwrap_or(default(spec));
    anyhow::ensure!(
        (16..=8192).contains(&side),
        "--resolution must be 16 to 8192 pixels"
    );
    std::fs::create_dir_all(out).with_context(|| format!("{}: cannot create", out.display()))?;
    Ok((spec, side))
}

fn real_main() -> anyhow::Result<ExitCode> {
    // The daemon's log (its status line, the link's events), as `fisheye-mocap run` prints it.
    let filter = tracing_subscriber::EnvFilter::try_from_default_env()
        .unwrap_or_else(|_| tracing_subscriber::EnvFilter::new("warn"));
    let _ = tracing_subscriber::fmt()
        .with_env_filter(filter)
        .with_writer(std::io::stderr)
        .try_init();
    match Cli::parse().command {
        Command::Pattern {
            scenario,
            camera,
            resolution,
            count,
            out,
        } => {
            use rand::SeedableRng;
            let sc = Scenario::load(&scenario)?;
            let (spec, side) =
                image_camera(&sc, camera, resolution, |c| c.pattern_resolution, &out)?;
            let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(sc.seed ^ 0x9a77 ^ camera as u64);
            let mut renderer = fisheye_mocap_sitl::render::Renderer::new(sc.sensor, &mut rng);
            let cam = spec.camera_at(side);
            let lights = measure::pattern_lights(&sc);
            let mut f = fisheye_mocap::detect::Frame::new();
            for k in 0..count {
                renderer.render(&cam, &lights, &mut rng, &mut f);
                let p = out.join(format!("{}-pattern{k:02}.png", spec.name));
                fisheye_mocap::source::save_frame(&p, &f)?;
            }
            let lights_m: Vec<String> = sc
                .pattern
                .lights_m
                .iter()
                .map(|p| format!("  [{}, {}, {}],", p[0], p[1], p[2]))
                .collect();
            let q = nalgebra::UnitQuaternion::from_rotation_matrix(&cam.pose.rot_cam_to_room);
            let c = cam.pose.centre.0;
            std::fs::write(
                out.join("pattern.toml"),
                format!(
                    "# The 5-light pattern: index light first, then counter-clockwise seen from above.\nlights_m = [\n{}\n]\n# The true pose of {} (for checking): centre_m = [{}, {}, {}], rotation_wxyz = [{}, {}, {}, {}]\n",
                    lights_m.join("\n"), spec.name, c.x, c.y, c.z, q.w, q.i, q.j, q.k
                ),
            )?;
            println!(
                "{count} pattern images of {} at {side} px and pattern.toml written to {}",
                spec.name,
                out.display()
            );
            Ok(ExitCode::SUCCESS)
        }
        Command::Boards {
            scenario,
            camera,
            resolution,
            count,
            out,
        } => {
            use rand::SeedableRng;
            let sc = Scenario::load(&scenario)?;
            let (spec, side) = image_camera(&sc, camera, resolution, |c| c.lens_resolution, &out)?;
            let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(sc.seed ^ 0xb0a4d ^ camera as u64);
            for (name, f) in
                fisheye_mocap_sitl::intrinsics::board_frames(spec, side, count, &mut rng)
            {
                let p = out.join(format!("{name}.png"));
                fisheye_mocap::source::save_frame(&p, &f)?;
            }
            println!(
                "{count} board images of {} at {side} px written to {}",
                spec.name,
                out.display()
            );
            Ok(ExitCode::SUCCESS)
        }
        Command::External(args) => cli::external::external(args),
        Command::ExternalFleet(args) => cli::external_fleet::external_fleet(args),
        Command::Faults { case, out, daemon } => {
            use fisheye_mocap_sitl::faults::{self, binary};
            let flights = faults::cases();
            let bins = binary::cases();
            let names: Vec<&str> = flights
                .iter()
                .map(|k| k.name)
                .chain(bins.iter().map(|k| k.name))
                .collect();
            for c in &case {
                anyhow::ensure!(
                    names.contains(&c.as_str()),
                    "--case {c}: no such case (cases: {})",
                    names.join(", ")
                );
            }
            let chosen = |name: &str| case.is_empty() || case.iter().any(|c| c == name);
            let failed =
                |name: &'static str, expectation: &'static str, e: anyhow::Error| faults::Verdict {
                    case: name,
                    expectation,
                    measured: format!("could not run: {e:#}"),
                    pass: false,
                };
            let mut verdicts = Vec::new();
            for k in flights.iter().filter(|k| chosen(k.name)) {
                eprintln!(
                    "fault case {} ({} s of {}) ...",
                    k.name, k.duration_s, k.scenario
                );
                verdicts.push(
                    faults::run_case(k, &faults::scenario_dir(), &out)
                        .unwrap_or_else(|e| failed(k.name, k.expectation, e)),
                );
            }
            if bins.iter().any(|k| chosen(k.name)) {
                let exe = daemon.unwrap_or_else(binary::default_daemon);
                let rig = binary::Rig::new(&exe, &out)?;
                for k in bins.iter().filter(|k| chosen(k.name)) {
                    eprintln!("fault case {} (the daemon binary, real time) ...", k.name);
                    verdicts.push(
                        binary::run_case(k, &rig)
                            .unwrap_or_else(|e| failed(k.name, k.expectation, e)),
                    );
                }
            }
            let table = faults::table(&verdicts);
            println!("{table}");
            std::fs::create_dir_all(&out)?;
            std::fs::write(out.join("faults.md"), &table)?;
            Ok(if verdicts.iter().all(|v| v.pass) {
                ExitCode::SUCCESS
            } else {
                ExitCode::FAILURE
            })
        }
        Command::Record {
            scenario,
            out,
            duration,
            true_intrinsics,
        } => {
            if let Some(d) = duration {
                anyhow::ensure!(
                    d.is_finite() && d > 0.0,
                    "--duration must be a positive number of seconds, got {d}"
                );
            }
            let sc = Scenario::load(&scenario)?;
            let (lenses, note, _) = cli::lenses_for(&sc, true_intrinsics)?;
            eprintln!("{note}");
            let setup = measure::prepare(&sc, &lenses)?;
            let r = fisheye_mocap_sitl::record::record(&sc, &out, duration, &lenses, &setup)?;
            println!("{} frames written to {}", r.frames, r.dir.display());
            if r.truths.len() > 1 {
                for (name, path) in &r.truths {
                    println!("  {name}: truth in {}", path.display());
                }
            }
            Ok(ExitCode::SUCCESS)
        }
        Command::Run(args) => cli::run::run(args),
    }
}

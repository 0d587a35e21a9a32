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

fn parse_simulator(s: &str) -> Result<fisheye_mocap_sitl::external::Simulator, String> {
    match s.to_ascii_lowercase().as_str() {
        "px4" => Ok(fisheye_mocap_sitl::external::Simulator::Px4),
        "ardupilot" => Ok(fisheye_mocap_sitl::external::Simulator::ArduPilot),
        _ => Err(format!("`{s}`: expected px4 or ardupilot")),
    }
}

fn parse_origin(s: &str) -> Result<(f64, f64, f64), String> {
    let v: Vec<f64> = s
        .split(',')
        .map(|x| x.trim().parse::<f64>())
        .collect::<Result<_, _>>()
        .map_err(|_| format!("expected lat,lon,alt, got `{s}`"))?;
    match v.as_slice() {
        [lat, lon, alt] if lat.abs() <= 90.0 && lon.abs() <= 180.0 && alt.is_finite() => {
            Ok((*lat, *lon, *alt))
        }
        _ => Err(format!(
            "expected lat,lon,alt in degrees and metres, got `{s}`"
        )),
    }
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
    External {
        scenario: PathBuf,
        /// px4 (truth from HIL_STATE_QUATERNION) or ardupilot (truth from SIM_STATE).
        #[arg(long, value_parser = parse_simulator)]
        sim: fisheye_mocap_sitl::external::Simulator,
        /// Start the SITL from this archive or unpacked folder (../shared/sitl/*.tar.gz), in a
        /// network namespace of its own when run as root, and stop it at the end.
        #[arg(long)]
        autopilot: Option<PathBuf>,
        /// The simulator's truth (default PX4: udpin:127.0.0.1:14550, the GCS link;
        /// ArduPilot: tcpout:127.0.0.1:5760).
        #[arg(long)]
        truth: Option<String>,
        /// The autopilot's port for the daemon (default PX4: udpin:127.0.0.1:14540, where PX4's
        /// offboard link sends; ArduPilot: tcpout:127.0.0.1:5762).
        #[arg(long)]
        link: Option<String>,
        /// The pilot's own connection (default PX4: udpin:127.0.0.1:14030, the payload link;
        /// ArduPilot: tcpout:127.0.0.1:5763).
        #[arg(long)]
        pilot: Option<String>,
        /// hover, square (the default: take off to 1 m, hold 30 s, a 1 m square at 0.5 m/s with
        /// 5 s at each corner, land), reboot (the autopilot rebooted on the ground, then take
        /// off, hold 10 s, land; ArduPilot only: PX4's SITL exits on a reboot), a mission TOML
        /// file, or none (no pilot).
        #[arg(long, default_value = "square")]
        mission: String,
        /// Where the vision messages come from: ours (the daemon), truth (made from the
        /// simulator's truth: the baseline), or both (two flights, needs --autopilot).
        #[arg(long, default_value = "ours")]
        feed: String,
        /// The origin, lat,lon,alt (default: where the simulated vehicle is when the run starts).
        #[arg(long, value_parser = parse_origin)]
        origin: Option<(f64, f64, f64)>,
        /// Heading of the room's +X axis, degrees clockwise from north.
        #[arg(long, default_value_t = 0.0)]
        heading: f64,
        /// Seconds to run at most (default: the mission's length and its timeouts; 60 s
        /// without a mission).
        #[arg(long)]
        duration: Option<f64>,
        #[arg(long)]
        out: PathBuf,
        /// Give the pipeline the true lens parameters instead of calibrating them.
        #[arg(long)]
        true_intrinsics: bool,
    },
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
        /// Give the pipeline the true lens parameters instead of calibrating them from rendered
        /// chessboards (faster; the report says so).
        #[arg(long)]
        true_intrinsics: bool,
    },
}

/// The lenses the pipeline gets: calibrated from rendered chessboards, or the true ones.
fn lenses_for(
    sc: &Scenario,
    true_intrinsics: bool,
) -> anyhow::Result<(
    Vec<fisheye_mocap::camera::Lens>,
    String,
    Vec<fisheye_mocap_sitl::intrinsics::IntrinsicsCheck>,
)> {
    if true_intrinsics {
        return Ok((
            measure::true_lenses(sc),
            "Intrinsics: the pipeline was given the TRUE lens parameters (--true-intrinsics)."
                .into(),
            Vec::new(),
        ));
    }
    let (lenses, checks) = fisheye_mocap_sitl::intrinsics::calibrate_all(sc)?;
    let worst = |f: fn(&fisheye_mocap_sitl::intrinsics::IntrinsicsCheck) -> f64| {
        checks.iter().map(f).fold(0.0, f64::max)
    };
    let note = format!(
        "Intrinsics: calibrated from {} rendered chessboards per camera at {} px (RMS up to {:.3} px, focal error up to {:.4}%, principal point up to {:.2} px, rays within {:.4} deg of the truth); no true lens parameter reaches the pipeline.",
        sc.calibration.chessboards,
        sc.cameras[0].lens_resolution,
        worst(|c| c.rms_px),
        worst(|c| c.focal_error_rel) * 100.0,
        worst(|c| c.principal_point_error_px),
        worst(|c| c.max_ray_error_deg)
    );
    Ok((lenses, note, checks))
}

fn main() -> ExitCode {
    match real_main() {
        Ok(code) => code,
        Err(e) => {
            eprintln!("error: {e:#}");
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
        Command::External {
            scenario,
            sim,
            autopilot,
            truth,
            link,
            pilot,
            mission,
            feed,
            origin,
            heading,
            duration,
            out,
            true_intrinsics,
        } => {
            use fisheye_mocap_sitl::external::{analysis, flight, launch, pilot::Mission, Feed};
            let feeds = match feed.as_str() {
                "ours" => vec![Feed::Ours],
                "truth" => vec![Feed::Truth],
                "both" => vec![Feed::Ours, Feed::Truth],
                other => anyhow::bail!("--feed {other}: expected ours, truth or both"),
            };
            anyhow::ensure!(
                feeds.len() == 1 || autopilot.is_some(),
                "--feed both flies twice from a fresh start: it needs --autopilot"
            );
            let mission_name = mission.clone();
            let mission = match mission.as_str() {
                "none" => None,
                m => Some(Mission::parse(m).map_err(anyhow::Error::msg)?),
            };
            anyhow::ensure!(
                sim == fisheye_mocap_sitl::external::Simulator::ArduPilot
                    || !mission.as_ref().is_some_and(|m| m.reboot_on_ground),
                "--mission {mission_name}: a reboot needs a SITL that starts itself again (ArduPilot); PX4's SITL exits on MAV_CMD_PREFLIGHT_REBOOT_SHUTDOWN"
            );
            let duration = duration.unwrap_or_else(|| {
                mission
                    .as_ref()
                    .map(|m| m.ground_s + m.flight_s() + m.after_s + 150.0)
                    .unwrap_or(60.0)
            });
            anyhow::ensure!(
                duration.is_finite() && duration > 0.0,
                "--duration must be a positive number of seconds, got {duration}"
            );
            // Into a network namespace of our own before any socket or SITL exists.
            let isolated = match &autopilot {
                Some(_) => launch::isolate_network()?,
                None => false,
            };
            if autopilot.is_some() && !isolated {
                eprintln!(
                    "not root: the SITL runs in this network namespace, on its default ports"
                );
            }
            let sc = Scenario::load(&scenario)?;
            let (lenses, setup) = if feeds.contains(&Feed::Ours) {
                let (lenses, note, _) = lenses_for(&sc, true_intrinsics)?;
                eprintln!("{note}");
                let setup = measure::prepare(&sc, &lenses)?;
                (lenses, setup)
            } else {
                // The truth feed renders nothing; the true lenses fill the daemon config.
                let lenses = measure::true_lenses(&sc);
                let setup = measure::prepare(&sc, &lenses)?;
                (lenses, setup)
            };
            std::fs::create_dir_all(&out)
                .with_context(|| format!("{}: cannot create", out.display()))?;
            let dir = match &autopilot {
                Some(p) => Some(launch::unpack(p, &out.join("autopilot"))?),
                None => None,
            };
            let (d_truth, d_link, d_pilot) = launch::addresses(sim);
            let mut flights = Vec::new();
            let mut records = Vec::new();
            for (k, f) in feeds.iter().enumerate() {
                let fdir = flight::flight_dir(&out, sim, *f);
                // Each later flight in a namespace of its own too: the last one's sockets (a
                // blocked UDP reader holds PX4's fixed ports) stay behind in the old one.
                if isolated && k > 0 {
                    launch::isolate_network()?;
                }
                let ap = match &dir {
                    Some(d) => Some(launch::start(sim, d, &fdir.join("autopilot"))?),
                    None => None,
                };
                if let Some(a) = &ap {
                    eprintln!(
                        "{sim:?} SITL started (pid {}), log {}",
                        a.pid(),
                        a.log.display()
                    );
                }
                let opts = flight::ExternalOptions {
                    simulator: sim,
                    truth_address: truth.clone().unwrap_or_else(|| d_truth.into()),
                    link_address: link.clone().unwrap_or_else(|| d_link.into()),
                    pilot_address: mission
                        .as_ref()
                        .map(|_| pilot.clone().unwrap_or_else(|| d_pilot.into())),
                    origin,
                    heading_deg: heading,
                    duration,
                    truth_rate_hz: 100.0,
                    mission: mission.clone(),
                    feed: *f,
                    out: fdir.clone(),
                };
                let r = flight::run(&sc, &opts, &lenses, &setup);
                if let Some(a) = ap {
                    a.stop();
                }
                let r = r.with_context(|| format!("{} flight", f.name()))?;
                let s = analysis::summarize(&r);
                std::fs::write(fdir.join("summary.json"), serde_json::to_string_pretty(&s)?)?;
                flights.push((format!("{sim:?}, feed {}", f.name()), s));
                records.push(r);
            }
            let baseline = flights
                .iter()
                .find(|(_, s)| s.feed == Some(Feed::Truth))
                .map(|(_, s)| s.clone());
            let checks: Vec<(String, Vec<analysis::Check>)> = flights
                .iter()
                .map(|(n, s)| {
                    let b = if s.feed == Some(Feed::Ours) {
                        baseline.as_ref()
                    } else {
                        None
                    };
                    (n.clone(), analysis::verdict(s, b))
                })
                .collect();
            // Only our flights are judged; the baseline is a reference (unless it is all there
            // is). summary.json names them, so that its readers judge the same flights.
            let judged: Vec<bool> = flights
                .iter()
                .map(|(_, s)| s.feed == Some(Feed::Ours) || feeds == [Feed::Truth])
                .collect();
            let md = analysis::markdown(&flights, &checks);
            std::fs::write(out.join("summary.md"), &md)?;
            let json = serde_json::json!({
                "flights": flights.iter().map(|(_, s)| s).collect::<Vec<_>>(),
                "verdict": checks,
                "judged": checks
                    .iter()
                    .zip(&judged)
                    .filter(|(_, j)| **j)
                    .map(|((n, _), _)| n)
                    .collect::<Vec<_>>(),
            });
            std::fs::write(
                out.join("summary.json"),
                serde_json::to_string_pretty(&json)?,
            )?;
            let plots: Vec<(String, String)> = flights
                .iter()
                .zip(&records)
                .filter_map(|((n, _), r)| {
                    analysis::height_plot(r)
                        .ok()
                        .map(|svg| (format!("{n}: height"), svg))
                })
                .collect();
            std::fs::create_dir_all(out.join("report"))?;
            std::fs::write(
                out.join("report").join("index.html"),
                analysis::html(&md, &plots),
            )?;
            print!("{md}");
            let ours: Vec<&analysis::Check> = checks
                .iter()
                .zip(&judged)
                .filter(|(_, j)| **j)
                .flat_map(|((_, c), _)| c)
                .collect();
            let failed: Vec<String> = ours
                .iter()
                .filter(|c| !c.pass)
                .map(|c| format!("{} ({})", c.what, c.measured))
                .collect();
            if failed.is_empty() {
                println!(
                    "\nverdict: PASS ({} checks); summary.md, summary.json, report/index.html written to {}",
                    ours.len(),
                    out.display()
                );
                Ok(ExitCode::SUCCESS)
            } else {
                println!("\nverdict: FAIL: {}", failed.join("; "));
                Ok(ExitCode::from(1))
            }
        }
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
            let (lenses, note, _) = lenses_for(&sc, true_intrinsics)?;
            eprintln!("{note}");
            let setup = measure::prepare(&sc, &lenses)?;
            let r = fisheye_mocap_sitl::record::record(&sc, &out, duration, &lenses, &setup)?;
            println!("{} frames written to {}", r.frames, r.dir.display());
            Ok(ExitCode::SUCCESS)
        }
        Command::Run {
            scenario,
            out,
            duration,
            quiet,
            open_loop_only,
            true_intrinsics,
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
            let (lenses, note, checks) = lenses_for(&sc, true_intrinsics)?;
            if !quiet {
                eprintln!("{note}");
            }
            let setup = measure::prepare(&sc, &lenses)
                .with_context(|| format!("scenario {}: calibration", scenario.display()))?;
            let summary = measure::run(
                &sc,
                &RunOptions {
                    duration,
                    out: out.clone(),
                    progress: !quiet,
                },
                &lenses,
                &setup,
                &note,
            )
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
                let cl = fisheye_mocap_sitl::closed_loop::run(
                    &sc,
                    &fisheye_mocap_sitl::closed_loop::ClosedLoopOptions {
                        duration,
                        out: out.clone(),
                        progress: !quiet,
                        faults: Default::default(),
                    },
                    &lenses,
                    &setup,
                )
                .with_context(|| format!("scenario {}: closed loop", scenario.display()))?;
                md.push('\n');
                md.push_str(&fisheye_mocap_sitl::closed_loop::markdown(&cl));
                let json = serde_json::json!({ "open_loop": summary, "closed_loop": cl, "intrinsics": checks });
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
            Ok(ExitCode::SUCCESS)
        }
    }
}

//! The `fisheye-mocap` command line.

use std::path::PathBuf;
use std::process::ExitCode;

use anyhow::{bail, Context};
use clap::{Parser, Subcommand};
use fisheye_mocap::detect::{
    static_lights, Blob, BlobDetector, DetectorParams, Frame, Roi, StaticLight, Threshold,
};
use fisheye_mocap::source::load_frame;
use serde::Serialize;

#[derive(Parser)]
#[command(
    name = "fisheye-mocap",
    version,
    about = "Drone positioning from wall-mounted fisheye cameras"
)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(clap::Args, Clone)]
struct DetectOpts {
    /// Fixed threshold (grey level; pixels above it are lit). Default: automatic from the
    /// frame's background and noise.
    #[arg(long)]
    threshold: Option<u8>,
    /// Only search this rectangle: x,y,w,h in pixels.
    #[arg(long, value_parser = parse_roi)]
    roi: Option<Roi>,
    /// Smallest blob area, pixels.
    #[arg(long, default_value_t = DetectorParams::default().min_area)]
    min_area: u32,
    /// Largest blob area, pixels.
    #[arg(long, default_value_t = DetectorParams::default().max_area)]
    max_area: u32,
    /// Refine centroids with a 2D Gaussian fit.
    #[arg(long)]
    gaussian_fit: bool,
}

impl DetectOpts {
    fn params(&self) -> DetectorParams {
        DetectorParams {
            threshold: self.threshold.map(Threshold::Fixed).unwrap_or_default(),
            min_area: self.min_area,
            max_area: self.max_area,
            gaussian_fit: self.gaussian_fit,
            ..DetectorParams::default()
        }
    }
}

#[derive(Subcommand)]
enum CalibrateCommand {
    /// Lens intrinsics from chessboard images.
    Intrinsics {
        /// Chessboard images (PNG, PGM, PPM) of one camera at one resolution.
        #[arg(required = true)]
        images: Vec<PathBuf>,
        /// Inner corners, columns x rows, e.g. 9x6.
        #[arg(long, value_parser = parse_board)]
        board: (u32, u32),
        /// Square size, metres.
        #[arg(long)]
        square: f64,
        /// kannala_brandt (default), double_sphere or pinhole_radtan.
        #[arg(long, default_value = "kannala_brandt")]
        model: fisheye_mocap::calib::intrinsics::ModelKind,
        /// Output calibration file (TOML); the coverage and residual figures go beside it.
        #[arg(long, short)]
        out: PathBuf,
    },
    /// Camera pose in the room from images of the 5-light floor pattern.
    Extrinsics {
        /// Pattern images (dark room, the five pattern lights on) of one camera.
        #[arg(required = true)]
        images: Vec<PathBuf>,
        /// The camera's calibration file (at any resolution: it is scaled to the images).
        #[arg(long)]
        intrinsics: PathBuf,
        /// TOML file with `lights_m = [[x, y, z], ...]`: index light first, then
        /// counter-clockwise seen from above, room frame, metres.
        #[arg(long)]
        pattern: PathBuf,
        /// The camera centre if measured, x,y,z in metres (adds the seed's second method).
        #[arg(long, value_parser = parse_xyz)]
        position: Option<[f64; 3]>,
        /// Centroid noise of the pattern lights, pixels.
        #[arg(long, default_value_t = 0.05)]
        sigma_px: f64,
        /// Write the pose as a TOML `pose = { ... }` line for the camera's config.
        #[arg(long, short)]
        out: Option<PathBuf>,
    },
    /// Refine every camera pose together from a recorded flight (bundle adjustment), with the
    /// floor pattern (lit during the flight) fixing the room frame.
    Refine {
        /// The daemon config the flight was recorded with (lenses, starting poses, static lights).
        #[arg(long)]
        config: PathBuf,
        /// The recording: a directory with index.csv and the frames.
        #[arg(long)]
        data: PathBuf,
        /// TOML file with `lights_m = [[x, y, z], ...]` (as for `calibrate extrinsics`).
        #[arg(long)]
        pattern: PathBuf,
        /// Centroid noise of the drone's light, pixels.
        #[arg(long, default_value_t = 0.05)]
        sigma_px: f64,
        /// Write a copy of the config with the refined poses (comments kept).
        #[arg(long, short)]
        out: Option<PathBuf>,
    },
    /// The sensor's gain (electrons per DN) by photon transfer, from frames of a scene that does
    /// not move (for `[detector] gain_e_per_dn`, which sets each blob's centroid sigma).
    Noise {
        /// At least 8 frames (16 or more is better) of one camera, at its settings in use
        /// (exposure, analogue gain), of a static scene with a range of brightness.
        #[arg(required = true)]
        images: Vec<PathBuf>,
    },
    /// Bring a calibration made with OpenCV (FileStorage YAML) or Kalibr (camchain YAML) into
    /// our calibration file, for a camera's `lens_file`.
    Import {
        /// The OpenCV or Kalibr YAML file.
        file: PathBuf,
        /// opencv or kalibr (default: detected from the content).
        #[arg(long, value_parser = parse_import_format)]
        format: Option<fisheye_mocap::calib::import::Format>,
        /// The Kalibr camera (cam0, cam1, ...) when the chain has several.
        #[arg(long)]
        camera: Option<String>,
        /// Output calibration file (TOML).
        #[arg(long, short)]
        out: PathBuf,
    },
}

fn calibrate_refine(
    config: &std::path::Path,
    data: &std::path::Path,
    pattern: &std::path::Path,
    sigma_px: f64,
    out: Option<&std::path::Path>,
) -> anyhow::Result<()> {
    use fisheye_mocap::calib::refine;
    use fisheye_mocap::refine_flight as flight;
    anyhow::ensure!(
        sigma_px.is_finite() && sigma_px > 0.0,
        "--sigma-px must be a positive number of pixels"
    );
    let cfg = fisheye_mocap::config::Config::load(config)?;
    let pat = fisheye_mocap::calib::LightPattern::read(pattern)?;
    let obs = flight::observe(&cfg, data, &pat)?;
    let r = refine::refine(
        &obs.cameras,
        &obs.anchors,
        &obs.sightings,
        &refine::RefineParams {
            sigma_px,
            ..Default::default()
        },
    )
    .map_err(|e| anyhow::anyhow!("{}: {e}", data.display()))?;
    println!(
        "{} frames ({} unreadable), {} instants seen by two cameras or more, {} rays, {} pattern lights; {} iterations",
        obs.frames, obs.unreadable, r.points, r.rays, obs.anchors.len(), r.iterations
    );
    println!(
        "flight ray residual RMS: {:.4} mrad before, {:.4} mrad after ({} beyond the Huber threshold)",
        r.flight_rms_before_rad * 1e3,
        r.flight_rms_after_rad * 1e3,
        r.outliers
    );
    println!(
        "pattern residual RMS: {:.4} mrad before, {:.4} mrad after",
        r.anchor_rms_before_rad * 1e3,
        r.anchor_rms_after_rad * 1e3
    );
    for (name, c) in obs.names.iter().zip(&r.cameras) {
        println!(
            "  {name}: moved {:.2} mm, turned {:.4} deg; 1 sigma {:.2} / {:.2} / {:.2} mm, {:.4} deg",
            c.moved_m * 1e3,
            c.turned_deg,
            c.sigma_position_m[0] * 1e3,
            c.sigma_position_m[1] * 1e3,
            c.sigma_position_m[2] * 1e3,
            c.sigma_rotation_deg
        );
    }
    if let Some(out) = out {
        write_poses(config, out, &obs.names, &r.poses)?;
        println!("refined config written to {}", out.display());
    }
    Ok(())
}

/// A copy of the config at `path` with the cameras' poses replaced, comments kept.
fn write_poses(
    path: &std::path::Path,
    out: &std::path::Path,
    names: &[String],
    poses: &[fisheye_mocap::geometry::CameraPose],
) -> anyhow::Result<()> {
    edit_config_cameras(
        path,
        out,
        "the refined config would be invalid, not written",
        |cams| {
            for t in cams.iter_mut() {
                let Some(k) = t
                    .get("name")
                    .and_then(|v| v.as_str())
                    .and_then(|n| names.iter().position(|m| m == n))
                else {
                    continue;
                };
                let p = &poses[k];
                let q = nalgebra::UnitQuaternion::from_rotation_matrix(&p.rot_cam_to_room);
                let q = if q.w < 0.0 {
                    -q.into_inner()
                } else {
                    q.into_inner()
                };
                let r = |v: f64| (v * 1e7).round() / 1e7;
                let mut c = toml_edit::Array::new();
                for v in [p.centre.0.x, p.centre.0.y, p.centre.0.z] {
                    c.push((v * 1e6).round() / 1e6);
                }
                let mut w = toml_edit::Array::new();
                for v in [q.w, q.i, q.j, q.k] {
                    w.push(r(v));
                }
                let mut pose = toml_edit::InlineTable::new();
                pose.insert("centre_m", c.into());
                pose.insert("rotation_wxyz", w.into());
                t["pose"] = toml_edit::value(pose);
                if let Some(mut k) = t.key_mut("pose") {
                    k.leaf_decor_mut().set_suffix(" ");
                }
            }
            Ok(())
        },
    )
}

fn parse_import_format(s: &str) -> Result<fisheye_mocap::calib::import::Format, String> {
    use fisheye_mocap::calib::import::Format;
    match s.to_ascii_lowercase().as_str() {
        "opencv" => Ok(Format::OpenCv),
        "kalibr" => Ok(Format::Kalibr),
        _ => Err(format!("`{s}`: expected opencv or kalibr")),
    }
}

fn calibrate_noise(images: &[PathBuf]) -> anyhow::Result<()> {
    let mut frames = Vec::with_capacity(images.len());
    for path in images {
        let mut f = fisheye_mocap::detect::Frame::new();
        load_frame(path, &mut f)?;
        frames.push(f);
    }
    let pt = fisheye_mocap::calib::noise::photon_transfer(&frames).map_err(|e| {
        anyhow::anyhow!("{} frames from {}: {e}", images.len(), images[0].display())
    })?;
    println!(
        "gain {:.3} +- {:.3} e-/DN from {} frames: {} grey levels ({:.1} to {:.1} DN), {} pixels; variance at 0 DN {:.3} DN^2; reduced chi-square {:.2}",
        pt.gain_e_per_dn,
        pt.gain_sigma,
        frames.len(),
        pt.levels,
        pt.mean_range_dn.0,
        pt.mean_range_dn.1,
        pt.pixels,
        pt.intercept_dn2,
        pt.chi2_per_dof
    );
    if pt.chi2_per_dof > 3.0 {
        eprintln!(
            "warning: the points scatter {:.1} times more than noise alone explains: did the scene or the light change between frames?",
            pt.chi2_per_dof.sqrt()
        );
    }
    println!(
        "config: gain_e_per_dn = {:.3}   # under [detector], or in this camera's section",
        pt.gain_e_per_dn
    );
    Ok(())
}

fn calibrate_import(
    file: &std::path::Path,
    format: Option<fisheye_mocap::calib::import::Format>,
    camera: Option<&str>,
    out: &std::path::Path,
) -> anyhow::Result<()> {
    use fisheye_mocap::camera::LensModel;
    let f = fisheye_mocap::calib::import::import(file, format, camera)?;
    f.write(out)?;
    let fov = fisheye_mocap::config::field_of_view(&f.lens, f.width, f.height);
    println!(
        "{}: {} at {} x {} px, focal {:.3} px, field of view {fov}{}",
        file.display(),
        f.lens.name(),
        f.width,
        f.height,
        f.lens.intrinsics().fx,
        f.rms_px
            .map(|r| format!(", RMS {r:.3} px"))
            .unwrap_or_default()
    );
    println!(
        "written to {} (use it as lens_file = \"...\")",
        out.display()
    );
    Ok(())
}

fn parse_xyz(s: &str) -> Result<[f64; 3], String> {
    let v: Vec<f64> = s
        .split(',')
        .map(|p| p.trim().parse::<f64>())
        .collect::<Result<_, _>>()
        .map_err(|e| format!("expected x,y,z in metres: {e}"))?;
    match v.as_slice() {
        [x, y, z] if v.iter().all(|c| c.is_finite()) => Ok([*x, *y, *z]),
        _ => Err(format!("expected 3 numbers x,y,z, got `{s}`")),
    }
}

fn parse_board(s: &str) -> Result<(u32, u32), String> {
    let (a, b) = s
        .split_once(['x', 'X'])
        .ok_or_else(|| format!("expected COLSxROWS, e.g. 9x6, got `{s}`"))?;
    let (c, r) = (a.trim().parse::<u32>(), b.trim().parse::<u32>());
    match (c, r) {
        (Ok(c), Ok(r)) if c >= 2 && r >= 2 => Ok((c, r)),
        _ => Err(format!(
            "expected COLSxROWS with at least 2x2 inner corners, got `{s}`"
        )),
    }
}

#[derive(Subcommand)]
enum Command {
    /// Calibrate cameras.
    #[command(subcommand)]
    Calibrate(CalibrateCommand),
    /// Validate a config and print what was understood.
    Check {
        #[arg(long)]
        config: PathBuf,
    },
    /// Run the daemon: frames in from the frame stream, MAVLink out.
    Run {
        #[arg(long)]
        config: PathBuf,
        /// Print the messages that would be sent instead of sending them.
        #[arg(long)]
        dry_run: bool,
        /// Seconds between status lines.
        #[arg(long, default_value_t = 5.0)]
        status_every: f64,
    },
    /// Build the accuracy report (index.html, summary.json, summary.md) of a run.
    Report {
        /// A SITL run directory (truth.csv, estimates.csv, daemon.toml, closed_loop.csv).
        #[arg(long, conflicts_with_all = ["truth", "tlog"])]
        run: Option<PathBuf>,
        /// Truth CSV (with --estimates).
        #[arg(long, requires = "estimates")]
        truth: Option<PathBuf>,
        /// Estimates CSV, e.g. the output of `replay`. Repeat it to compare several files; each
        /// file's rows without a `method` column are named after the file. With --run or --tlog,
        /// these are added beside the run's own estimates.
        #[arg(long)]
        estimates: Vec<PathBuf>,
        /// A MAVLink telemetry log with our VISION_POSITION_ESTIMATE and the simulator's SIM_STATE.
        #[arg(long, conflicts_with = "truth")]
        tlog: Option<PathBuf>,
        /// The daemon config: camera places, the room's heading and origin (for --tlog).
        #[arg(long)]
        config: Option<PathBuf>,
        /// Also tabulate the first this many seconds (the seed used 18.57).
        #[arg(long)]
        window: Option<f64>,
        /// Output directory (default: RUN/report, or ./report).
        #[arg(long)]
        out: Option<PathBuf>,
    },
    /// Replay a recorded image sequence (a directory with index.csv) through the pipeline.
    Replay {
        #[arg(long)]
        config: PathBuf,
        #[arg(long)]
        data: PathBuf,
        /// Output CSV of estimates.
        #[arg(long)]
        out: PathBuf,
        /// Play the frames at their recorded pace instead of as fast as possible.
        #[arg(long)]
        realtime: bool,
        /// Also send the estimates as MAVLink to this address (e.g. udpin:127.0.0.1:14540 for PX4 SITL,
        /// tcpout:127.0.0.1:5762), through the config's link settings; needs --realtime.
        #[arg(long, requires = "realtime")]
        link: Option<String>,
    },
    /// Print every light the detector finds in each image.
    Detect {
        /// Image files (PNG, PGM, PPM).
        #[arg(required = true)]
        frames: Vec<PathBuf>,
        #[command(flatten)]
        opts: DetectOpts,
        /// One JSON object per image instead of text lines.
        #[arg(long)]
        json: bool,
    },
    /// Learn static lights (pattern, reflections) from frames with the drone's light off and
    /// write them as TOML for the camera's config.
    LearnStatic {
        #[arg(required = true)]
        frames: Vec<PathBuf>,
        #[command(flatten)]
        opts: DetectOpts,
        /// Blobs within this distance (pixels) across frames are the same light.
        #[arg(long, default_value_t = 2.0)]
        tolerance: f64,
        /// Output TOML file (`[[static_lights]]` tables); `-` for standard output.
        #[arg(long, short, required_unless_present = "config")]
        out: Option<PathBuf>,
        /// Instead, write the lights into this daemon config (comments are kept)...
        #[arg(long, requires = "camera", conflicts_with = "out")]
        config: Option<PathBuf>,
        /// ...as the `static_lights` of the camera with this name.
        #[arg(long)]
        camera: Option<String>,
    },
}

fn parse_roi(s: &str) -> Result<Roi, String> {
    let v: Vec<u32> = s
        .split(',')
        .map(|p| p.trim().parse::<u32>())
        .collect::<Result<_, _>>()
        .map_err(|e| format!("expected x,y,w,h as whole numbers: {e}"))?;
    match v.as_slice() {
        [x, y, w, h] if *w > 0 && *h > 0 => Ok(Roi {
            x: *x,
            y: *y,
            w: *w,
            h: *h,
        }),
        [_, _, _, _] => Err("width and height must be positive".into()),
        _ => Err(format!("expected 4 numbers x,y,w,h, got {}", v.len())),
    }
}

#[derive(Serialize)]
struct ImageReport<'a> {
    file: String,
    width: u32,
    height: u32,
    threshold: u8,
    blobs: &'a [Blob],
}

fn detect(frames: &[PathBuf], opts: &DetectOpts, json: bool) -> anyhow::Result<bool> {
    let mut detector = BlobDetector::new(opts.params());
    let mut frame = Frame::new();
    let mut all_ok = true;
    for path in frames {
        if let Err(e) = load_frame(path, &mut frame) {
            // Keep going with the other images; report and fail at the end.
            eprintln!("error: {e}");
            all_ok = false;
            continue;
        }
        let blobs = detector.detect(&frame, opts.roi).to_vec();
        let threshold = detector.last_threshold();
        if json {
            let r = ImageReport {
                file: path.display().to_string(),
                width: frame.width(),
                height: frame.height(),
                threshold,
                blobs: &blobs,
            };
            println!("{}", serde_json::to_string(&r)?);
        } else {
            println!(
                "{}: {}x{}, threshold {}, {} blobs",
                path.display(),
                frame.width(),
                frame.height(),
                threshold,
                blobs.len()
            );
            for b in &blobs {
                println!(
                    "  centroid {:.3} {:.3}  area {}  peak {}  saturated {}  bbox {} {} {} {}{}{}",
                    b.centroid.u,
                    b.centroid.v,
                    b.area,
                    b.peak,
                    b.saturated,
                    b.bbox[0],
                    b.bbox[1],
                    b.bbox[2],
                    b.bbox[3],
                    if b.fitted { "  (gaussian fit)" } else { "" },
                    if b.at_edge { "  (at edge)" } else { "" },
                );
            }
        }
    }
    Ok(all_ok)
}

#[derive(Serialize)]
struct StaticFile {
    static_lights: Vec<StaticLight>,
}

/// Writes static lights into a camera's table of a daemon config, keeping the rest of the file.
fn write_static_into_config(
    path: &std::path::Path,
    camera: &str,
    lights: &[StaticLight],
) -> anyhow::Result<()> {
    edit_config_cameras(
        path,
        path,
        "the updated config would be invalid, left unchanged",
        |cams| {
            let names: Vec<String> = cams
                .iter()
                .filter_map(|t| t.get("name").and_then(|v| v.as_str()).map(String::from))
                .collect();
            let cam = cams
                .iter_mut()
                .find(|t| t.get("name").and_then(|v| v.as_str()) == Some(camera))
                .ok_or_else(|| {
                    anyhow::anyhow!(
                        "{}: no camera named `{camera}` (cameras: {})",
                        path.display(),
                        names.join(", ")
                    )
                })?;
            let mut arr = toml_edit::Array::new();
            let r = |v: f64, d: f64| (v * d).round() / d;
            for l in lights {
                let mut t = toml_edit::InlineTable::new();
                t.insert("u", r(l.u, 1e3).into());
                t.insert("v", r(l.v, 1e3).into());
                t.insert("radius", r(l.radius, 1e2).into());
                t.insert("flux", r(l.flux, 10.0).into());
                t.insert("area", r(l.area, 10.0).into());
                arr.push(t);
            }
            for v in arr.iter_mut() {
                v.decor_mut().set_prefix("\n  ");
            }
            arr.set_trailing("\n");
            arr.set_trailing_comma(true);
            cam["static_lights"] = toml_edit::value(arr);
            Ok(())
        },
    )
}

/// Edits the `[[cameras]]` of the config at `path` (comments kept) and writes the result to
/// `out` only if it is still a valid config; `invalid` starts the message when it is not.
fn edit_config_cameras(
    path: &std::path::Path,
    out: &std::path::Path,
    invalid: &str,
    edit: impl FnOnce(&mut toml_edit::ArrayOfTables) -> anyhow::Result<()>,
) -> anyhow::Result<()> {
    let original = std::fs::read_to_string(path)
        .with_context(|| format!("{}: cannot read", path.display()))?;
    let mut doc: toml_edit::DocumentMut = original
        .parse()
        .map_err(|e| anyhow::anyhow!("{}: {e}", path.display()))?;
    let cams = doc
        .get_mut("cameras")
        .and_then(|c| c.as_array_of_tables_mut())
        .ok_or_else(|| anyhow::anyhow!("{}: no [[cameras]] tables", path.display()))?;
    edit(cams)?;
    let text = doc.to_string();
    fisheye_mocap::config::Config::parse(&text, out)
        .map_err(|e| anyhow::anyhow!("{invalid}: {e}"))?;
    std::fs::write(out, text).with_context(|| format!("{}: cannot write", out.display()))?;
    Ok(())
}

fn learn_static(
    frames: &[PathBuf],
    opts: &DetectOpts,
    tolerance: f64,
    out: Option<&std::path::Path>,
    into: Option<(&std::path::Path, &str)>,
) -> anyhow::Result<()> {
    if !(tolerance.is_finite() && tolerance > 0.0) {
        bail!("--tolerance must be a positive number of pixels, got {tolerance}");
    }
    let mut loaded = Vec::with_capacity(frames.len());
    for path in frames {
        let mut f = Frame::new();
        load_frame(path, &mut f)?;
        if let Some(first) = loaded.first() {
            let first: &Frame = first;
            if (first.width(), first.height()) != (f.width(), f.height()) {
                bail!(
                    "{}: size {}x{} differs from the first frame's {}x{}",
                    path.display(),
                    f.width(),
                    f.height(),
                    first.width(),
                    first.height()
                );
            }
        }
        loaded.push(f);
    }
    let mut detector = BlobDetector::new(opts.params());
    let lights = static_lights::learn(&loaded, &mut detector, opts.roi, tolerance);
    let text = format!(
        "# Static lights learned by `fisheye-mocap learn-static` from {} frames.\n{}",
        loaded.len(),
        toml::to_string(&StaticFile {
            static_lights: lights.clone()
        })?
    );
    if let Some((cfg, camera)) = into {
        write_static_into_config(cfg, camera, &lights)?;
        eprintln!(
            "{} static lights written into {} for camera {camera}",
            lights.len(),
            cfg.display()
        );
        return Ok(());
    }
    let out =
        out.ok_or_else(|| anyhow::anyhow!("give --out FILE or --config FILE --camera NAME"))?;
    if out.as_os_str() == "-" {
        print!("{text}");
    } else {
        std::fs::write(out, text).with_context(|| format!("{}: cannot write", out.display()))?;
        eprintln!(
            "{} static lights written to {}",
            lights.len(),
            out.display()
        );
    }
    Ok(())
}

fn load_config(path: &std::path::Path) -> Result<fisheye_mocap::config::Config, ExitCode> {
    fisheye_mocap::config::Config::load(path).map_err(|e| {
        eprintln!("error: {e}");
        ExitCode::from(2)
    })
}

fn init_logging() {
    let filter = tracing_subscriber::EnvFilter::try_from_default_env()
        .unwrap_or_else(|_| tracing_subscriber::EnvFilter::new("info"));
    let _ = tracing_subscriber::fmt()
        .with_env_filter(filter)
        .with_writer(std::io::stderr)
        .try_init();
}

fn calibrate_intrinsics(
    images: &[PathBuf],
    board: (u32, u32),
    square: f64,
    model: fisheye_mocap::calib::intrinsics::ModelKind,
    out: &std::path::Path,
) -> anyhow::Result<()> {
    use fisheye_mocap::calib::file::CalibrationFile;
    use fisheye_mocap::calib::intrinsics::{self, BoardSpec};
    anyhow::ensure!(
        square.is_finite() && square > 0.0,
        "--square must be a positive length in metres, got {square}"
    );
    let spec = BoardSpec {
        cols: board.0,
        rows: board.1,
        square_m: square,
    };
    let bar = indicatif::ProgressBar::new(images.len() as u64);
    if !std::io::IsTerminal::is_terminal(&std::io::stderr()) {
        bar.set_draw_target(indicatif::ProgressDrawTarget::hidden());
    }
    bar.set_style(
        indicatif::ProgressStyle::with_template("{bar:30} {pos}/{len} images {msg}")
            .unwrap_or_else(|_| indicatif::ProgressStyle::default_bar()),
    );
    let mut views = Vec::new();
    let mut size: Option<(u32, u32)> = None;
    for path in images {
        let name = path.display().to_string();
        bar.set_message(name.clone());
        let img = match image::open(path) {
            Ok(i) => i.to_luma8(),
            Err(e) => {
                bar.suspend(|| eprintln!("warning: {name}: cannot read image: {e}"));
                bar.inc(1);
                continue;
            }
        };
        if let Some(s) = size {
            anyhow::ensure!(
                s == img.dimensions(),
                "{name}: size {}x{} differs from the first image's {}x{}",
                img.width(),
                img.height(),
                s.0,
                s.1
            );
        }
        size = Some(img.dimensions());
        match intrinsics::detect_view(&name, &img, &spec) {
            Ok(v) => views.push(v),
            Err(e) => bar.suspend(|| eprintln!("warning: {e}")),
        }
        bar.inc(1);
    }
    bar.finish_and_clear();
    let (w, h) = size.ok_or_else(|| anyhow::anyhow!("no image could be read"))?;
    let cal = intrinsics::calibrate(&views, w, h, model)?;
    CalibrationFile::from_calibration(&cal, spec).write(out)?;
    let figs = [
        (
            "coverage",
            fisheye_mocap::report::figures::coverage(
                w,
                h,
                &cal.residuals
                    .iter()
                    .map(|(p, r)| (p.u, p.v, r[0].hypot(r[1])))
                    .collect::<Vec<_>>(),
            ),
        ),
        (
            "residuals",
            fisheye_mocap::report::figures::residual_scatter(
                &cal.residuals
                    .iter()
                    .map(|(_, r)| (r[0], r[1]))
                    .collect::<Vec<_>>(),
            ),
        ),
    ];
    for (name, svg) in figs {
        let p = out.with_extension(format!("{name}.svg"));
        let svg = svg.map_err(anyhow::Error::msg)?;
        std::fs::write(&p, svg).with_context(|| format!("{}: cannot write", p.display()))?;
    }
    println!(
        "{} of {} images used, RMS reprojection error {:.3} px",
        cal.images.iter().filter(|i| i.used).count(),
        images.len(),
        cal.rms_px
    );
    for p in &cal.parameters {
        println!("  {:>5} = {:>12.6} +- {:.6}", p.name, p.value, p.std);
    }
    for i in cal.images.iter().filter(|i| !i.used) {
        println!("  dropped as an outlier: {} ({:.3} px)", i.image, i.rms_px);
    }
    println!(
        "written to {} (and its .coverage.svg, .residuals.svg)",
        out.display()
    );
    Ok(())
}

fn calibrate_extrinsics(
    images: &[PathBuf],
    intrinsics: &std::path::Path,
    pattern: &std::path::Path,
    position: Option<[f64; 3]>,
    sigma_px: f64,
    out: Option<&std::path::Path>,
) -> anyhow::Result<()> {
    use fisheye_mocap::calib::{extrinsics, file::CalibrationFile, LightPattern};
    use fisheye_mocap::camera::LensModel;
    use fisheye_mocap::geometry::RoomPoint;
    anyhow::ensure!(
        sigma_px.is_finite() && sigma_px > 0.0,
        "--sigma-px must be positive"
    );
    let cal = CalibrationFile::read(intrinsics)?;
    let pat = LightPattern::read(pattern)?;
    let mut det = extrinsics::pattern_detector();
    let mut frame = fisheye_mocap::detect::Frame::new();
    let mut obs = Vec::new();
    let mut lens = None;
    for path in images {
        load_frame(path, &mut frame)?;
        let l = lens.get_or_insert_with(|| {
            let (sx, sy) = (
                f64::from(frame.width()) / f64::from(cal.width),
                f64::from(frame.height()) / f64::from(cal.height),
            );
            cal.lens.scaled(sx, sy)
        });
        obs.push(extrinsics::observe(
            &path.display().to_string(),
            &frame,
            l,
            &pat,
            &mut det,
        )?);
    }
    let lens = lens.ok_or_else(|| anyhow::anyhow!("no image"))?;
    let sigma = sigma_px / lens.intrinsics().fx;
    let known = position.map(|p| RoomPoint::new(p[0], p[1], p[2]));
    let (r, ours) = extrinsics::solve(&obs, &pat, known, sigma)?;
    let show = |name: &str, p: &fisheye_mocap::geometry::CameraPose| {
        let a = p.optical_axis();
        let a = a.as_vector();
        println!(
            "{name:<34} centre ({:.4}, {:.4}, {:.4}) m, looking ({:.4}, {:.4}, {:.4})",
            p.centre.0.x, p.centre.0.y, p.centre.0.z, a.x, a.y, a.z
        );
    };
    println!("{} images", r.images);
    show("seed: P3P on triplets, averaged", &r.seed_p3p_average);
    if let Some(k) = &r.known_position {
        show(
            "seed: position known, pseudo-inverse",
            &k.seed_pseudo_inverse,
        );
        println!(
            "{:<34} (that matrix is {:.1e} from a rotation)",
            "", k.seed_orthogonality_error
        );
        show("position known, Kabsch", &k.kabsch);
    }
    show("ours: P3P + Levenberg-Marquardt", &r.ours);
    let s = r.ours_position_sigma_m;
    println!(
        "ours, 1 sigma: position ({:.2}, {:.2}, {:.2}) mm, rotation {:.4} deg; residual per light {:?} deg",
        s[0] * 1e3,
        s[1] * 1e3,
        s[2] * 1e3,
        r.ours_rotation_sigma_deg,
        r.residual_per_light_deg.map(|v| (v * 1e4).round() / 1e4)
    );
    if s.iter().any(|v| *v > 3e-3) || r.ours_rotation_sigma_deg > 0.01 {
        eprintln!("warning: the predicted pose uncertainty exceeds 3 mm or 0.01 deg: the pattern is small in the image; use more images, a larger pattern, or a higher resolution");
    }
    let _ = ours;
    if let Some(out) = out {
        let q = nalgebra::UnitQuaternion::from_rotation_matrix(&r.ours.rot_cam_to_room);
        let c = r.ours.centre.0;
        let text = format!(
            "# Camera pose from {} pattern images (fisheye-mocap calibrate extrinsics).\npose = {{ centre_m = [{:.6}, {:.6}, {:.6}], rotation_wxyz = [{:.8}, {:.8}, {:.8}, {:.8}] }}\n",
            r.images, c.x, c.y, c.z, q.w, q.i, q.j, q.k
        );
        std::fs::write(out, text).with_context(|| format!("{}: cannot write", out.display()))?;
        println!("pose written to {}", out.display());
    }
    Ok(())
}

fn report(
    run: Option<&std::path::Path>,
    truth: Option<&std::path::Path>,
    estimates: &[PathBuf],
    tlog: Option<&std::path::Path>,
    config: Option<&std::path::Path>,
    window: Option<f64>,
    out: Option<&std::path::Path>,
) -> anyhow::Result<()> {
    use fisheye_mocap::report::{self, analysis, inputs};
    let mut input = if let Some(dir) = run {
        report::from_run_dir(dir).map_err(anyhow::Error::msg)?
    } else if let Some(t) = tlog {
        let cfg = match config {
            Some(c) => Some(fisheye_mocap::config::Config::load(c)?),
            None => None,
        };
        let heading = cfg.as_ref().map(|c| c.room.heading_deg).unwrap_or(0.0);
        let origin = cfg
            .as_ref()
            .and_then(|c| c.room.origin)
            .map(|o| (o.lat_deg, o.lon_deg, o.alt_m));
        let (truth, estimates) = inputs::read_tlog(t, heading, origin)?;
        analysis::ReportInput {
            title: format!("Telemetry log {}", t.display()),
            notes: vec![
                "Estimates and truth are timed by the log's receive timestamps: the link's latency is part of the error.".into(),
                "The truth comes from SIM_STATE in degE7 (about 1.1 cm steps in latitude): errors below about 3 mm RMS cannot be resolved from a telemetry log.".into(),
            ],
            truth,
            estimates,
            ..Default::default()
        }
    } else {
        let (Some(t), false) = (truth, estimates.is_empty()) else {
            bail!("give --run DIR, --truth FILE --estimates FILE, or --tlog FILE");
        };
        let names: Vec<String> = estimates.iter().map(|e| e.display().to_string()).collect();
        analysis::ReportInput {
            title: format!("{} against {}", names.join(", "), t.display()),
            truth: inputs::read_truth(t)?,
            ..Default::default()
        }
    };
    // Every --estimates file is one more method (beside a run's or a log's own estimates).
    for e in estimates {
        let name = e
            .file_stem()
            .map(|s| s.to_string_lossy().into_owned())
            .unwrap_or_else(|| "estimates".into());
        input.estimates.extend(inputs::read_estimates(e, &name)?);
    }
    if let Some(c) = config {
        if run.is_none() {
            input.cameras = analysis::cameras_from_config(c).map_err(anyhow::Error::msg)?;
        }
    }
    if let Some(w) = window {
        anyhow::ensure!(
            w.is_finite() && w > 0.0,
            "--window must be a positive number of seconds"
        );
        input.window_s = Some(w);
    }
    let out = out.map(std::path::Path::to_path_buf).unwrap_or_else(|| {
        run.map(|r| r.join("report"))
            .unwrap_or_else(|| PathBuf::from("report"))
    });
    let s = report::build(&input, &out).map_err(anyhow::Error::msg)?;
    for m in &s.methods {
        eprintln!(
            "{}: {} estimates, total RMS {:.2} mm, p95 {:.2} mm",
            m.name,
            m.n,
            m.flight.total.rms * 1e3,
            m.percentiles.p95 * 1e3
        );
    }
    eprintln!("report written to {}", out.join("index.html").display());
    Ok(())
}

fn main() -> ExitCode {
    let cli = Cli::parse();
    let result = match &cli.command {
        Command::Calibrate(CalibrateCommand::Intrinsics {
            images,
            board,
            square,
            model,
            out,
        }) => calibrate_intrinsics(images, *board, *square, *model, out).map(|()| true),
        Command::Calibrate(CalibrateCommand::Extrinsics {
            images,
            intrinsics,
            pattern,
            position,
            sigma_px,
            out,
        }) => calibrate_extrinsics(
            images,
            intrinsics,
            pattern,
            *position,
            *sigma_px,
            out.as_deref(),
        )
        .map(|()| true),
        Command::Calibrate(CalibrateCommand::Refine {
            config,
            data,
            pattern,
            sigma_px,
            out,
        }) => calibrate_refine(config, data, pattern, *sigma_px, out.as_deref()).map(|()| true),
        Command::Calibrate(CalibrateCommand::Noise { images }) => {
            calibrate_noise(images).map(|()| true)
        }
        Command::Calibrate(CalibrateCommand::Import {
            file,
            format,
            camera,
            out,
        }) => calibrate_import(file, *format, camera.as_deref(), out).map(|()| true),
        Command::Check { config } => match load_config(config) {
            Ok(c) => {
                print!("{}", c.describe());
                Ok(true)
            }
            Err(code) => return code,
        },
        Command::Run {
            config,
            dry_run,
            status_every,
        } => {
            init_logging();
            let cfg = match load_config(config) {
                Ok(c) => c,
                Err(code) => return code,
            };
            if !(status_every.is_finite() && *status_every > 0.0) {
                eprintln!("error: --status-every must be a positive number of seconds");
                return ExitCode::from(2);
            }
            let opts = fisheye_mocap::daemon::DaemonOptions {
                dry_run: *dry_run,
                status_interval: std::time::Duration::from_secs_f64(*status_every),
                sent_tap: None,
            };
            match tokio::runtime::Builder::new_multi_thread()
                .enable_all()
                .build()
            {
                Ok(rt) => rt
                    .block_on(fisheye_mocap::daemon::run_until_signal(&cfg, &opts))
                    .map(|()| true),
                Err(e) => Err(e.into()),
            }
        }
        Command::Report {
            run,
            truth,
            estimates,
            tlog,
            config,
            window,
            out,
        } => report(
            run.as_deref(),
            truth.as_deref(),
            estimates,
            tlog.as_deref(),
            config.as_deref(),
            *window,
            out.as_deref(),
        )
        .map(|()| true),
        Command::Replay {
            config,
            data,
            out,
            realtime,
            link,
        } => {
            init_logging();
            let cfg = match load_config(config) {
                Ok(c) => c,
                Err(code) => return code,
            };
            fisheye_mocap::replay::replay_with(
                &cfg,
                data,
                out,
                &fisheye_mocap::replay::ReplayOptions {
                    realtime: *realtime,
                    link: link.clone(),
                },
            )
            .map(|s| {
                eprintln!(
                    "{} frames, {} estimates written to {}{}{}",
                    s.frames,
                    s.estimates,
                    out.display(),
                    if s.unreadable > 0 {
                        format!(", {} unreadable frames skipped", s.unreadable)
                    } else {
                        String::new()
                    },
                    if s.unknown_camera > 0 {
                        format!(", {} frames of unknown cameras skipped", s.unknown_camera)
                    } else {
                        String::new()
                    },
                );
                for why in &s.why {
                    eprintln!("  {why}");
                }
                s.unreadable == 0
            })
        }
        Command::Detect { frames, opts, json } => detect(frames, opts, *json),
        Command::LearnStatic {
            frames,
            opts,
            tolerance,
            out,
            config,
            camera,
        } => learn_static(
            frames,
            opts,
            *tolerance,
            out.as_deref(),
            config.as_deref().zip(camera.as_deref()),
        )
        .map(|()| true),
    };
    match result {
        Ok(true) => ExitCode::SUCCESS,
        Ok(false) => ExitCode::from(1),
        Err(e) => {
            eprintln!("error: {e:#}");
            ExitCode::from(2)
        }
    }
}

//! The `fisheye-mocap` command line: its arguments (clap), and one file per command group.
//! `src/main.rs` only parses and dispatches.
//!
//! * [`calibrate`]: `calibrate intrinsics | extrinsics | refine | noise | import`;
//! * [`detect`]: `detect` and `learn-static`;
//! * [`report`]: the `report` command;
//! * [`run`]: `check`, `run` and `replay`.

pub mod calibrate;
pub mod detect;
pub mod report;
pub mod run;

use std::path::PathBuf;
use std::process::ExitCode;

use clap::{Parser, Subcommand};
use fisheye_mocap::detect::{DetectorParams, Roi, Threshold};

#[derive(Parser)]
#[command(
    name = "fisheye-mocap",
    version,
    about = "Drone positioning from wall-mounted fisheye cameras"
)]
pub struct Cli {
    #[command(subcommand)]
    pub command: Command,
}

#[derive(clap::Args, Clone)]
pub struct DetectOpts {
    /// Fixed threshold (grey level; pixels above it are lit). Default: automatic from the
    /// frame's background and noise.
    #[arg(long)]
    pub threshold: Option<u8>,
    /// Only search this rectangle: x,y,w,h in pixels.
    #[arg(long, value_parser = parse_roi)]
    pub roi: Option<Roi>,
    /// Smallest blob area, pixels.
    #[arg(long, default_value_t = DetectorParams::default().min_area)]
    pub min_area: u32,
    /// Largest blob area, pixels.
    #[arg(long, default_value_t = DetectorParams::default().max_area)]
    pub max_area: u32,
    /// Refine centroids with a 2D Gaussian fit.
    #[arg(long)]
    pub gaussian_fit: bool,
}

impl DetectOpts {
    pub fn params(&self) -> DetectorParams {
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
pub enum CalibrateCommand {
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

pub fn parse_import_format(s: &str) -> Result<fisheye_mocap::calib::import::Format, String> {
    use fisheye_mocap::calib::import::Format;
    match s.to_ascii_lowercase().as_str() {
        "opencv" => Ok(Format::OpenCv),
        "kalibr" => Ok(Format::Kalibr),
        _ => Err(format!("`{s}`: expected opencv or kalibr")),
    }
}

pub fn parse_xyz(s: &str) -> Result<[f64; 3], String> {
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

pub fn parse_board(s: &str) -> Result<(u32, u32), String> {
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
pub enum Command {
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
        /// Also write every estimate to this CSV (the columns `replay` writes, positions to the
        /// last bit), row by row.
        #[arg(long)]
        estimates: Option<PathBuf>,
    },
    /// Run cameras on this host for a fusion node elsewhere: their frames in (the frame stream,
    /// V4L2, or a recording), detection and tracking here, each frame's detections published
    /// over Zenoh (`[zenoh]`); the fusion node runs `run` with these cameras as
    /// `source = "zenoh"`.
    CameraNode {
        #[arg(long)]
        config: PathBuf,
        /// A camera of the config this node runs (repeat for several).
        #[arg(long = "camera", required = true)]
        cameras: Vec<String>,
        /// Play these cameras' frames from a recording (a directory with index.csv) at their
        /// recorded pace instead of the live sources, with their recorded capture times.
        #[arg(long)]
        replay: Option<PathBuf>,
        /// With --replay: start playing at this time (CLOCK_REALTIME, milliseconds since the
        /// Unix epoch), so that several nodes play one recording together.
        #[arg(long, requires = "replay")]
        start_at_unix_ms: Option<u64>,
        /// Listen for frames here instead of the config's `[stream] listen` (several camera
        /// nodes on one host, each with its own port).
        #[arg(long, conflicts_with = "replay")]
        stream_listen: Option<String>,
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
    /// Replay a recorded image sequence (a directory with index.csv) through the pipeline;
    /// with [[vehicles]], each vehicle's estimates to OUT named after it (estimates-NAME.csv).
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
        /// Serve the live view on this address (e.g. 127.0.0.1:8080) while replaying at the
        /// recorded pace; it stays up after the end until Ctrl-C. Beyond loopback the config's
        /// `[ui] token` is required.
        #[arg(long)]
        ui: Option<String>,
        /// Play the recording again and again until Ctrl-C (the CSV holds the first lap).
        #[arg(long = "loop")]
        forever: bool,
        /// Serve VRPN on this address (e.g. 127.0.0.1:3883), a tracker per vehicle, while
        /// replaying at the recorded pace. Beyond loopback the config's `[vrpn] allow_remote`
        /// must be true.
        #[arg(long)]
        vrpn: Option<String>,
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

pub fn parse_roi(s: &str) -> Result<Roi, String> {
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

pub fn load_config(path: &std::path::Path) -> Result<fisheye_mocap::config::Config, ExitCode> {
    fisheye_mocap::config::Config::load(path).map_err(|e| {
        eprintln!("error: {e}");
        ExitCode::from(2)
    })
}

pub fn init_logging() {
    let filter = tracing_subscriber::EnvFilter::try_from_default_env()
        .unwrap_or_else(|_| tracing_subscriber::EnvFilter::new("info"));
    let _ = tracing_subscriber::fmt()
        .with_env_filter(filter)
        .with_writer(std::io::stderr)
        .try_init();
}

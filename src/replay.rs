//! Offline replay: a recorded image sequence through the same stages as the live daemon, as
//! fast as it goes, one CSV row per estimate; or, with [`ReplayOptions::realtime`], at the
//! recorded pace, and with [`ReplayOptions::link`] also into an autopilot through the daemon's
//! own MAVLink link (heartbeat, TIMESYNC, ATTITUDE request, VISION_POSITION_ESTIMATE at the
//! configured rate), so that a recorded flight can be played into PX4 or ArduPilot.
//!
//! Output columns: `capture_us` (frames' capture time), `light_x_m, light_y_m, light_z_m` (the
//! filtered light position in the room frame; the lever arm needs the autopilot's attitude and
//! is not removed here) or, with a constellation, `x_m, y_m, z_m` (the centre of gravity), `vx,
//! vy, vz` (m/s), the position covariance's upper triangle `cxx, cxy, cxz, cyy, cyz, czz`
//! (m^2), `cameras` (rays used); with a constellation the attitude `qw, qx, qy, qz` (body FRD ->
//! room), its covariance `theta_cxx .. theta_czz` (rad^2, the small rotation on the left in the
//! room frame) and `roll_deg, pitch_deg, yaw_deg` as the link sends them (NED)
//! ([`crate::report::inputs::EstimateCsv`]); then `rms_residual_deg` (the raw fix's or pose's
//! ray residual), `reset_counter` (as the link would send it, by the link's own output policy
//! [`crate::link::output`]: incremented when the filter restarts or the capture times of two
//! estimates are further apart than the link's `lost_timeout_ms`, once something was sent) and
//! `latency_us` (wall clock from the frame being in memory to its estimate, i.e. the pipeline's
//! own cost on this machine; decoding the image file is not counted) and `sent` (1 when the
//! link's output policy would send it, 0 when it would hold it back as more uncertain than its
//! `max_sigma_m`). With `[[vehicles]]`, a CSV per vehicle (`estimates-NAME.csv` beside `out`),
//! each with its own link's policy; `--vrpn` serves them to VRPN clients as they are made.

use std::fmt::Write as _;
use std::path::Path;
use std::time::{Duration, Instant};

use tokio::sync::watch;

use crate::clock;
use crate::config::Config;
use crate::detect::Frame;
use crate::fusion::OutgoingEstimate;
use crate::link::output::{Decision, Output, OutputPolicy};
use crate::link::settings::TimestampSource;
use crate::pipeline::{CameraStage, FusedEstimate, Vehicles};
use crate::report::inputs::{per_vehicle_path, EstimateCsv};
use crate::source::{load_frame, sequence};

/// What a replay did.
#[derive(Debug, Clone, Default)]
pub struct ReplaySummary {
    pub frames: usize,
    pub unreadable: usize,
    pub unknown_camera: usize,
    pub estimates: usize,
    /// Why cameras gave no ray and groups no estimate, when they mostly did not: one line per
    /// camera that lacked rays in most frames, then the fusion's reasons (empty when fine).
    pub why: Vec<String>,
    /// Each vehicle's CSV (one, `out` itself, without `[[vehicles]]`).
    pub written: Vec<Written>,
}

/// One vehicle's estimates CSV of a replay.
#[derive(Debug, Clone)]
pub struct Written {
    pub path: std::path::PathBuf,
    /// Its rows (the first lap's estimates).
    pub rows: usize,
    /// Of them, those its link would have held back (`sent` 0: more uncertain than the link's
    /// `max_sigma_m`).
    pub held_back: usize,
}

/// How to replay.
#[derive(Debug, Clone, Default)]
pub struct ReplayOptions {
    /// Play the frames at their recorded pace (capture-time differences, wall clock).
    pub realtime: bool,
    /// Also send the estimates to this MAVLink address (the config's `[link]` otherwise).
    pub link: Option<String>,
    /// Serve the live view while replaying (at the recorded pace); it stays up after the end
    /// until Ctrl-C.
    pub ui: Option<crate::ui::UiSettings>,
    /// Play the recording again and again (capture times shifted by its length each lap), until
    /// stopped.
    pub forever: bool,
    /// Serve VRPN (a tracker per vehicle, as the daemon's `[vrpn]`) while replaying at the
    /// recorded pace: Crazyswarm2, ROS 2 or a script read a recorded flight as they read a live
    /// one.
    pub vrpn: Option<crate::vrpn::VrpnSettings>,
}

/// Why a replay could not run.
#[derive(Debug, thiserror::Error)]
pub enum ReplayError {
    #[error(transparent)]
    Index(#[from] sequence::IndexError),
    #[error("--link {address}: {source}")]
    Link {
        address: String,
        #[source]
        source: crate::link::address::AddressError,
    },
    #[error(transparent)]
    Key(#[from] crate::link::task::KeyError),
    #[error("the link's runtime: {0}")]
    Runtime(#[source] std::io::Error),
    #[error(transparent)]
    Stages(#[from] crate::config::SetupError),
    #[error(transparent)]
    Ui(#[from] crate::ui::UiError),
    #[error("{path}: cannot write: {source}")]
    Write {
        path: std::path::PathBuf,
        #[source]
        source: std::io::Error,
    },
    #[error(transparent)]
    Net(#[from] crate::net::NetError),
    #[error("a camera node needs a [zenoh] section in the config")]
    NoZenoh,
    #[error("--camera {name}: the config has no such camera")]
    NoSuchCamera { name: String },
    #[error("--link: the config has [[vehicles]], each with its own link, and --link names one address; replay a fleet without --link (its estimates go to one CSV per vehicle, and to VRPN with --vrpn)")]
    FleetLink,
    #[error(transparent)]
    FleetMembers(#[from] crate::pipeline::FleetError),
    #[error(transparent)]
    Vrpn(#[from] crate::vrpn::VrpnError),
}

/// Replays `data` (a directory with `index.csv`) as fast as it goes and writes the estimates
/// to `out` (with `[[vehicles]]`, each vehicle's to `out` named after it: `estimates-NAME.csv`,
/// [`crate::report::inputs::per_vehicle_path`]).
pub fn replay(cfg: &Config, data: &Path, out: &Path) -> Result<ReplaySummary, ReplayError> {
    replay_with(cfg, data, out, &ReplayOptions::default())
}

/// [`replay`] with options.
pub fn replay_with(
    cfg: &Config,
    data: &Path,
    out: &Path,
    opts: &ReplayOptions,
) -> Result<ReplaySummary, ReplayError> {
    if cfg.is_fleet() && opts.link.is_some() {
        return Err(ReplayError::FleetLink);
    }
    let index = sequence::read_index(data)?;
    let entries = cfg.vehicle_entries();
    // The link, the live view and the VRPN server, on a runtime of their own; each is fed the
    // newest estimate of its vehicle as the daemon's are.
    let rt = if opts.link.is_some() || opts.ui.is_some() || opts.vrpn.is_some() {
        Some(
            tokio::runtime::Builder::new_multi_thread()
                .worker_threads(1)
                .enable_all()
                .build()
                .map_err(ReplayError::Runtime)?,
        )
    } else {
        None
    };
    let (stop_tx, stop_rx) = watch::channel(false);
    let (est_txs, est_rxs): (Vec<_>, Vec<_>) = entries
        .iter()
        .map(|_| watch::channel::<Option<OutgoingEstimate>>(None))
        .unzip();
    let mut tasks = Vec::new();
    let mut link_stats = None;
    if let (Some(address), Some(rt), Some(est_rx)) = (&opts.link, &rt, est_rxs.first()) {
        let mut c = cfg.clone();
        c.link.address = address.clone();
        crate::link::address::validate(address).map_err(|source| ReplayError::Link {
            address: address.clone(),
            source,
        })?;
        let task = crate::link::LinkTask::new(&c.link_setup(), false)?;
        link_stats = Some(task.stats.clone());
        tasks.push(rt.spawn(task.run(est_rx.clone(), stop_rx.clone())));
    }
    if let (Some(settings), Some(rt)) = (&opts.vrpn, &rt) {
        let server = rt.block_on(crate::vrpn::VrpnServer::bind(settings))?;
        if let Some(a) = server.local_addr() {
            eprintln!("VRPN server: {a}");
        }
        let trackers: Vec<crate::vrpn::Tracker> = entries
            .iter()
            .zip(&est_rxs)
            .map(|(e, rx)| (e.vehicle.name().to_owned(), rx.clone()))
            .collect();
        tasks.push(rt.spawn(server.run(trackers, stop_rx.clone())));
    }
    let setup = cfg.pipeline_setup()?;
    let mut stages = CameraStage::all(&setup);
    let mut fusion = Vehicles::new(&setup, cfg.fleet_members()?)?;
    let mut view = None;
    if let (Some(settings), Some(rt)) = (&opts.ui, &rt) {
        let hub = crate::ui::UiHub::new(&stages, &setup, cfg.room.heading_deg);
        if let Some(stats) = &link_stats {
            hub.set_link(stats.clone());
        }
        if cfg.is_fleet() {
            // No links in a fleet's replay: each vehicle's row shows its estimates alone.
            let vehicles: Vec<_> = entries
                .iter()
                .map(|e| (e.vehicle.name().to_owned(), Default::default()))
                .collect();
            hub.set_vehicles(&vehicles);
        }
        let bound = rt.block_on(crate::ui::bind(settings, hub.clone()))?;
        let address = bound.address;
        eprintln!("live view: http://{address}/");
        tasks.push(rt.spawn(bound.serve(stop_rx.clone())));
        view = Some((hub, address));
    }
    let hub = view.as_ref().map(|(h, _)| h.clone());
    let paced = opts.realtime || hub.is_some() || opts.vrpn.is_some();
    let live = paced || link_stats.is_some();
    let wall0 = Instant::now();
    let t0 = index.iter().map(|e| e.timestamp_us).min().unwrap_or(0);
    let t1 = index.iter().map(|e| e.timestamp_us).max().unwrap_or(0);
    // One lap's length: the recording's span and one frame interval more.
    let interval = index
        .windows(2)
        .filter_map(|w| w[1].timestamp_us.checked_sub(w[0].timestamp_us))
        .filter(|d| *d > 0)
        .min()
        .unwrap_or(33_333);
    let lap_us = t1 - t0 + interval;
    let mut frame = Frame::new();
    let mut s = ReplaySummary::default();
    let mut csvs: Vec<VehicleCsv> = entries
        .iter()
        .map(|e| VehicleCsv::new(cfg, e, if cfg.is_fleet() { Some(out) } else { None }))
        .collect();
    let mut lap = 0u64;
    loop {
        let shift = lap * lap_us;
        for e in &index {
            let Some(stage) = stages.iter_mut().find(|st| st.id == e.camera) else {
                s.unknown_camera += 1;
                continue;
            };
            if !load_entry(e, shift, &mut frame, &mut s) {
                continue;
            }
            if paced {
                let due = wall0 + Duration::from_micros(frame.timestamp_us.saturating_sub(t0));
                if let Some(wait) = due.checked_duration_since(Instant::now()) {
                    std::thread::sleep(wait);
                }
            }
            // Live, the link judges staleness on the local clock, as the daemon's does.
            let now = if live {
                clock::now_us()
            } else {
                frame.timestamp_us
            };
            let in_memory = Instant::now();
            let o = stage.process(&frame, now);
            // Each vehicle's estimate out as soon as it is made, as the daemon's fusion thread
            // hands them to the links.
            fusion.push_each(o.clone(), now, &mut |i, f| {
                if let Some(tx) = est_txs.get(i) {
                    tx.send_replace(Some(f.estimate));
                }
                if let Some(h) = &hub {
                    h.vehicle_estimate(i, &f.estimate, now);
                }
                let latency_us = in_memory.elapsed().as_secs_f64() * 1e6;
                s.estimates += 1;
                if let Some(c) = csvs.get_mut(i) {
                    // A looping replay writes its first lap only.
                    c.add(&f, latency_us, lap == 0);
                }
            });
            // After the estimates and their latency: the view never adds to them.
            if let Some(h) = &hub {
                h.camera_frame(stage, &frame, &o, now);
            }
        }
        lap += 1;
        if !opts.forever {
            break;
        }
    }
    // Say why, when frames went in and (almost) nothing came out.
    for st in &stages {
        if let Some(why) = st.stats.why_no_ray(&Default::default()) {
            s.why.push(format!("camera {}: {why}", st.name));
        }
    }
    for (i, c) in csvs.iter().enumerate() {
        if s.frames > 0 && c.rows * 2 < s.frames / stages.len().max(1) {
            if let Some(f) = fusion.fuser(i) {
                let who = if cfg.is_fleet() {
                    format!("fusion ({})", c.name)
                } else {
                    "fusion".into()
                };
                s.why.push(format!(
                    "{who}: {}",
                    f.stats.why_no_estimate(&Default::default())
                ));
            }
        }
    }
    if let Some((_, address)) = &view {
        eprintln!("replay finished; the live view stays up at http://{address}/ until Ctrl-C");
        if let Some(rt) = &rt {
            let _ = rt.block_on(tokio::signal::ctrl_c());
        }
    }
    if let Some(rt) = rt {
        // Let the last estimate go out, then stop the link, the view and the server cleanly.
        std::thread::sleep(Duration::from_millis(100));
        let _ = stop_tx.send(true);
        for handle in tasks {
            let _ =
                rt.block_on(async { tokio::time::timeout(Duration::from_secs(2), handle).await });
        }
        rt.shutdown_timeout(Duration::from_secs(1));
    }
    for c in csvs {
        let path = c.path.unwrap_or_else(|| out.to_owned());
        std::fs::write(&path, c.text).map_err(|source| ReplayError::Write {
            path: path.clone(),
            source,
        })?;
        s.written.push(Written {
            path,
            rows: c.rows,
            held_back: c.held_back,
        });
    }
    Ok(s)
}

/// One vehicle's estimates CSV as the replay writes it, with the reset counter as its live
/// link would send it: the same output policy, judged in capture time (an estimate is made at
/// its capture time, and the silence between two estimates is what the link's ticks would
/// see).
struct VehicleCsv {
    name: String,
    /// Where it goes: `None` for the replay's `out` itself (one vehicle).
    path: Option<std::path::PathBuf>,
    columns: EstimateCsv,
    policy: OutputPolicy,
    output: Output,
    previous: Option<OutgoingEstimate>,
    text: String,
    rows: usize,
    /// Rows the link would not have sent (more uncertain than its `max_sigma_m`).
    held_back: usize,
}

impl VehicleCsv {
    fn new(cfg: &Config, e: &crate::config::VehicleEntry, fleet_out: Option<&Path>) -> Self {
        let columns = EstimateCsv::of_vehicle(cfg, &e.vehicle);
        let text = format!(
            "{},rms_residual_deg,reset_counter,latency_us,sent\n",
            columns.columns()
        );
        Self {
            name: e.vehicle.name().to_owned(),
            path: fleet_out.map(|out| per_vehicle_path(out, e.vehicle.name())),
            columns,
            policy: OutputPolicy {
                lost_timeout_us: e.link.lost_timeout_ms.saturating_mul(1000),
                max_sigma_m: e.link.max_sigma_m,
                timestamps: TimestampSource::Source,
            },
            output: Output::default(),
            previous: None,
            text,
            rows: 0,
            held_back: 0,
        }
    }

    /// An estimate: judged by the output policy always, written when `write`.
    fn add(&mut self, f: &FusedEstimate, latency_us: f64, write: bool) {
        let est = f.estimate;
        let at_capture = OutgoingEstimate {
            made_us: est.capture_us,
            ..est
        };
        if let Some(p) = &self.previous {
            self.output.decide(&self.policy, Some(p), est.capture_us);
        }
        let (reset, sent) =
            match self
                .output
                .decide(&self.policy, Some(&at_capture), est.capture_us)
            {
                Decision::Send { reset_counter, .. } => {
                    self.output.sent();
                    (reset_counter, true)
                }
                _ => (self.output.reset_counter(), false),
            };
        self.previous = Some(at_capture);
        if !write {
            return;
        }
        self.rows += 1;
        self.held_back += usize::from(!sent);
        let _ = writeln!(
            self.text,
            "{},{:.5},{reset},{latency_us:.1},{}",
            self.columns.fields(&est),
            f.raw().map_or(f64::NAN, |r| r.rms_residual_deg),
            u8::from(sent)
        );
    }
}

/// Loads index entry `e` into `frame`, its capture time shifted by `shift_us`, counting it in
/// `s` (as unreadable, with a warning, when the file cannot be read: false then).
fn load_entry(
    e: &sequence::IndexEntry,
    shift_us: u64,
    frame: &mut Frame,
    s: &mut ReplaySummary,
) -> bool {
    if let Err(err) = load_frame(&e.file, frame) {
        tracing::warn!("{err}");
        s.unreadable += 1;
        return false;
    }
    frame.camera = e.camera;
    frame.seq = e.seq;
    frame.timestamp_us = e.timestamp_us + shift_us;
    s.frames += 1;
    true
}

/// A camera node playing a recording skips a frame due longer ago than this (it was not
/// running then).
const MISSED_AFTER: Duration = Duration::from_millis(50);

/// A camera node playing a recording (`camera-node --replay`): the frames of `cameras` in
/// `data`, at their recorded pace from `start_at_unix_ms` (CLOCK_REALTIME; now without it),
/// through the same stages as [`replay`], each frame's detections published over Zenoh with
/// their recorded capture times (the source time base). Several nodes started at one time play
/// one recording together, as its cameras did.
pub fn publish_recording(
    cfg: &Config,
    data: &Path,
    cameras: &[String],
    start_at_unix_ms: Option<u64>,
) -> Result<ReplaySummary, ReplayError> {
    use crate::net::{CameraPublisher, TimeBase};
    let index = sequence::read_index(data)?;
    let z = cfg.zenoh.as_ref().ok_or(ReplayError::NoZenoh)?;
    for name in cameras {
        if !cfg.cameras.iter().any(|c| &c.name == name) {
            return Err(ReplayError::NoSuchCamera { name: name.clone() });
        }
    }
    let setup = cfg.pipeline_setup()?;
    let mut stages: Vec<CameraStage> = CameraStage::all(&setup)
        .into_iter()
        .filter(|s| cameras.contains(&s.name))
        .collect();
    let rt = tokio::runtime::Builder::new_multi_thread()
        .worker_threads(1)
        .enable_all()
        .build()
        .map_err(ReplayError::Runtime)?;
    let session = rt.block_on(crate::net::open(z, false))?;
    let mut publishers = Vec::new();
    for st in &stages {
        publishers.push(rt.block_on(CameraPublisher::declare(
            &session,
            &z.rig,
            &st.name,
            TimeBase::Source,
        ))?);
    }
    // The recording's start on this process's clock: `start_at_unix_ms`, which may have passed
    // (a node restarted to join the others where they are: the frames it missed are skipped,
    // as a live camera's are while it is off).
    let wall0 = match start_at_unix_ms {
        Some(ms) => {
            let ahead_us = ms as i64 * 1000 - clock::realtime_us();
            if ahead_us >= 0 {
                Instant::now() + Duration::from_micros(ahead_us as u64)
            } else {
                Instant::now()
                    .checked_sub(Duration::from_micros(ahead_us.unsigned_abs()))
                    .unwrap_or_else(Instant::now)
            }
        }
        None => Instant::now(),
    };
    // The whole recording's start, so that nodes playing different cameras keep in step.
    let t0 = index.iter().map(|e| e.timestamp_us).min().unwrap_or(0);
    let mut frame = Frame::new();
    let mut s = ReplaySummary::default();
    for e in &index {
        let Some(k) = stages.iter().position(|st| st.id == e.camera) else {
            continue;
        };
        let due = wall0 + Duration::from_micros(e.timestamp_us.saturating_sub(t0));
        match due.checked_duration_since(Instant::now()) {
            Some(wait) => std::thread::sleep(wait),
            None if Instant::now().duration_since(due) > MISSED_AFTER => continue,
            None => {}
        }
        if !load_entry(e, 0, &mut frame, &mut s) {
            continue;
        }
        let d = stages[k].detect(&frame);
        if let Err(err) = publishers[k].publish(&d) {
            tracing::warn!(camera = %stages[k].name, "{err}");
        }
    }
    // Let the last messages leave before the session (and the liveliness tokens) go.
    std::thread::sleep(Duration::from_millis(200));
    drop(publishers);
    let _ =
        rt.block_on(async { tokio::time::timeout(Duration::from_secs(2), session.close()).await });
    rt.shutdown_timeout(Duration::from_secs(1));
    Ok(s)
}

//! The live daemon: frame stream in, MAVLink out.
//!
//! * the frame-stream listener (tokio; TCP, or a Unix socket with `listen = "unix:PATH"`)
//!   reads frames and hands each to its camera's worker
//!   through a bounded queue of two (a full queue drops the frame and counts it: a slow camera
//!   never stalls the others);
//! * one detection thread per camera ([`CameraStage`]): CPU work off the async reactor;
//! * one fusion thread ([`Vehicles`]: a `Fuser`, or with `[[vehicles]]` a `Fleet` sharing each
//!   camera's blobs out among the vehicles) turns observations into estimates and replaces each
//!   vehicle's newest in its watch channel;
//! * a link task per vehicle ([`LinkTask`]) sends its newest estimate at its rate: a slow or
//!   absent link never back-pressures the cameras or the other vehicles;
//! * a status line every few seconds; clean shutdown on SIGINT/SIGTERM.
//!
//! As a camera node (`fisheye-mocap camera-node`, [`DaemonOptions::camera_node`]) it runs only
//! its own cameras' sources and stages and publishes their detections over Zenoh; as the fusion
//! node it takes the `source = "zenoh"` cameras' detections from there (`remote.rs`).
//!
//! Files: `stream_in.rs` (the listener, connections, stream limits, acknowledgements),
//! `devices.rs` (V4L2 cameras), `remote.rs` (cameras on camera nodes), `status.rs` (the status
//! line); this one starts and stops it all.

use std::collections::HashMap;
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::mpsc::{sync_channel, Receiver, Sender, SyncSender, TrySendError};
use std::sync::{Arc, Mutex};
use std::time::Duration;

use tokio::net::TcpListener;
use tokio::sync::{mpsc, watch};

use crate::clock;
use crate::config::Config;
use crate::detect::Frame;
use crate::fusion::Observation;
use crate::fusion::OutgoingEstimate;
use crate::link::{LinkStats, LinkTask};
use crate::pipeline::{CameraStage, CameraStats, FusionStats, MemberStats, Vehicles};
use crate::ui::UiHub;
use crate::BoxedFuture;

mod devices;
mod remote;
mod status;
mod stream_in;

pub use remote::{
    receive as receive_remote, RemoteReceiver, RemoteStatus, CAPTURE_MAX_AGE_US, CLOCK_MAX_AGE,
};

use devices::spawn_device;
use status::{fleet_status_line, node_status_line, status_line, StatusMemory};
pub use stream_in::Listening;
use stream_in::{bind_unix, send_ack, serve_connection, Listener, StreamLimits};

/// Options of a live run.
#[derive(Debug, Clone)]
pub struct DaemonOptions {
    /// Print the messages instead of sending them.
    pub dry_run: bool,
    pub status_interval: Duration,
    /// Every vision message each vehicle's link writes, as written (the SITL harness records
    /// them): tap `k` for vehicle `k`; vehicles beyond the taps are not tapped.
    pub sent_taps: Vec<std::sync::mpsc::Sender<crate::link::SentVision>>,
    /// Run as a camera node for these cameras (names in the config): their sources and stages
    /// only, their detections published over Zenoh; no fusion, no link.
    pub camera_node: Option<Vec<String>>,
    /// Write every estimate the fuser makes to this CSV (the columns `replay` writes first).
    pub estimates_csv: Option<std::path::PathBuf>,
}

impl Default for DaemonOptions {
    fn default() -> Self {
        Self {
            dry_run: false,
            status_interval: Duration::from_secs(5),
            sent_taps: Vec::new(),
            camera_node: None,
            estimates_csv: None,
        }
    }
}

struct Job {
    frame: Frame,
    arrival_us: u64,
    ack: Option<mpsc::Sender<(u32, u64)>>,
    recycle: Sender<Frame>,
}

/// One camera's state for the status line.
#[derive(Debug, Clone, Default)]
pub struct CameraStatus {
    pub name: String,
    pub stats: CameraStats,
    /// The last frame gave a ray.
    pub tracked: bool,
    /// When its last frame was processed (our clock, us; 0: never).
    pub last_frame_us: u64,
}

/// A camera whose last frame is older than this is reported as silent, microseconds.
const CAMERA_SILENT_US: u64 = 1_000_000;

/// Shared counters for the status line.
#[derive(Default)]
pub struct DaemonStats {
    pub cameras: Mutex<Vec<CameraStatus>>,
    pub fusion: Mutex<FusionStats>,
    pub frames_dropped: AtomicU64,
    pub observations_dropped: AtomicU64,
    pub bad_connections: AtomicU64,
    /// Connections refused because `stream.max_connections` were open.
    pub refused_connections: AtomicU64,
    /// Frames of camera ids the config does not have (read and discarded).
    pub frames_unknown_camera: AtomicU64,
    /// Acknowledgements dropped because their sender did not read them.
    pub acks_dropped: AtomicU64,
    /// The fusion thread is running.
    pub fusion_alive: std::sync::atomic::AtomicBool,
    /// Times the fuser panicked and was started afresh.
    pub fusion_restarts: AtomicU64,
    /// Cameras on camera nodes (the fusion node's view of them).
    pub remote: Mutex<Vec<RemoteStatus>>,
    /// A camera node: detections published, and publications that failed.
    pub published: AtomicU64,
    pub publish_failed: AtomicU64,
    /// With `[[vehicles]]`: each vehicle's tracking, for the status line.
    pub vehicles: Mutex<Vec<VehicleStatus>>,
}

/// One vehicle of several: its tracking counters, and whether its identity is lost.
#[derive(Debug, Clone, Default)]
pub struct VehicleStatus {
    pub name: String,
    pub tracking: MemberStats,
    pub identity_lost: bool,
}

impl DaemonStats {
    /// A camera's counters after a frame (local, or a camera node's message), for the status
    /// line: whether it gave a ray, and when (our clock, us).
    fn camera_processed(&self, stage: &CameraStage, tracked: bool, now_us: u64) {
        if let Ok(mut c) = self.cameras.lock() {
            if let Some(slot) = c.get_mut(stage.index) {
                slot.stats = stage.stats.clone();
                slot.tracked = tracked;
                slot.last_frame_us = now_us;
            }
        }
    }
}

/// Why the daemon could not start.
#[derive(Debug, thiserror::Error)]
pub enum DaemonError {
    #[error(transparent)]
    Stages(#[from] crate::config::SetupError),
    #[error("stream.listen {listen}: {what}: {source}")]
    Listen {
        listen: String,
        what: &'static str,
        #[source]
        source: std::io::Error,
    },
    #[error("stream.listen {listen}: {what}")]
    Occupied { listen: String, what: &'static str },
    #[error("cannot start a worker thread: {0}")]
    Thread(#[from] std::io::Error),
    #[error(transparent)]
    Key(#[from] crate::link::task::KeyError),
    #[error("camera {camera}: {message}")]
    Device { camera: String, message: String },
    #[error(transparent)]
    Ui(#[from] crate::ui::UiError),
    #[error(transparent)]
    Vrpn(#[from] crate::vrpn::VrpnError),
    #[error(transparent)]
    Net(#[from] crate::net::NetError),
    #[error("--camera {name}: the config has no such camera (it has {have})")]
    NoSuchCamera { name: String, have: String },
    #[error("cameras on camera nodes, or a camera node, need a [zenoh] section")]
    NoZenoh,
    #[error(transparent)]
    Fleet(#[from] crate::pipeline::FleetError),
    #[error("{path}: cannot write the estimates: {source}")]
    Estimates {
        path: std::path::PathBuf,
        #[source]
        source: std::io::Error,
    },
}

/// A running daemon.
pub struct Daemon {
    pub stats: Arc<DaemonStats>,
    /// The (first) vehicle's link.
    pub link: Arc<LinkStats>,
    /// Every vehicle's link, by its name (one entry without `[[vehicles]]`).
    pub links: Vec<(String, Arc<LinkStats>)>,
    pub listening: Listening,
    /// Where the live view is served, when `[ui]` is set.
    pub ui_address: Option<std::net::SocketAddr>,
    /// Where the VRPN server listens (TCP and UDP), when `[vrpn]` is set.
    pub vrpn_address: Option<std::net::SocketAddr>,
    /// The VRPN server's counters, when `[vrpn]` is set.
    pub vrpn: Option<Arc<crate::vrpn::VrpnStats>>,
    /// What [`Daemon::stop`] ends: a [`Running`], behind `Any` so that a crate dropping a
    /// `Daemon` calls its drop through a vtable compiled here rather than compiling the drop of
    /// every task, thread and Zenoh session itself.
    running: Box<dyn std::any::Any + Send + Sync>,
}

/// The daemon's stages, as [`Daemon::stop`] ends them.
struct Running {
    shutdown: watch::Sender<bool>,
    capture_stop: Arc<std::sync::atomic::AtomicBool>,
    zenoh: Option<zenoh::Session>,
    tasks: Vec<tokio::task::JoinHandle<()>>,
    threads: Vec<std::thread::JoinHandle<()>>,
}

impl Daemon {
    /// Starts every stage on the current tokio runtime.
    pub fn start<'a>(
        cfg: &'a Config,
        opts: &'a DaemonOptions,
    ) -> BoxedFuture<'a, Result<Daemon, DaemonError>> {
        Box::pin(Self::start_here(cfg, opts))
    }

    async fn start_here(cfg: &Config, opts: &DaemonOptions) -> Result<Daemon, DaemonError> {
        let setup = cfg.pipeline_setup()?;
        let all = CameraStage::all(&setup);
        let node = opts.camera_node.as_ref();
        if let Some(names) = node {
            for name in names {
                if !cfg.cameras.iter().any(|c| &c.name == name) {
                    return Err(DaemonError::NoSuchCamera {
                        name: name.clone(),
                        have: cfg
                            .cameras
                            .iter()
                            .map(|c| c.name.as_str())
                            .collect::<Vec<_>>()
                            .join(", "),
                    });
                }
            }
        }
        let stats = Arc::new(DaemonStats::default());
        if let Ok(mut c) = stats.cameras.lock() {
            *c = all
                .iter()
                .map(|s| CameraStatus {
                    name: s.name.clone(),
                    ..CameraStatus::default()
                })
                .collect();
        }
        // Which cameras run here, and which come from camera nodes.
        let (mut stages, mut remote_stages) = (Vec::new(), Vec::new());
        for stage in all {
            let c = &cfg.cameras[stage.index];
            match node {
                Some(names) if names.contains(&c.name) => stages.push(stage),
                Some(_) => {}
                None if c.source == crate::config::CameraSource::Zenoh => remote_stages.push(stage),
                None => stages.push(stage),
            }
        }
        let zenoh = if node.is_some() || !remote_stages.is_empty() {
            let z = cfg.zenoh.as_ref().ok_or(DaemonError::NoZenoh)?;
            Some((crate::net::open(z, node.is_none()).await?, z.clone()))
        } else {
            None
        };
        if let Ok(mut r) = stats.remote.lock() {
            *r = remote_stages
                .iter()
                .map(|s| RemoteStatus {
                    camera: s.index,
                    name: s.name.clone(),
                    ..RemoteStatus::default()
                })
                .collect();
        }
        let (shutdown, shutdown_rx) = watch::channel(false);
        // A watch channel of estimates per vehicle: the fusion thread replaces the newest, its
        // link and the VRPN server read it.
        let entries = cfg.vehicle_entries();
        let (est_txs, est_rxs): (Vec<_>, Vec<_>) = entries
            .iter()
            .map(|_| watch::channel::<Option<OutgoingEstimate>>(None))
            .unzip();
        let members = cfg.fleet_members()?;
        if let Ok(mut v) = stats.vehicles.lock() {
            *v = members
                .iter()
                .map(|m| VehicleStatus {
                    name: m.name.clone(),
                    ..VehicleStatus::default()
                })
                .collect();
        }
        // The live view binds first, so that a busy port is an error before anything runs.
        let ui = match &cfg.ui {
            Some(settings) if node.is_none() => {
                let all = stages.iter().chain(remote_stages.iter());
                let hub = crate::ui::UiHub::new(all, &setup, cfg.room.heading_deg);
                Some((crate::ui::bind(settings, hub.clone()).await?, hub))
            }
            _ => None,
        };
        let hub = ui.as_ref().map(|(_, h)| h.clone());
        // The VRPN server binds before anything runs too (on the fusion host only).
        let vrpn = match &cfg.vrpn {
            Some(settings) if node.is_none() => {
                Some(crate::vrpn::VrpnServer::bind(settings).await?)
            }
            _ => None,
        };
        let vrpn_address = vrpn.as_ref().and_then(|v| v.local_addr());
        let vrpn_stats = vrpn.as_ref().map(|v| v.stats.clone());

        // Fusion thread (not on a camera node).
        let (obs_tx, obs_rx) = sync_channel::<Observation>(256);
        let mut attitude_feeds = vec![None; entries.len()];
        let mut threads = Vec::new();
        if node.is_none() {
            // One CSV per vehicle: `estimates.csv`, or with several `estimates-NAME.csv`.
            let mut csvs = Vec::new();
            if let Some(path) = &opts.estimates_csv {
                for e in &entries {
                    let p = if members.is_empty() {
                        path.clone()
                    } else {
                        crate::report::inputs::per_vehicle_path(path, e.vehicle.name())
                    };
                    csvs.push(EstimatesCsv::create(&p, cfg, &e.vehicle)?);
                }
            }
            // Built here, so that what a fleet refuses is an error before anything runs.
            let mut fusion = Vehicles::new(&setup, members)?;
            // Each vehicle with a constellation: the autopilot's ATTITUDE from its own link,
            // for position-only fixes when no pose can be solved.
            for (k, e) in entries.iter().enumerate() {
                if e.vehicle.lights_frd_m.is_some() {
                    let feed = Arc::new(crate::fusion::external_attitude::AttitudeFeed::new());
                    fusion.use_autopilot_attitude(k, feed.clone());
                    attitude_feeds[k] = Some(feed);
                }
            }
            let fstats = stats.clone();
            stats.fusion_alive.store(true, Ordering::Relaxed);
            threads.push(std::thread::Builder::new().name("fusion".into()).spawn({
                let hub = hub.clone();
                move || fusion_worker(fusion, obs_rx, est_txs, fstats, hub, csvs)
            })?);
        } else {
            drop(obs_rx);
        }

        // Camera threads: to the fusion thread, or published from a camera node.
        let capture_stop = Arc::new(std::sync::atomic::AtomicBool::new(false));
        let mut queues: HashMap<u32, SyncSender<Job>> = HashMap::new();
        for mut stage in stages {
            let out = match &zenoh {
                Some((session, z)) if node.is_some() => {
                    let base = crate::net::TimeBase::from(z.time_base);
                    StageOut::Publish(
                        crate::net::CameraPublisher::declare(session, &z.rig, &stage.name, base)
                            .await?,
                    )
                }
                _ => StageOut::Fusion(obs_tx.clone()),
            };
            let (tx, rx) = sync_channel::<Job>(2);
            queues.insert(stage.id, tx);
            let st = stats.clone();
            let hub = hub.clone();
            threads.push(
                std::thread::Builder::new()
                    .name(format!("camera-{}", stage.name))
                    .spawn(move || {
                        camera_worker(&mut stage, rx, out, st, hub);
                    })?,
            );
        }

        // Cameras on camera nodes.
        let mut tasks = Vec::new();
        if let (Some((session, z)), false) = (&zenoh, remote_stages.is_empty()) {
            tasks.push(tokio::spawn(remote::run(
                session.clone(),
                z.clone(),
                remote_stages,
                obs_tx.clone(),
                stats.clone(),
                hub.clone(),
                shutdown_rx.clone(),
            )));
        }
        drop(obs_tx);

        // V4L2 cameras feed their queues directly.
        for c in cfg.cameras.iter().filter(|c| c.device.is_some()) {
            let Some(q) = queues.get(&c.id) else { continue };
            threads.push(spawn_device(
                c,
                q.clone(),
                stats.clone(),
                capture_stop.clone(),
            )?);
        }

        // Frame stream.
        let ack = cfg.stream.ack;
        let limits = Arc::new(StreamLimits {
            sizes: cfg
                .cameras
                .iter()
                .map(|c| (c.id, (c.width, c.height)))
                .collect(),
            frame_timeout: Duration::from_millis(cfg.stream.frame_timeout_ms),
            idle_timeout: Duration::from_secs(cfg.stream.idle_timeout_s),
        });
        let slots = Arc::new(tokio::sync::Semaphore::new(cfg.stream.max_connections));
        let max_connections = cfg.stream.max_connections;
        let qs = Arc::new(queues);
        let sst = stats.clone();
        let mut sd = shutdown_rx.clone();
        let listener = if let Some(path) = cfg.stream.listen.strip_prefix("unix:") {
            let path = std::path::PathBuf::from(path);
            Listener::Unix(bind_unix(&path)?, path)
        } else {
            Listener::Tcp(
                TcpListener::bind(&cfg.stream.listen)
                    .await
                    .map_err(|source| DaemonError::Listen {
                        listen: cfg.stream.listen.clone(),
                        what: "cannot listen",
                        source,
                    })?,
            )
        };
        let listening = listener.listening().map_err(|source| DaemonError::Listen {
            listen: cfg.stream.listen.clone(),
            what: "no local address",
            source,
        })?;
        tasks.push(tokio::spawn(async move {
            loop {
                tokio::select! {
                    r = listener.accept() => match r {
                        Ok((rd, wr, peer)) => match slots.clone().try_acquire_owned() {
                            Ok(slot) => {
                                let conn = serve_connection(rd, wr, peer, qs.clone(), limits.clone(), ack, sst.clone(), sd.clone());
                                tokio::spawn(async move {
                                    conn.await;
                                    drop(slot);
                                });
                            }
                            Err(_) => {
                                // Dropping the halves closes the connection.
                                sst.refused_connections.fetch_add(1, Ordering::Relaxed);
                                tracing::warn!(%peer, max_connections, "frame source refused: stream.max_connections are open");
                            }
                        },
                        Err(e) => {
                            tracing::warn!(error = %e, "accept failed");
                            tokio::time::sleep(Duration::from_millis(50)).await;
                        }
                    },
                    _ = sd.changed() => {
                        listener.close();
                        return;
                    }
                }
            }
        }));
        tracing::info!(address = %listening, "frame stream listening");

        if let Some(server) = vrpn {
            let trackers: Vec<crate::vrpn::Tracker> = entries
                .iter()
                .zip(&est_rxs)
                .map(|(e, rx)| (e.vehicle.name().to_owned(), rx.clone()))
                .collect();
            if let Some(a) = vrpn_address {
                let names: Vec<&str> = trackers.iter().map(|t| t.0.as_str()).collect();
                tracing::info!(address = %a, trackers = %names.join(", "), "VRPN server");
            }
            tasks.push(tokio::spawn(server.run(trackers, shutdown_rx.clone())));
        }

        // A link per vehicle (not on a camera node), each with the SITL's tap if it has one.
        let mut links = Vec::new();
        for (k, (e, est_rx)) in entries.iter().zip(est_rxs).enumerate() {
            let link_stats = if node.is_none() {
                let mut link =
                    LinkTask::new(&cfg.link_setup_of(&e.vehicle, &e.link), opts.dry_run)?;
                if let Some(tap) = opts.sent_taps.get(k) {
                    link = link.with_tap(tap.clone());
                }
                if let Some(Some(feed)) = attitude_feeds.get(k) {
                    link = link.with_attitude_feed(feed.clone());
                }
                let link_stats = link.stats.clone();
                tasks.push(tokio::spawn(link.run(est_rx, shutdown_rx.clone())));
                link_stats
            } else {
                drop(est_rx);
                Arc::new(LinkStats::default())
            };
            links.push((e.vehicle.name().to_owned(), link_stats));
        }
        let link_stats = links
            .first()
            .map(|l| l.1.clone())
            .unwrap_or_else(|| Arc::new(LinkStats::default()));

        // The live view.
        let mut ui_address = None;
        if let Some((bound, hub)) = ui {
            hub.set_link(link_stats.clone());
            if cfg.is_fleet() {
                hub.set_vehicles(&links);
            }
            ui_address = Some(bound.address);
            tracing::info!(address = %format!("http://{}/", bound.address), "live view");
            threads.push(bound.spawn(shutdown_rx.clone())?);
        }

        // Status line.
        let (st, ls) = (stats.clone(), link_stats.clone());
        let fleet_links = if cfg.is_fleet() {
            links.clone()
        } else {
            Vec::new()
        };
        let every = opts.status_interval;
        let is_node = node.is_some();
        let mut sd = shutdown_rx;
        tasks.push(tokio::spawn(async move {
            let mut tick = tokio::time::interval(every);
            tick.tick().await;
            let mut mem = StatusMemory::default();
            loop {
                tokio::select! {
                    _ = tick.tick() => {}
                    _ = sd.changed() => return,
                }
                if is_node {
                    node_status_line(&st, every.as_secs_f64(), &mut mem);
                } else {
                    status_line(&st, &ls, &fleet_links, every.as_secs_f64(), &mut mem);
                    if !fleet_links.is_empty() {
                        fleet_status_line(&st, &fleet_links, every.as_secs_f64(), &mut mem);
                    }
                }
            }
        }));

        Ok(Daemon {
            stats,
            link: link_stats,
            links,
            listening,
            ui_address,
            vrpn_address,
            vrpn: vrpn_stats,
            running: Box::new(Running {
                shutdown,
                capture_stop,
                zenoh: zenoh.map(|(s, _)| s),
                tasks,
                threads,
            }),
        })
    }

    /// Stops every stage and waits for them (up to 3 s for the threads; one that does not end
    /// is named in the log). Returns the number of threads still running (0 when clean).
    pub fn stop(self) -> BoxedFuture<'static, usize> {
        Box::pin(async move {
            match self.running.downcast::<Running>() {
                Ok(r) => r.stop().await,
                Err(_) => 0,
            }
        })
    }
}

impl Running {
    async fn stop(self) -> usize {
        let _ = self.shutdown.send(true);
        self.capture_stop.store(true, Ordering::Relaxed);
        for t in self.tasks {
            let _ = tokio::time::timeout(Duration::from_secs(2), t).await;
        }
        // The camera and fusion threads end when their queues close: the listener and every
        // connection have dropped theirs by now.
        let deadline = std::time::Instant::now() + Duration::from_secs(3);
        let mut threads = self.threads;
        while !threads.iter().all(|t| t.is_finished()) && std::time::Instant::now() < deadline {
            tokio::time::sleep(Duration::from_millis(10)).await;
        }
        if let Some(z) = self.zenoh {
            // Undeclares the node's keys (its liveliness token goes: the fusion node sees it).
            let _ = tokio::time::timeout(Duration::from_secs(2), z.close()).await;
        }
        let mut running = 0;
        for t in threads.drain(..) {
            if t.is_finished() {
                let _ = t.join();
            } else {
                running += 1;
                tracing::warn!(
                    thread = t.thread().name().unwrap_or("?"),
                    "did not stop within 3 s"
                );
            }
        }
        running
    }
}

/// What a caught panic said.
fn panic_message(panic: &(dyn std::any::Any + Send)) -> String {
    panic
        .downcast_ref::<&str>()
        .map(|s| s.to_string())
        .or_else(|| panic.downcast_ref::<String>().cloned())
        .unwrap_or_default()
}

/// Clears `fusion_alive` however the fusion thread ends.
struct AliveGuard(Arc<DaemonStats>);

impl Drop for AliveGuard {
    fn drop(&mut self) {
        self.0.fusion_alive.store(false, Ordering::Relaxed);
    }
}

/// The fusion thread's counters for the status line: the (first) vehicle's fuser's, and each
/// vehicle's.
fn publish_fusion(fusion: &Vehicles, stats: &DaemonStats) {
    if let (Ok(mut s), Some(f)) = (stats.fusion.lock(), fusion.first_stats()) {
        *s = f.clone();
    }
    if let Ok(mut v) = stats.vehicles.lock() {
        for (i, slot) in v.iter_mut().enumerate() {
            if let Some(t) = fusion.member_stats(i) {
                slot.tracking = t.clone();
            }
            slot.identity_lost = fusion.identity_lost(i);
        }
    }
}

/// The fusion thread: observations in, each vehicle's newest estimate out to its own channel
/// (and the live view, and its CSV). A panic in the fusion (a bug, never expected) is logged
/// and the fusion started afresh, with a new filter epoch on the wire, rather than leave the
/// daemon running with no output.
fn fusion_worker(
    mut fusion: Vehicles,
    obs_rx: Receiver<Observation>,
    est_txs: Vec<watch::Sender<Option<OutgoingEstimate>>>,
    stats: Arc<DaemonStats>,
    hub: Option<Arc<UiHub>>,
    mut csvs: Vec<EstimatesCsv>,
) {
    let _alive = AliveGuard(stats.clone());
    let mut epoch_offset = 0u32;
    let mut made = Vec::new();
    while let Ok(o) = obs_rx.recv() {
        // Every vehicle fused first, then each estimate to its link, one right after the
        // other, then to the view and the CSVs. Handed on as each was made, every hand-off woke
        // the runtime (an eventfd write, 15 to 20 us on this 2-core machine, often with the
        // fusion thread preempted by the link it woke) before the next vehicle was fused;
        // back to back, the first wakes a worker that takes the others too.
        made.clear();
        let pushed = std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| {
            fusion.push_each(o, clock::now_us(), &mut |i, e| {
                let mut est = e.estimate;
                est.reset_epoch = est.reset_epoch.wrapping_add(epoch_offset);
                made.push((i, est, e.raw()));
            })
        }));
        match pushed {
            Ok(()) => {
                for (i, est, _) in &made {
                    if let Some(tx) = est_txs.get(*i) {
                        tx.send_replace(Some(*est));
                    }
                }
                for (i, est, raw) in made.drain(..) {
                    if let Some(h) = &hub {
                        h.vehicle_estimate(i, &est, clock::now_us());
                    }
                    if let Some(c) = csvs.get_mut(i) {
                        c.write(&est, raw);
                    }
                }
                publish_fusion(&fusion, &stats);
            }
            Err(panic) => {
                let what = panic_message(panic.as_ref());
                stats.fusion_restarts.fetch_add(1, Ordering::Relaxed);
                tracing::error!(panic = %what, "the fusion panicked; starting it afresh");
                // The new epochs continue after the old ones, so every autopilot sees a reset.
                epoch_offset = epoch_offset.wrapping_add(fusion.epoch()).wrapping_add(1);
                if let Err(e) = fusion.restart() {
                    tracing::error!("cannot start the fusion again: {e}");
                    return;
                }
            }
        }
    }
}

/// Where a camera thread's results go.
enum StageOut {
    /// To the fusion thread in this process.
    Fusion(SyncSender<Observation>),
    /// Published over Zenoh (a camera node).
    Publish(crate::net::CameraPublisher),
}

fn camera_worker(
    stage: &mut CameraStage,
    rx: Receiver<Job>,
    out: StageOut,
    stats: Arc<DaemonStats>,
    hub: Option<Arc<UiHub>>,
) {
    while let Ok(job) = rx.recv() {
        let d = stage.detect(&job.frame);
        let o = stage.observe(&d, job.arrival_us);
        let tracked = o.ray.is_some() || !o.lights.is_empty();
        let for_view = hub.as_ref().map(|_| o.clone());
        match &out {
            StageOut::Fusion(obs) => {
                if let Err(TrySendError::Full(_)) = obs.try_send(o) {
                    stats.observations_dropped.fetch_add(1, Ordering::Relaxed);
                }
            }
            StageOut::Publish(p) => match p.publish(&d) {
                Ok(()) => {
                    stats.published.fetch_add(1, Ordering::Relaxed);
                }
                Err(e) => {
                    if stats.publish_failed.fetch_add(1, Ordering::Relaxed) == 0 {
                        tracing::warn!(camera = %stage.name, "{e}");
                    }
                }
            },
        }
        if let Some(a) = &job.ack {
            send_ack(a, (job.frame.camera, job.frame.seq), &stats);
        }
        // After the observation and the acknowledgement are out: the view never delays them.
        if let (Some(h), Some(o)) = (&hub, &for_view) {
            h.camera_frame(stage, &job.frame, o, clock::now_us());
        }
        let _ = job.recycle.send(job.frame);
        stats.camera_processed(stage, tracked, clock::now_us());
    }
}

/// The fusion node's `--estimates` CSV: one row per estimate, written as it is made.
struct EstimatesCsv {
    path: std::path::PathBuf,
    columns: crate::report::inputs::EstimateCsv,
    out: std::io::BufWriter<std::fs::File>,
    failed: bool,
}

impl EstimatesCsv {
    fn create(
        path: &std::path::Path,
        cfg: &Config,
        vehicle: &crate::config::VehicleConfig,
    ) -> Result<EstimatesCsv, DaemonError> {
        use std::io::Write as _;
        let err = |source| DaemonError::Estimates {
            path: path.to_owned(),
            source,
        };
        let mut out = std::io::BufWriter::new(std::fs::File::create(path).map_err(err)?);
        let columns = crate::report::inputs::EstimateCsv::of_vehicle(cfg, vehicle);
        writeln!(
            out,
            "{},rms_residual_deg,rays,raw_x_m,raw_y_m,raw_z_m",
            columns.columns()
        )
        .map_err(err)?;
        Ok(EstimatesCsv {
            path: path.to_owned(),
            columns,
            out,
            failed: false,
        })
    }

    /// A row: the estimate, then its raw measurement (empty cells for a single ray fused by
    /// the filter).
    fn write(&mut self, est: &OutgoingEstimate, raw: Option<crate::pipeline::RawMeasurement>) {
        use std::io::Write as _;
        let raw = match raw {
            Some(r) => {
                let p = r.position.0;
                format!(
                    "{:.5},{},{:.6},{:.6},{:.6}",
                    r.rms_residual_deg, r.rays, p.x, p.y, p.z
                )
            }
            None => ",,,,".into(),
        };
        let row = format!("{},{raw}", self.columns.fields(est));
        // Flushed row by row: the file is whole however the daemon stops.
        if let Err(e) = writeln!(self.out, "{row}").and_then(|_| self.out.flush()) {
            if !self.failed {
                tracing::warn!(path = %self.path.display(), "cannot write the estimates: {e}");
                self.failed = true;
            }
        }
    }
}

/// Runs until SIGINT or SIGTERM.
pub fn run_until_signal<'a>(
    cfg: &'a Config,
    opts: &'a DaemonOptions,
) -> BoxedFuture<'a, Result<(), DaemonError>> {
    Box::pin(async move {
        let d = Daemon::start(cfg, opts).await?;
        wait_for_signal().await;
        tracing::info!("shutting down");
        d.stop().await;
        Ok(())
    })
}

async fn wait_for_signal() {
    #[cfg(unix)]
    {
        use tokio::signal::unix::{signal, SignalKind};
        match signal(SignalKind::terminate()) {
            Ok(mut term) => {
                tokio::select! {
                    _ = tokio::signal::ctrl_c() => {}
                    _ = term.recv() => {}
                }
            }
            Err(_) => {
                let _ = tokio::signal::ctrl_c().await;
            }
        }
    }
    #[cfg(not(unix))]
    {
        let _ = tokio::signal::ctrl_c().await;
    }
}

//! The live daemon: frame stream in, MAVLink out.
//!
//! * the frame-stream listener (tokio; TCP, or a Unix socket with `listen = "unix:PATH"`)
//!   reads frames and hands each to its camera's worker
//!   through a bounded queue of two (a full queue drops the frame and counts it: a slow camera
//!   never stalls the others);
//! * one detection thread per camera ([`CameraStage`]): CPU work off the async reactor;
//! * one fusion thread ([`Fuser`]) turns observations into estimates and replaces the newest in
//!   a watch channel;
//! * the link task ([`LinkTask`]) sends the newest estimate at its rate: a slow or absent link
//!   never back-pressures the cameras;
//! * a status line every few seconds; clean shutdown on SIGINT/SIGTERM.

use std::collections::HashMap;
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::mpsc::{sync_channel, Receiver, Sender, SyncSender, TryRecvError, TrySendError};
use std::sync::{Arc, Mutex};
use std::time::Duration;

use tokio::io::{AsyncRead, AsyncWrite};
use tokio::net::{TcpListener, UnixListener};
use tokio::sync::{mpsc, watch};

use crate::clock;
use crate::config::Config;
use crate::detect::Frame;
use crate::fusion::Observation;
use crate::fusion::OutgoingEstimate;
use crate::link::{LinkStats, LinkTask};
use crate::pipeline::{CameraStage, CameraStats, Fuser, FusionStats, PipelineSetup};
use crate::source::stream;

/// Options of a live run.
#[derive(Debug, Clone)]
pub struct DaemonOptions {
    /// Print the messages instead of sending them.
    pub dry_run: bool,
    pub status_interval: Duration,
    /// Every vision message the link writes, as written (the SITL harness records them).
    pub sent_tap: Option<std::sync::mpsc::Sender<crate::link::SentVision>>,
}

impl Default for DaemonOptions {
    fn default() -> Self {
        Self {
            dry_run: false,
            status_interval: Duration::from_secs(5),
            sent_tap: None,
        }
    }
}

struct Job {
    frame: Frame,
    arrival_us: u64,
    ack: Option<mpsc::Sender<(u32, u64)>>,
    recycle: Sender<Frame>,
}

/// Acknowledgements waiting to be written on one connection. A lockstep sender waits for each
/// before it sends more, so it never has more than a few outstanding; a sender that does not
/// read them loses the ones beyond this (counted), and memory stays bounded.
const ACK_QUEUE: usize = 256;

/// Sends an acknowledgement without blocking; a full queue drops it and counts it.
fn send_ack(tx: &mpsc::Sender<(u32, u64)>, ack: (u32, u64), stats: &DaemonStats) {
    if let Err(mpsc::error::TrySendError::Full(_)) = tx.try_send(ack) {
        stats.acks_dropped.fetch_add(1, Ordering::Relaxed);
    }
}

/// What a connection's reader checks each header against.
struct StreamLimits {
    sizes: HashMap<u32, (u32, u32)>,
    frame_timeout: Duration,
    idle_timeout: Duration,
}

impl stream::Receiver for StreamLimits {
    fn size_of(&self, camera: u32) -> Option<(u32, u32)> {
        self.sizes.get(&camera).copied()
    }
    fn frame_timeout(&self) -> Duration {
        self.frame_timeout
    }
    fn idle_timeout(&self) -> Duration {
        self.idle_timeout
    }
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
}

/// Where the frame stream listens.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Listening {
    Tcp(std::net::SocketAddr),
    Unix(std::path::PathBuf),
}

impl Listening {
    /// The TCP address, for a TCP listener.
    pub fn tcp(&self) -> Option<std::net::SocketAddr> {
        match self {
            Listening::Tcp(a) => Some(*a),
            Listening::Unix(_) => None,
        }
    }
}

impl std::fmt::Display for Listening {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            Listening::Tcp(a) => write!(f, "{a}"),
            Listening::Unix(p) => write!(f, "unix:{}", p.display()),
        }
    }
}

/// The frame stream's listening socket.
enum Listener {
    Tcp(TcpListener),
    Unix(UnixListener, std::path::PathBuf),
}

/// One accepted connection's halves and a name for the logs.
type Connection = (
    Box<dyn AsyncRead + Unpin + Send>,
    Box<dyn AsyncWrite + Unpin + Send>,
    String,
);

impl Listener {
    fn listening(&self) -> std::io::Result<Listening> {
        Ok(match self {
            Listener::Tcp(l) => Listening::Tcp(l.local_addr()?),
            Listener::Unix(_, p) => Listening::Unix(p.clone()),
        })
    }

    async fn accept(&self) -> std::io::Result<Connection> {
        Ok(match self {
            Listener::Tcp(l) => {
                let (sock, peer) = l.accept().await?;
                let _ = sock.set_nodelay(true);
                let (rd, wr) = sock.into_split();
                (Box::new(rd), Box::new(wr), peer.to_string())
            }
            Listener::Unix(l, p) => {
                let (sock, _) = l.accept().await?;
                let (rd, wr) = sock.into_split();
                (Box::new(rd), Box::new(wr), format!("unix:{}", p.display()))
            }
        })
    }

    /// At shutdown: a Unix socket's file is removed.
    fn close(&self) {
        if let Listener::Unix(_, p) = self {
            let _ = std::fs::remove_file(p);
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
}

/// Binds a Unix socket at `path`: a stale socket file (nobody answers on it) is replaced; a
/// live one, or any other file, is an error. The socket is made readable and writable by the
/// owner and group only.
fn bind_unix(path: &std::path::Path) -> Result<UnixListener, DaemonError> {
    use std::os::unix::fs::{FileTypeExt, PermissionsExt};
    let listen = format!("unix:{}", path.display());
    let io = |what, source| DaemonError::Listen {
        listen: listen.clone(),
        what,
        source,
    };
    if let Ok(meta) = std::fs::symlink_metadata(path) {
        if !meta.file_type().is_socket() {
            return Err(DaemonError::Occupied {
                listen,
                what: "exists and is not a socket",
            });
        }
        if std::os::unix::net::UnixStream::connect(path).is_ok() {
            return Err(DaemonError::Occupied {
                listen,
                what: "another process is listening there",
            });
        }
        std::fs::remove_file(path).map_err(|e| io("cannot replace the stale socket", e))?;
    }
    let l = UnixListener::bind(path).map_err(|e| io("cannot listen", e))?;
    std::fs::set_permissions(path, std::fs::Permissions::from_mode(0o660))
        .map_err(|e| io("cannot set permissions", e))?;
    Ok(l)
}

/// A running daemon.
pub struct Daemon {
    pub stats: Arc<DaemonStats>,
    pub link: Arc<LinkStats>,
    pub listening: Listening,
    shutdown: watch::Sender<bool>,
    capture_stop: Arc<std::sync::atomic::AtomicBool>,
    tasks: Vec<tokio::task::JoinHandle<()>>,
    threads: Vec<std::thread::JoinHandle<()>>,
}

impl Daemon {
    /// Starts every stage on the current tokio runtime.
    pub async fn start(cfg: &Config, opts: &DaemonOptions) -> Result<Daemon, DaemonError> {
        let setup = cfg.pipeline_setup()?;
        let stages = CameraStage::all(&setup);
        let stats = Arc::new(DaemonStats::default());
        if let Ok(mut c) = stats.cameras.lock() {
            *c = stages
                .iter()
                .map(|s| CameraStatus {
                    name: s.name.clone(),
                    ..CameraStatus::default()
                })
                .collect();
        }
        let (shutdown, shutdown_rx) = watch::channel(false);
        let (est_tx, est_rx) = watch::channel::<Option<OutgoingEstimate>>(None);

        // Fusion thread.
        let (obs_tx, obs_rx) = sync_channel::<Observation>(256);
        let fuser_setup = setup.clone();
        let fstats = stats.clone();
        let mut threads = Vec::new();
        stats.fusion_alive.store(true, Ordering::Relaxed);
        threads.push(
            std::thread::Builder::new()
                .name("fusion".into())
                .spawn(move || fusion_worker(&fuser_setup, obs_rx, est_tx, fstats))?,
        );

        // Camera threads.
        let capture_stop = Arc::new(std::sync::atomic::AtomicBool::new(false));
        let mut queues: HashMap<u32, SyncSender<Job>> = HashMap::new();
        for mut stage in stages {
            let (tx, rx) = sync_channel::<Job>(2);
            queues.insert(stage.id, tx);
            let obs_tx = obs_tx.clone();
            let st = stats.clone();
            threads.push(
                std::thread::Builder::new()
                    .name(format!("camera-{}", stage.name))
                    .spawn(move || {
                        camera_worker(&mut stage, rx, obs_tx, st);
                    })?,
            );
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
        let mut tasks = Vec::new();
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

        // Link.
        let mut link = LinkTask::new(&cfg.link_setup(), opts.dry_run)?;
        if let Some(tap) = &opts.sent_tap {
            link = link.with_tap(tap.clone());
        }
        let link_stats = link.stats.clone();
        tasks.push(tokio::spawn(link.run(est_rx, shutdown_rx.clone())));

        // Status line.
        let (st, ls) = (stats.clone(), link_stats.clone());
        let every = opts.status_interval;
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
                status_line(&st, &ls, every.as_secs_f64(), &mut mem);
            }
        }));

        Ok(Daemon {
            stats,
            link: link_stats,
            listening,
            shutdown,
            capture_stop,
            tasks,
            threads,
        })
    }

    /// Stops every stage and waits for them (up to 3 s for the threads; one that does not end
    /// is named in the log). Returns the number of threads still running (0 when clean).
    pub async fn stop(self) -> usize {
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

/// A V4L2 camera's capture thread, feeding its camera's queue (a full queue drops the frame).
#[cfg(feature = "v4l2")]
fn spawn_device(
    c: &crate::config::CameraConfig,
    queue: SyncSender<Job>,
    stats: Arc<DaemonStats>,
    stop: Arc<std::sync::atomic::AtomicBool>,
) -> Result<std::thread::JoinHandle<()>, DaemonError> {
    use crate::source::v4l2::{capture, PixelFormat};
    let device = |message: String| DaemonError::Device {
        camera: c.name.clone(),
        message,
    };
    let format = PixelFormat::parse(c.pixel_format.as_deref().unwrap_or("GREY"))
        .ok_or_else(|| device("unknown pixel_format".into()))?;
    let spec = capture::DeviceSpec {
        path: c.device.clone().unwrap_or_default(),
        width: c.width,
        height: c.height,
        format,
        camera: c.id,
    };
    let (recycle_tx, recycle_rx) = std::sync::mpsc::channel::<Frame>();
    capture::spawn(spec, stop, move |frame| {
        let job = Job {
            frame,
            arrival_us: clock::now_us(),
            ack: None,
            recycle: recycle_tx.clone(),
        };
        match queue.try_send(job) {
            Ok(()) => recycle_rx.try_recv().ok(),
            Err(TrySendError::Full(job)) | Err(TrySendError::Disconnected(job)) => {
                stats.frames_dropped.fetch_add(1, Ordering::Relaxed);
                Some(job.frame)
            }
        }
    })
    .map_err(|e| device(e.to_string()))
}

#[cfg(not(feature = "v4l2"))]
fn spawn_device(
    c: &crate::config::CameraConfig,
    _queue: SyncSender<Job>,
    _stats: Arc<DaemonStats>,
    _stop: Arc<std::sync::atomic::AtomicBool>,
) -> Result<std::thread::JoinHandle<()>, DaemonError> {
    Err(DaemonError::Device {
        camera: c.name.clone(),
        message: format!(
            "device = {:?} needs a build with V4L2 support: cargo build --release --features v4l2",
            c.device.as_deref().unwrap_or(std::path::Path::new(""))
        ),
    })
}

/// Clears `fusion_alive` however the fusion thread ends.
struct AliveGuard(Arc<DaemonStats>);

impl Drop for AliveGuard {
    fn drop(&mut self) {
        self.0.fusion_alive.store(false, Ordering::Relaxed);
    }
}

/// The fusion thread: observations in, the newest estimate out. A panic in the fuser (a bug,
/// never expected) is logged and the fuser started afresh, with a new filter epoch on the wire,
/// rather than leave the daemon running with no output.
fn fusion_worker(
    setup: &PipelineSetup,
    obs_rx: Receiver<Observation>,
    est_tx: watch::Sender<Option<OutgoingEstimate>>,
    stats: Arc<DaemonStats>,
) {
    let _alive = AliveGuard(stats.clone());
    let mut fuser = Fuser::new(setup);
    let mut epoch_offset = 0u32;
    while let Ok(o) = obs_rx.recv() {
        let pushed = std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| {
            fuser.push(o, clock::now_us())
        }));
        match pushed {
            Ok(estimates) => {
                for e in estimates {
                    let mut est = e.estimate;
                    est.reset_epoch = est.reset_epoch.wrapping_add(epoch_offset);
                    est_tx.send_replace(Some(est));
                }
                if let Ok(mut s) = stats.fusion.lock() {
                    *s = fuser.stats.clone();
                }
            }
            Err(panic) => {
                let what = panic
                    .downcast_ref::<&str>()
                    .map(|s| s.to_string())
                    .or_else(|| panic.downcast_ref::<String>().cloned())
                    .unwrap_or_default();
                stats.fusion_restarts.fetch_add(1, Ordering::Relaxed);
                tracing::error!(panic = %what, "the fuser panicked; starting it afresh");
                // The new fuser's epochs continue after the old one's, so the autopilot sees a reset.
                epoch_offset = epoch_offset.wrapping_add(fuser.epoch()).wrapping_add(1);
                fuser = Fuser::new(setup);
            }
        }
    }
}

fn camera_worker(
    stage: &mut CameraStage,
    rx: Receiver<Job>,
    obs: SyncSender<Observation>,
    stats: Arc<DaemonStats>,
) {
    while let Ok(job) = rx.recv() {
        let o = stage.process(&job.frame, job.arrival_us);
        if let Err(TrySendError::Full(_)) = obs.try_send(o) {
            stats.observations_dropped.fetch_add(1, Ordering::Relaxed);
        }
        if let Some(a) = &job.ack {
            send_ack(a, (job.frame.camera, job.frame.seq), &stats);
        }
        let tracked = o.ray.is_some();
        let _ = job.recycle.send(job.frame);
        if let Ok(mut c) = stats.cameras.lock() {
            if let Some(slot) = c.get_mut(stage.index) {
                slot.stats = stage.stats.clone();
                slot.tracked = tracked;
                slot.last_frame_us = clock::now_us();
            }
        }
    }
}

#[allow(clippy::too_many_arguments)]
async fn serve_connection<R, W>(
    mut rd: R,
    mut wr: W,
    peer: String,
    queues: Arc<HashMap<u32, SyncSender<Job>>>,
    limits: Arc<StreamLimits>,
    ack: bool,
    stats: Arc<DaemonStats>,
    mut shutdown: watch::Receiver<bool>,
) where
    R: AsyncRead + Unpin + Send + 'static,
    W: AsyncWrite + Unpin + Send + 'static,
{
    tracing::info!(%peer, "frame source connected");
    let (ack_tx, mut ack_rx) = mpsc::channel::<(u32, u64)>(ACK_QUEUE);
    let writer = tokio::spawn(async move {
        while let Some((c, s)) = ack_rx.recv().await {
            if stream::write_ack(&mut wr, c, s).await.is_err() {
                return;
            }
        }
    });
    let (recycle_tx, recycle_rx) = std::sync::mpsc::channel::<Frame>();
    let mut scratch = Vec::new();
    let mut warned_unknown = false;
    loop {
        let mut frame = match recycle_rx.try_recv() {
            Ok(f) => f,
            Err(TryRecvError::Empty) | Err(TryRecvError::Disconnected) => Frame::new(),
        };
        let read = tokio::select! {
            r = stream::read_frame(&mut rd, &mut frame, &mut scratch, &*limits) => r,
            _ = shutdown.changed() => break,
        };
        match read {
            Ok(stream::Read::Frame(h)) => {
                let arrival_us = clock::now_us();
                let Some(q) = queues.get(&h.camera) else {
                    continue;
                };
                let job = Job {
                    frame,
                    arrival_us,
                    ack: ack.then(|| ack_tx.clone()),
                    recycle: recycle_tx.clone(),
                };
                match q.try_send(job) {
                    Ok(()) => {}
                    Err(TrySendError::Full(job)) | Err(TrySendError::Disconnected(job)) => {
                        stats.frames_dropped.fetch_add(1, Ordering::Relaxed);
                        if let Some(a) = &job.ack {
                            send_ack(a, (h.camera, h.seq), &stats);
                        }
                    }
                }
            }
            Ok(stream::Read::UnknownCamera(h)) => {
                stats.frames_unknown_camera.fetch_add(1, Ordering::Relaxed);
                if !warned_unknown {
                    let mut ids: Vec<u32> = limits.sizes.keys().copied().collect();
                    ids.sort_unstable();
                    tracing::warn!(%peer, camera = h.camera, configured = ?ids, "frames from a camera id the config does not have are discarded");
                    warned_unknown = true;
                }
                if ack {
                    send_ack(&ack_tx, (h.camera, h.seq), &stats);
                }
            }
            Ok(stream::Read::End) => {
                tracing::info!(%peer, "frame source closed the connection");
                break;
            }
            Err(e) => {
                stats.bad_connections.fetch_add(1, Ordering::Relaxed);
                tracing::warn!(%peer, error = %e, "bad frame stream; dropping the connection");
                break;
            }
        }
    }
    drop(ack_tx);
    let _ = writer.await;
}

fn percentile(v: &mut [u64], p: f64) -> u64 {
    if v.is_empty() {
        return 0;
    }
    v.sort_unstable();
    v[((v.len() - 1) as f64 * p).round() as usize]
}

/// What the status line compares with: the counters at the previous line.
#[derive(Default)]
struct StatusMemory {
    cameras: Vec<CameraStats>,
    fusion: FusionStats,
    sent: u64,
}

fn status_line(st: &DaemonStats, ls: &LinkStats, secs: f64, mem: &mut StatusMemory) {
    let now = clock::now_us();
    let mut parts = Vec::new();
    let mut why_cameras = Vec::new();
    if let Ok(c) = st.cameras.lock() {
        mem.cameras.resize(c.len(), CameraStats::default());
        for (i, cs) in c.iter().enumerate() {
            let s = &cs.stats;
            let before = &mem.cameras[i];
            let fps = s.frames.saturating_sub(before.frames) as f64 / secs;
            let mean = if s.frames > 0 {
                s.detect_us_sum as f64 / s.frames as f64
            } else {
                0.0
            };
            let state = if cs.last_frame_us == 0 {
                "no frames yet".to_string()
            } else if now.saturating_sub(cs.last_frame_us) > CAMERA_SILENT_US {
                format!(
                    "no frames for {:.1} s",
                    now.saturating_sub(cs.last_frame_us) as f64 * 1e-6
                )
            } else if cs.tracked {
                "tracked".to_string()
            } else {
                "lost".to_string()
            };
            parts.push(format!(
                "{}: {fps:.1} fps, detect {mean:.0} us (max {}), {state}",
                cs.name, s.detect_us_max
            ));
            if let Some(why) = s.why_no_ray(before) {
                why_cameras.push(format!("{}: {why}", cs.name));
            }
            mem.cameras[i] = s.clone();
        }
    }
    let fusion = st.fusion.lock().map(|f| f.clone()).unwrap_or_default();
    let fps = fusion.fixes.saturating_sub(mem.fusion.fixes) as f64 / secs;
    let rejected = fusion.filter_rejected + fusion.rays_rejected;
    let mut lat = ls
        .latencies
        .lock()
        .map(|mut l| std::mem::take(&mut *l))
        .unwrap_or_default();
    let (p50, p99) = (percentile(&mut lat, 0.5), percentile(&mut lat, 0.99));
    let sent = ls.sent.load(Ordering::Relaxed);
    let timesync = ls
        .timesync
        .lock()
        .map(|t| {
            if t.is_synced() {
                format!(
                    "timesync offset {:.3} s rtt {:.1} ms",
                    t.offset_ns() * 1e-9,
                    t.last_rtt_ns() as f64 * 1e-6
                )
            } else {
                format!("timesync not synced ({} answers)", t.answers)
            }
        })
        .unwrap_or_default();
    tracing::info!(
        "{} | fixes {fps:.1}/s ({rejected} outliers so far) | link {} autopilot {} {timesync} | sent {sent} dropped {} withheld {} (lost), {} (sigma over max_sigma_m), {} (capture time in the future) | {} without attitude | origin sent {} | latency p50 {p50} us p99 {p99} us | frames dropped {} | stream: {} bad, {} refused connections, {} frames of unknown cameras",
        parts.join("; "),
        if ls.connected.load(Ordering::Relaxed) { "open" } else { "closed" },
        if ls.autopilot_up.load(Ordering::Relaxed) { "up" } else { "down" },
        ls.dropped.load(Ordering::Relaxed),
        ls.withheld.load(Ordering::Relaxed),
        ls.withheld_uncertain.load(Ordering::Relaxed),
        ls.withheld_future.load(Ordering::Relaxed),
        ls.without_attitude.load(Ordering::Relaxed),
        ls.origins_sent.load(Ordering::Relaxed),
        st.frames_dropped.load(Ordering::Relaxed),
        st.bad_connections.load(Ordering::Relaxed),
        st.refused_connections.load(Ordering::Relaxed),
        st.frames_unknown_camera.load(Ordering::Relaxed),
    );
    // Frames came in but nothing went out: say why.
    let frames_in = mem.cameras.iter().any(|c| c.frames > 0);
    if frames_in && sent == mem.sent {
        let mut why = why_cameras;
        if fusion.groups > mem.fusion.groups {
            why.push(format!("fusion: {}", fusion.why_no_estimate(&mem.fusion)));
        } else if fusion.fixes > mem.fusion.fixes {
            why.push("fusion: fixes made; see the link's withheld counts".into());
        }
        if !st.fusion_alive.load(Ordering::Relaxed) {
            why.push("the fusion thread has stopped".into());
        }
        tracing::warn!(
            "no estimate sent in the last {secs:.0} s: {}",
            why.join("; ")
        );
    }
    mem.fusion = fusion;
    mem.sent = sent;
}

/// Runs until SIGINT or SIGTERM.
pub async fn run_until_signal(cfg: &Config, opts: &DaemonOptions) -> Result<(), DaemonError> {
    let d = Daemon::start(cfg, opts).await?;
    wait_for_signal().await;
    tracing::info!("shutting down");
    d.stop().await;
    Ok(())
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

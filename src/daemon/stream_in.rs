//! The frame stream's side of the daemon: the listening socket (TCP, or a Unix socket with
//! `listen = "unix:PATH"`), one task per connection reading frames into the cameras' queues
//! within the stream limits, and the acknowledgements.

use std::collections::HashMap;
use std::sync::atomic::Ordering;
use std::sync::mpsc::{SyncSender, TryRecvError, TrySendError};
use std::sync::Arc;
use std::time::Duration;

use tokio::io::{AsyncRead, AsyncWrite};
use tokio::net::{TcpListener, UnixListener};
use tokio::sync::{mpsc, watch};

use super::{DaemonError, DaemonStats, Job};
use crate::clock;
use crate::detect::Frame;
use crate::source::stream;

/// Acknowledgements waiting to be written on one connection. A lockstep sender waits for each
/// before it sends more, so it never has more than a few outstanding; a sender that does not
/// read them loses the ones beyond this (counted), and memory stays bounded.
pub(super) const ACK_QUEUE: usize = 256;

/// Sends an acknowledgement without blocking; a full queue drops it and counts it.
pub(super) fn send_ack(tx: &mpsc::Sender<(u32, u64)>, ack: (u32, u64), stats: &DaemonStats) {
    if let Err(mpsc::error::TrySendError::Full(_)) = tx.try_send(ack) {
        stats.acks_dropped.fetch_add(1, Ordering::Relaxed);
    }
}

/// What a connection's reader checks each header against.
pub(super) struct StreamLimits {
    pub(super) sizes: HashMap<u32, (u32, u32)>,
    pub(super) frame_timeout: Duration,
    pub(super) idle_timeout: Duration,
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
pub(super) enum Listener {
    Tcp(TcpListener),
    Unix(UnixListener, std::path::PathBuf),
}

/// One accepted connection's halves and a name for the logs.
pub(super) type Connection = (
    Box<dyn AsyncRead + Unpin + Send>,
    Box<dyn AsyncWrite + Unpin + Send>,
    String,
);

impl Listener {
    pub(super) fn listening(&self) -> std::io::Result<Listening> {
        Ok(match self {
            Listener::Tcp(l) => Listening::Tcp(l.local_addr()?),
            Listener::Unix(_, p) => Listening::Unix(p.clone()),
        })
    }

    pub(super) async fn accept(&self) -> std::io::Result<Connection> {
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
    pub(super) fn close(&self) {
        if let Listener::Unix(_, p) = self {
            let _ = std::fs::remove_file(p);
        }
    }
}

/// Binds a Unix socket at `path`: a stale socket file (nobody answers on it) is replaced; a
/// live one, or any other file, is an error. The socket is made readable and writable by the
/// owner and group only.
pub(super) fn bind_unix(path: &std::path::Path) -> Result<UnixListener, DaemonError> {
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

#[allow(clippy::too_many_arguments)]
pub(super) async fn serve_connection<R, W>(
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

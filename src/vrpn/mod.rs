//! A VRPN server (`[vrpn] listen = "127.0.0.1:3883"`): each vehicle as a VRPN tracker named
//! after it (`[vehicle] name`, "vehicle" when absent, or each `[[vehicles]]` entry's; sensor 0;
//! sender `i` of every connection is vehicle `i`), so that the tools labs
//! already point at OptiTrack or Vicon (Crazyswarm2 and `libmotioncapture`, ROS 2
//! `vrpn_mocap`, MATLAB, Unity) read our poses.
//!
//! VRPN's connection protocol as `vrpn_Connection.C` of vrpn/vrpn runs it (read, not copied;
//! the bytes in [`wire`]): a client sends a UDP datagram to the server's port naming the TCP
//! port it waits on and the server connects back to it from the datagram's source address
//! (VRPN's default), or the client connects to the server's TCP port itself (`tcp://`
//! names); either way both write a cookie, the server checks the client's, describes its
//! senders and types, and streams. Each estimate goes out as `vrpn_Tracker Pos_Quat` and
//! `vrpn_Tracker Velocity` over TCP with its capture time as the message time: the position
//! in the room frame (metres, Z up; the centre of gravity with a constellation, the light
//! without one), the quaternion body FLU -> room (ROS REP 103), identity for a single light,
//! whose attitude the daemon does not know. A client's pings are answered with pongs. Clients
//! come and go at any time, each in a task of its own; one that stops reading is dropped
//! when its socket's buffer fills, never waited for.
//!
//! VRPN has no authentication: the server listens on loopback unless `allow_remote = true`
//! (checked at load, `config::validate`).

pub mod wire;

use std::collections::HashSet;
use std::net::SocketAddr;
use std::sync::{Arc, Mutex};
use std::time::Duration;

use nalgebra::{Matrix3, Rotation3, UnitQuaternion};
use serde::{Deserialize, Serialize};
use tokio::io::{AsyncReadExt, AsyncWriteExt};
use tokio::net::{TcpListener, TcpStream, UdpSocket};
use tokio::sync::{mpsc, watch};

use crate::fusion::OutgoingEstimate;

/// VRPN's port.
pub const DEFAULT_PORT: u16 = 3883;
/// How long a client has to send its cookie, and we to call a client back.
const HANDSHAKE_TIMEOUT: Duration = Duration::from_secs(5);
/// A client whose socket takes this long to accept one report is dropped.
const WRITE_TIMEOUT: Duration = Duration::from_secs(2);
/// The `dt` of the velocity report's rotation, seconds.
const VELOCITY_DT_S: f64 = 0.1;

/// `[vrpn]`.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct VrpnSettings {
    /// Address and port, TCP and UDP both ("127.0.0.1:3883").
    #[serde(default = "default_listen")]
    pub listen: String,
    /// Listen beyond loopback (VRPN has no authentication: anyone who reaches the port reads
    /// the poses).
    #[serde(default)]
    pub allow_remote: bool,
}

fn default_listen() -> String {
    format!("127.0.0.1:{DEFAULT_PORT}")
}

impl Default for VrpnSettings {
    fn default() -> Self {
        Self {
            listen: default_listen(),
            allow_remote: false,
        }
    }
}

/// Why the VRPN settings or server failed.
#[derive(Debug, thiserror::Error)]
pub enum VrpnError {
    #[error("vrpn.listen: {0:?} is not an address and port (e.g. \"127.0.0.1:3883\")")]
    Address(String),
    #[error(
        "vrpn.listen: {0} is not a loopback address and VRPN has no authentication: set \
         vrpn.allow_remote = true to serve anyone who can reach it"
    )]
    Remote(SocketAddr),
    #[error("vrpn.listen: cannot listen on {addr}: {source}")]
    Bind {
        addr: SocketAddr,
        #[source]
        source: std::io::Error,
    },
}

impl VrpnSettings {
    /// The address, checked.
    pub fn address(&self) -> Result<SocketAddr, VrpnError> {
        let a: SocketAddr = self
            .listen
            .parse()
            .map_err(|_| VrpnError::Address(self.listen.clone()))?;
        if !a.ip().is_loopback() && !self.allow_remote {
            return Err(VrpnError::Remote(a));
        }
        Ok(a)
    }
}

/// Counters of the server.
#[derive(Debug, Default)]
pub struct VrpnStats {
    /// Clients connected now.
    pub clients: std::sync::atomic::AtomicUsize,
    /// Clients that have connected in all.
    pub connections: std::sync::atomic::AtomicU64,
    /// Tracker reports written (one per estimate per client).
    pub reports: std::sync::atomic::AtomicU64,
}

/// The bound sockets (TCP and UDP on one port), before the server runs.
pub struct VrpnServer {
    tcp: TcpListener,
    udp: UdpSocket,
    pub stats: Arc<VrpnStats>,
}

impl VrpnServer {
    /// Binds TCP and UDP on the port (port 0: one the system picks, the same for both).
    pub async fn bind(settings: &VrpnSettings) -> Result<Self, VrpnError> {
        let addr = settings.address()?;
        let bind_err = |source| VrpnError::Bind { addr, source };
        let tcp = TcpListener::bind(addr).await.map_err(bind_err)?;
        let port = tcp.local_addr().map_err(bind_err)?.port();
        let udp = UdpSocket::bind(SocketAddr::new(addr.ip(), port))
            .await
            .map_err(bind_err)?;
        Ok(Self {
            tcp,
            udp,
            stats: Arc::default(),
        })
    }

    pub fn local_addr(&self) -> Option<SocketAddr> {
        self.tcp.local_addr().ok()
    }

    /// Serves until `shutdown`: a tracker per vehicle, each named and fed from its estimates as
    /// they change (sender `i` of every client's connection is `trackers[i]`).
    pub async fn run(self, trackers: Vec<Tracker>, mut shutdown: watch::Receiver<bool>) {
        let trackers = Arc::new(trackers);
        let pending: Arc<Mutex<HashSet<SocketAddr>>> = Arc::default();
        let mut buf = [0u8; 256];
        loop {
            tokio::select! {
                _ = shutdown.changed() => return,
                accepted = self.tcp.accept() => {
                    if let Ok((stream, peer)) = accepted {
                        tracing::info!("vrpn: client {peer} connected over TCP");
                        spawn_client(stream, peer, None, &trackers, &shutdown, &self.stats, &pending);
                    }
                }
                got = self.udp.recv_from(&mut buf) => {
                    let Ok((n, from)) = got else { continue };
                    let Some(port) = wire::parse_lob(&buf[..n]) else {
                        tracing::debug!("vrpn: malformed connection request from {from}");
                        continue;
                    };
                    let back = SocketAddr::new(from.ip(), port);
                    // A client lobs its request every second or two until we call: once.
                    let new = pending.lock().map(|mut p| p.insert(back)).unwrap_or(false);
                    if !new {
                        continue;
                    }
                    let (trackers, shutdown, stats, pending) =
                        (trackers.clone(), shutdown.clone(), self.stats.clone(), pending.clone());
                    tokio::spawn(async move {
                        match tokio::time::timeout(HANDSHAKE_TIMEOUT, TcpStream::connect(back)).await {
                            Ok(Ok(stream)) => {
                                tracing::info!("vrpn: called client {back} back");
                                spawn_client(stream, back, Some(back), &trackers, &shutdown, &stats, &pending);
                            }
                            _ => {
                                tracing::info!("vrpn: could not call client {back} back");
                                if let Ok(mut p) = pending.lock() {
                                    p.remove(&back);
                                }
                            }
                        }
                    });
                }
            }
        }
    }
}

/// One tracker: its name and its vehicle's estimates.
pub type Tracker = (String, watch::Receiver<Option<OutgoingEstimate>>);

fn spawn_client(
    stream: TcpStream,
    peer: SocketAddr,
    called_back: Option<SocketAddr>,
    trackers: &Arc<Vec<Tracker>>,
    shutdown: &watch::Receiver<bool>,
    stats: &Arc<VrpnStats>,
    pending: &Arc<Mutex<HashSet<SocketAddr>>>,
) {
    use std::sync::atomic::Ordering;
    let (trackers, shutdown, stats, pending) = (
        trackers.clone(),
        shutdown.clone(),
        stats.clone(),
        pending.clone(),
    );
    tokio::spawn(async move {
        stats.clients.fetch_add(1, Ordering::Relaxed);
        stats.connections.fetch_add(1, Ordering::Relaxed);
        let why = serve(stream, &trackers, shutdown, &stats).await;
        stats.clients.fetch_sub(1, Ordering::Relaxed);
        tracing::info!("vrpn: client {peer} left: {why}");
        if let (Some(back), Ok(mut p)) = (called_back, pending.lock()) {
            p.remove(&back);
        }
    });
}

/// What a client's reader hands the writer.
enum FromClient {
    /// A ping from the client's object of this name.
    Ping(String),
}

/// One client, until it leaves or the daemon stops; returns why it ended.
async fn serve(
    mut stream: TcpStream,
    trackers: &[Tracker],
    mut shutdown: watch::Receiver<bool>,
    stats: &VrpnStats,
) -> String {
    let _ = stream.set_nodelay(true);
    if let Err(e) = stream.write_all(&wire::cookie()).await {
        return format!("cannot write the cookie: {e}");
    }
    let mut theirs = [0u8; wire::COOKIE_LEN];
    match tokio::time::timeout(HANDSHAKE_TIMEOUT, stream.read_exact(&mut theirs)).await {
        Ok(Ok(_)) if wire::cookie_ok(&theirs) => {}
        Ok(Ok(_)) => return "not a VRPN client (its cookie is not version 07)".into(),
        Ok(Err(e)) => return format!("no cookie: {e}"),
        Err(_) => return "no cookie within 5 s".into(),
    }
    let mut out = Vec::new();
    let now = crate::clock::realtime_us().max(0) as u64;
    for (id, (name, _)) in trackers.iter().enumerate() {
        wire::message(
            &mut out,
            now,
            id as i32,
            wire::SENDER_DESCRIPTION,
            0,
            &wire::description(name),
        );
    }
    for (id, t) in wire::TYPE_NAMES.iter().enumerate() {
        wire::message(
            &mut out,
            now,
            id as i32,
            wire::TYPE_DESCRIPTION,
            0,
            &wire::description(t),
        );
    }
    if let Err(e) = stream.write_all(&out).await {
        return format!("cannot describe the tracker: {e}");
    }
    let (mut rd, mut wr) = stream.into_split();
    let (tx, mut rx) = mpsc::channel::<FromClient>(16);
    let reader = tokio::spawn(async move { read_client(&mut rd, tx).await });
    // Each tracker's estimates, as they change, into one queue: (sender, estimate); `None`
    // when a tracker's estimates end.
    let (est_tx, mut est_rx) = mpsc::channel::<Option<(usize, OutgoingEstimate)>>(16);
    let mut forwarders = tokio::task::JoinSet::new();
    for (id, (_, estimates)) in trackers.iter().enumerate() {
        let (mut estimates, tx) = (estimates.clone(), est_tx.clone());
        forwarders.spawn(async move {
            // An estimate already there is sent at once.
            estimates.mark_changed();
            let mut last: Option<u64> = None;
            while estimates.changed().await.is_ok() {
                let Some(e) = *estimates.borrow_and_update() else {
                    continue;
                };
                if last == Some(e.seq) {
                    continue;
                }
                last = Some(e.seq);
                if tx.send(Some((id, e))).await.is_err() {
                    return;
                }
            }
            let _ = tx.send(None).await;
        });
    }
    drop(est_tx);
    let mut seq = 0u32;
    let why = loop {
        out.clear();
        tokio::select! {
            _ = shutdown.changed() => break "the daemon stops".to_string(),
            got = est_rx.recv() => {
                let Some(Some((id, e))) = got else {
                    break "the estimates ended".into();
                };
                let Some((pos, quat, vel, dquat)) = report(&e) else { continue };
                let sender = id as i32;
                seq = seq.wrapping_add(1);
                wire::message(&mut out, e.capture_us, sender, wire::TYPE_POS_QUAT, seq, &wire::pos_quat(0, pos, quat));
                seq = seq.wrapping_add(1);
                wire::message(&mut out, e.capture_us, sender, wire::TYPE_VELOCITY, seq, &wire::velocity(0, vel, dquat, VELOCITY_DT_S));
                stats.reports.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
            }
            msg = rx.recv() => {
                match msg {
                    Some(FromClient::Ping(object)) => {
                        if let Some(id) = trackers.iter().position(|(n, _)| *n == object) {
                            seq = seq.wrapping_add(1);
                            wire::message(&mut out, crate::clock::realtime_us().max(0) as u64, id as i32, wire::TYPE_PONG, seq, &[]);
                        }
                    }
                    None => break "it closed the connection".into(),
                }
            }
        }
        if !out.is_empty() {
            match tokio::time::timeout(WRITE_TIMEOUT, wr.write_all(&out)).await {
                Ok(Ok(())) => {}
                Ok(Err(e)) => break format!("write failed: {e}"),
                Err(_) => break "it stopped reading".into(),
            }
        }
    };
    reader.abort();
    why
}

/// Reads the client's messages: its sender and type descriptions, its pings; ends (dropping
/// `tx`) at the end of the stream, a malformed message or a disconnect message.
async fn read_client(rd: &mut tokio::net::tcp::OwnedReadHalf, tx: mpsc::Sender<FromClient>) {
    let mut senders: std::collections::HashMap<i32, String> = Default::default();
    let mut ping_type: Option<i32> = None;
    let mut header = [0u8; wire::HEADER_LEN];
    let mut payload = Vec::new();
    loop {
        if rd.read_exact(&mut header).await.is_err() {
            return;
        }
        let h = wire::Header::parse(&header);
        let Some((len, padded)) = h.payload_len() else {
            return;
        };
        payload.resize(padded, 0);
        if rd.read_exact(&mut payload).await.is_err() {
            return;
        }
        let p = &payload[..len];
        match h.kind {
            wire::SENDER_DESCRIPTION => {
                if let Some(n) = wire::parse_description(p) {
                    senders.insert(h.sender, n);
                }
            }
            wire::TYPE_DESCRIPTION
                if wire::parse_description(p).as_deref() == Some(wire::PING_NAME) =>
            {
                ping_type = Some(h.sender);
            }
            wire::DISCONNECT => return,
            k if Some(k) == ping_type => {
                if let Some(n) = senders.get(&h.sender) {
                    if tx.send(FromClient::Ping(n.clone())).await.is_err() {
                        return;
                    }
                }
            }
            _ => {}
        }
    }
}

/// FLU -> FRD: x kept, y and z flipped.
fn flu_to_frd() -> Rotation3<f64> {
    Rotation3::from_matrix_unchecked(Matrix3::from_diagonal(&nalgebra::Vector3::new(
        1.0, -1.0, -1.0,
    )))
}

/// A report's position, quaternion (x, y, z, w; body FLU -> room), velocity and the rotation
/// over [`VELOCITY_DT_S`]; `None` when anything is not finite (nothing non-finite goes out).
#[allow(clippy::type_complexity)]
pub fn report(e: &OutgoingEstimate) -> Option<([f64; 3], [f64; 4], [f64; 3], [f64; 4])> {
    let p = e.position.0;
    let v = e.velocity.0;
    let (q, dq) = match &e.attitude {
        Some(a) => {
            let q = UnitQuaternion::from_rotation_matrix(&(a.body_to_room * flu_to_frd()));
            let dq = UnitQuaternion::from_scaled_axis(a.rate_room * VELOCITY_DT_S);
            (q, dq)
        }
        None => (UnitQuaternion::identity(), UnitQuaternion::identity()),
    };
    let xyzw = |q: &UnitQuaternion<f64>| [q.i, q.j, q.k, q.w];
    let r = ([p.x, p.y, p.z], xyzw(&q), [v.x, v.y, v.z], xyzw(&dq));
    let finite =
        r.0.iter()
            .chain(&r.1)
            .chain(&r.2)
            .chain(&r.3)
            .all(|x| x.is_finite());
    finite.then_some(r)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn loopback_unless_told_otherwise() {
        let s = VrpnSettings::default();
        assert_eq!(s.address().unwrap().port(), 3883);
        let lan = VrpnSettings {
            listen: "10.0.0.5:3883".into(),
            allow_remote: false,
        };
        let e = lan.address().unwrap_err().to_string();
        assert!(e.contains("vrpn.allow_remote"), "{e}");
        let lan = VrpnSettings {
            allow_remote: true,
            ..lan
        };
        assert!(lan.address().is_ok());
        let bad = VrpnSettings {
            listen: "localhost".into(),
            allow_remote: false,
        };
        assert!(bad
            .address()
            .unwrap_err()
            .to_string()
            .starts_with("vrpn.listen"));
    }

    #[test]
    fn the_quaternion_is_body_flu_to_room() {
        use crate::fusion::attitude_filter::AttitudeState;
        use crate::geometry::{RoomPoint, RoomVelocity};
        // Level, nose along room +X: FRD -> room flips y and z, so FLU -> room is identity.
        let level_x = Rotation3::from_matrix_unchecked(Matrix3::from_diagonal(
            &nalgebra::Vector3::new(1.0, -1.0, -1.0),
        ));
        let mut e = OutgoingEstimate {
            seq: 1,
            capture_us: 1,
            made_us: 1,
            arrival_us: 1,
            position: RoomPoint(nalgebra::Vector3::new(1.0, 2.0, 0.5)),
            covariance: Matrix3::identity(),
            velocity: RoomVelocity(nalgebra::Vector3::zeros()),
            velocity_covariance: Matrix3::identity(),
            reset_epoch: 0,
            cameras: 2,
            attitude: Some(AttitudeState {
                body_to_room: level_x,
                covariance: Matrix3::identity(),
                rate_room: nalgebra::Vector3::new(0.0, 0.0, 1.0),
                rate_covariance: Matrix3::identity(),
            }),
            kind: crate::fusion::FixKind::Pose,
        };
        let (p, q, _, dq) = report(&e).unwrap();
        assert_eq!(p, [1.0, 2.0, 0.5]);
        assert!((q[3] - 1.0).abs() < 1e-12, "{q:?}");
        // 1 rad/s about room Z over 0.1 s.
        assert!((dq[2] - (0.05f64).sin()).abs() < 1e-12, "{dq:?}");
        // Yawed 90 degrees left (nose along room +Y): FLU -> room is +90 about Z.
        e.attitude.as_mut().unwrap().body_to_room =
            Rotation3::from_axis_angle(&nalgebra::Vector3::z_axis(), std::f64::consts::FRAC_PI_2)
                * level_x;
        let (_, q, _, _) = report(&e).unwrap();
        let h = std::f64::consts::FRAC_PI_4;
        assert!(
            (q[2] - h.sin()).abs() < 1e-12 && (q[3] - h.cos()).abs() < 1e-12,
            "{q:?}"
        );
        // One light: identity; nothing non-finite goes out.
        e.attitude = None;
        assert_eq!(report(&e).unwrap().1, [0.0, 0.0, 0.0, 1.0]);
        e.position.0.x = f64::NAN;
        assert!(report(&e).is_none());
    }
}

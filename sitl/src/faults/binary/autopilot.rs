//! The binary cases' fake autopilot over UDP, TCP or a pty: HEARTBEAT at 1 Hz, TIMESYNC
//! answered from its boot clock, every VISION_POSITION_ESTIMATE checked against the light; the
//! case can cut its link, fill it with garbage or reboot it.

use std::io::{ErrorKind, Read as _, Write as _};
use std::net::{SocketAddr, TcpListener, TcpStream, UdpSocket};
use std::os::fd::FromRawFd as _;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

use fisheye_mocap::geometry::RoomToNed;
use fisheye_mocap::link::messages;
use mavlink::dialects::common::{
    MavAutopilot, MavMessage, MavModeFlag, MavState, MavType, HEARTBEAT_DATA, TIMESYNC_DATA,
};
use mavlink::{MavHeader, MavlinkVersion};
use nalgebra::Vector3;
use rand::{Rng as _, RngCore as _, SeedableRng as _};
use rand_chacha::ChaCha8Rng;

use super::{free_tcp_port, free_udp_port};

/// One VISION_POSITION_ESTIMATE as the fake autopilot got it.
#[derive(Debug, Clone, Copy)]
pub(super) struct Got {
    /// When it arrived, since the capture clock's zero.
    pub(super) at: Duration,
    pub(super) usec: u64,
    pub(super) error_m: f64,
    pub(super) reset_counter: u8,
}

/// What the fake autopilot received.
#[derive(Debug, Default)]
pub(super) struct Received {
    pub(super) vision: Vec<Got>,
    pub(super) nonfinite: u64,
    pub(super) origins: Vec<Duration>,
}

/// How the fake autopilot is reached.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(super) enum Transport {
    /// The daemon sends to `udpout:127.0.0.1:PORT`.
    Udp,
    /// The daemon connects to `tcpout:127.0.0.1:PORT`.
    Tcp,
    /// The daemon opens a pty's slave as `serial:PATH:115200`.
    Serial,
}

/// What the case asks of the fake autopilot.
#[derive(Default)]
pub(super) struct Controls {
    /// The link is down: UDP and TCP close their sockets; on a serial line what the daemon
    /// sends is lost and nothing comes back (a UART without flow control whose far end is gone:
    /// its bytes still leave at the baud rate).
    pub(super) cut: AtomicBool,
    /// Random bytes and broken MAVLink frames go to the daemon between the heartbeats.
    pub(super) garbage: AtomicBool,
    /// Ask for an autopilot reboot: the link drops for 2 s and comes back with the boot clock
    /// restarted.
    pub(super) reboot: AtomicBool,
    pub(super) stop: AtomicBool,
}

/// A fake autopilot: HEARTBEAT at 1 Hz, TIMESYNC answered from its boot clock, every vision
/// message checked against the light's place.
pub(super) struct FakeAutopilot {
    pub(super) controls: Arc<Controls>,
    pub(super) received: Arc<Mutex<Received>>,
    pub(super) handle: Option<JoinHandle<anyhow::Result<()>>>,
    /// The address to give the daemon.
    pub(super) address: String,
}

pub(super) enum Conn {
    Udp(Option<UdpSocket>, Option<SocketAddr>),
    Tcp(Option<TcpListener>, Option<TcpStream>),
    Serial(std::fs::File, libc::c_int),
}

impl FakeAutopilot {
    pub(super) fn start(
        transport: Transport,
        truth: Vector3<f64>,
        t0: Instant,
    ) -> anyhow::Result<Self> {
        let (conn, address, port) = match transport {
            Transport::Udp => {
                let port = free_udp_port()?;
                (
                    Conn::Udp(Some(bind_udp(port)?), None),
                    format!("udpout:127.0.0.1:{port}"),
                    port,
                )
            }
            Transport::Tcp => {
                let port = free_tcp_port()?;
                (
                    Conn::Tcp(Some(listen_tcp(port)?), None),
                    format!("tcpout:127.0.0.1:{port}"),
                    port,
                )
            }
            Transport::Serial => {
                let (master, path, slave) = pty()?;
                (
                    Conn::Serial(master, slave),
                    format!("serial:{path}:115200"),
                    0,
                )
            }
        };
        let controls = Arc::new(Controls::default());
        let received = Arc::new(Mutex::new(Received::default()));
        let (c, r) = (controls.clone(), received.clone());
        let handle = std::thread::spawn(move || serve(conn, port, &c, &r, truth, t0));
        Ok(Self {
            controls,
            received,
            handle: Some(handle),
            address,
        })
    }

    pub(super) fn finish(mut self) -> anyhow::Result<Received> {
        self.controls.stop.store(true, Ordering::Relaxed);
        if let Some(h) = self.handle.take() {
            h.join()
                .map_err(|_| anyhow::anyhow!("the fake autopilot panicked"))??;
        }
        Ok(std::mem::take(&mut *lock(&self.received)))
    }
}

pub(super) fn lock(r: &Mutex<Received>) -> std::sync::MutexGuard<'_, Received> {
    r.lock().unwrap_or_else(|e| e.into_inner())
}

pub(super) fn bind_udp(port: u16) -> std::io::Result<UdpSocket> {
    let s = UdpSocket::bind(("127.0.0.1", port))?;
    s.set_nonblocking(true)?;
    Ok(s)
}

pub(super) fn listen_tcp(port: u16) -> std::io::Result<TcpListener> {
    let l = TcpListener::bind(("127.0.0.1", port))?;
    l.set_nonblocking(true)?;
    Ok(l)
}

/// A raw pty pair: the master (ours, non-blocking), the slave's path and its descriptor, kept
/// open so that the master never reads end of file while the daemon reopens the line.
pub(super) fn pty() -> anyhow::Result<(std::fs::File, String, libc::c_int)> {
    let (mut master, mut slave) = (0, 0);
    let mut name = [0 as libc::c_char; 128];
    // SAFETY: openpty writes two descriptors and a NUL-terminated name into the buffers given.
    let r = unsafe {
        libc::openpty(
            &mut master,
            &mut slave,
            name.as_mut_ptr(),
            std::ptr::null(),
            std::ptr::null(),
        )
    };
    anyhow::ensure!(r == 0, "openpty: {}", std::io::Error::last_os_error());
    // SAFETY: `slave` and `master` are valid descriptors; termios is plain data.
    unsafe {
        let mut t: libc::termios = std::mem::zeroed();
        libc::tcgetattr(slave, &mut t);
        libc::cfmakeraw(&mut t);
        libc::tcsetattr(slave, libc::TCSANOW, &t);
        let fl = libc::fcntl(master, libc::F_GETFL);
        libc::fcntl(master, libc::F_SETFL, fl | libc::O_NONBLOCK);
    }
    // SAFETY: openpty NUL-terminated the name.
    let path = unsafe { std::ffi::CStr::from_ptr(name.as_ptr()) }
        .to_string_lossy()
        .into_owned();
    // SAFETY: `master` is a valid descriptor that nothing else owns.
    Ok((unsafe { std::fs::File::from_raw_fd(master) }, path, slave))
}

/// Splits whole MAVLink 2 frames off the front of `buf`: bytes that start none are dropped; a
/// start byte whose declared frame is not all there yet waits for the rest, and one whose
/// frame fails its CRC is skipped by one byte.
pub(super) fn frames_in(buf: &mut Vec<u8>) -> Vec<Vec<u8>> {
    let mut out = Vec::new();
    loop {
        match buf.iter().position(|&b| b == mavlink::MAV_STX_V2) {
            Some(p) => {
                buf.drain(..p);
            }
            None => {
                buf.clear();
                return out;
            }
        }
        if buf.len() < 10 {
            return out;
        }
        let signed = buf[2] & 1 == 1;
        let n = 10 + buf[1] as usize + 2 + if signed { 13 } else { 0 };
        if buf.len() < n {
            return out;
        }
        let f: Vec<u8> = buf[..n].to_vec();
        let mut r = mavlink::MavlinkReader::new(f.as_slice());
        if r.read_message::<MavMessage>(MavlinkVersion::V2).is_ok() {
            out.push(f);
            buf.drain(..n);
        } else {
            buf.drain(..1);
        }
    }
}

pub(super) fn encode(msg: &MavMessage, seq: &mut u8) -> Vec<u8> {
    *seq = seq.wrapping_add(1);
    let mut out = Vec::with_capacity(64);
    let h = MavHeader {
        system_id: 1,
        component_id: 1,
        sequence: *seq,
    };
    let _ = mavlink::write_v2_msg(&mut out, h, msg);
    out
}

/// The fake autopilot's HEARTBEAT (an ArduPilot copter on the ground).
pub(super) fn heartbeat() -> MavMessage {
    MavMessage::HEARTBEAT(HEARTBEAT_DATA {
        custom_mode: 0,
        mavtype: MavType::MAV_TYPE_QUADROTOR,
        autopilot: MavAutopilot::MAV_AUTOPILOT_ARDUPILOTMEGA,
        base_mode: MavModeFlag::MAV_MODE_FLAG_CUSTOM_MODE_ENABLED,
        system_status: MavState::MAV_STATE_STANDBY,
        mavlink_version: 3,
    })
}

/// The fake autopilot's loop.
pub(super) fn serve(
    mut conn: Conn,
    port: u16,
    c: &Controls,
    r: &Mutex<Received>,
    truth: Vector3<f64>,
    t0: Instant,
) -> anyhow::Result<()> {
    let room = RoomToNed::new(0.0);
    let mut rng = ChaCha8Rng::seed_from_u64(0x9a7b);
    let mut boot = Instant::now();
    let mut seq = 0u8;
    let mut inbuf = Vec::new();
    let mut chunk = vec![0u8; 65536];
    let mut last_beat = Instant::now() - Duration::from_secs(2);
    let mut last_garbage = Instant::now();
    let mut down_until: Option<Instant> = None;
    while !c.stop.load(Ordering::Relaxed) {
        if c.reboot.swap(false, Ordering::Relaxed) {
            down_until = Some(Instant::now() + Duration::from_secs(2));
        }
        let down = c.cut.load(Ordering::Relaxed) || down_until.is_some_and(|t| Instant::now() < t);
        if down_until.is_some_and(|t| Instant::now() >= t) {
            down_until = None;
            boot = Instant::now();
        }
        // Open or close the transport as the case asks.
        match &mut conn {
            Conn::Udp(s, peer) => {
                if down && s.is_some() {
                    *s = None;
                    *peer = None;
                } else if !down && s.is_none() {
                    *s = Some(bind_udp(port)?);
                }
            }
            Conn::Tcp(l, s) => {
                if down && l.is_some() {
                    *l = None;
                    *s = None;
                } else if !down && l.is_none() {
                    *l = Some(listen_tcp(port)?);
                }
                if let (Some(l), None) = (l.as_ref(), s.as_ref()) {
                    if let Ok((sock, _)) = l.accept() {
                        sock.set_nonblocking(true)?;
                        sock.set_nodelay(true)?;
                        *s = Some(sock);
                    }
                }
            }
            Conn::Serial(..) => {}
        }
        if down {
            if let Conn::Serial(m, _) = &mut conn {
                while matches!(m.read(&mut chunk), Ok(n) if n > 0) {}
            }
            std::thread::sleep(Duration::from_millis(2));
            continue;
        }
        // Read what came.
        let mut got_any = false;
        loop {
            let n = match &mut conn {
                Conn::Udp(Some(s), peer) => match s.recv_from(&mut chunk) {
                    Ok((n, from)) => {
                        *peer = Some(from);
                        n
                    }
                    Err(_) => 0,
                },
                Conn::Tcp(_, s @ Some(_)) => {
                    match s.as_mut().map(|k| k.read(&mut chunk)) {
                        Some(Ok(0)) => {
                            // The daemon closed; it will connect again.
                            *s = None;
                            0
                        }
                        Some(Ok(n)) => n,
                        Some(Err(e)) if e.kind() == ErrorKind::WouldBlock => 0,
                        _ => {
                            *s = None;
                            0
                        }
                    }
                }
                Conn::Serial(m, _) => m.read(&mut chunk).unwrap_or(0),
                _ => 0,
            };
            if n == 0 {
                break;
            }
            got_any = true;
            inbuf.extend_from_slice(&chunk[..n]);
        }
        let mut replies = Vec::new();
        for f in frames_in(&mut inbuf) {
            let mut rd = mavlink::MavlinkReader::new(f.as_slice());
            let Ok((_, msg)) = rd.read_message::<MavMessage>(MavlinkVersion::V2) else {
                continue;
            };
            match msg {
                MavMessage::VISION_POSITION_ESTIMATE(v) => {
                    let mut g = lock(r);
                    let raw = [v.x, v.y, v.z, v.roll, v.pitch, v.yaw];
                    if !raw.iter().chain(v.covariance.iter()).all(|x| x.is_finite()) {
                        g.nonfinite += 1;
                    }
                    if let Some((ned, _)) = messages::decode_vision_position(&v) {
                        let p = room.vector_from_ned(&ned);
                        g.vision.push(Got {
                            at: t0.elapsed(),
                            usec: v.usec,
                            error_m: (p - truth).norm(),
                            reset_counter: v.reset_counter,
                        });
                    }
                }
                #[allow(deprecated)]
                MavMessage::SET_GPS_GLOBAL_ORIGIN(_) => lock(r).origins.push(t0.elapsed()),
                MavMessage::TIMESYNC(t) if t.tc1 == 0 => {
                    replies.push(MavMessage::TIMESYNC(TIMESYNC_DATA {
                        tc1: boot.elapsed().as_nanos() as i64,
                        ts1: t.ts1,
                        target_system: 0,
                        target_component: 0,
                    }))
                }
                _ => {}
            }
        }
        let mut out: Vec<u8> = Vec::new();
        for m in &replies {
            out.extend(encode(m, &mut seq));
        }
        if last_beat.elapsed() >= Duration::from_secs(1) {
            last_beat = Instant::now();
            out.extend(encode(&heartbeat(), &mut seq));
        }
        if c.garbage.load(Ordering::Relaxed) && last_garbage.elapsed() >= Duration::from_millis(5) {
            last_garbage = Instant::now();
            let mut g = vec![0u8; rng.random_range(1..300)];
            rng.fill_bytes(&mut g);
            // Now and then a frame that starts right and ends wrong.
            if rng.random_bool(0.3) {
                let mut bad = encode(
                    &MavMessage::TIMESYNC(TIMESYNC_DATA {
                        tc1: 0,
                        ts1: rng.random(),
                        target_system: 0,
                        target_component: 0,
                    }),
                    &mut seq,
                );
                if let Some(b) = bad.last_mut() {
                    *b ^= 0x5a;
                }
                g.extend(bad);
            }
            out.extend(g);
        }
        if !out.is_empty() {
            match &mut conn {
                Conn::Udp(Some(s), Some(peer)) => {
                    for piece in out.chunks(1024) {
                        let _ = s.send_to(piece, *peer);
                    }
                }
                Conn::Tcp(_, Some(s)) => {
                    let _ = s.write_all(&out);
                }
                Conn::Serial(m, _) => {
                    let _ = m.write_all(&out);
                }
                _ => {}
            }
        }
        if !got_any {
            std::thread::sleep(Duration::from_millis(1));
        }
    }
    if let Conn::Serial(_, slave) = conn {
        // SAFETY: the slave descriptor is ours and closed once.
        unsafe { libc::close(slave) };
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn whole_frames_are_split_off_and_garbage_between_them_dropped() {
        let mut seq = 0;
        let hb = encode(&heartbeat(), &mut seq);
        // A stray start byte (its declared frame fails the CRC) before a whole frame.
        let mut buf = vec![1, 2, mavlink::MAV_STX_V2, 9, 0];
        buf.extend(&hb);
        buf.extend(&hb[..5]);
        let f = frames_in(&mut buf);
        assert_eq!(f.len(), 1);
        assert_eq!(f[0], hb);
        // The half frame waits for the rest.
        assert_eq!(buf, hb[..5].to_vec());
        buf.extend(&hb[5..]);
        assert_eq!(frames_in(&mut buf).len(), 1);
        assert!(buf.is_empty());
    }
}

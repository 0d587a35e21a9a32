//! The good frame source of the binary cases: every camera's frame at the camera rate, each
//! acknowledged before the next set.

use std::io::{Read as _, Write as _};
use std::net::{SocketAddr, TcpStream};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

use fisheye_mocap::detect::Frame;
use fisheye_mocap::source::stream;

/// What the good source saw.
#[derive(Debug, Default)]
pub(super) struct FeedStats {
    pub(super) sets: u64,
    /// The longest wait between two frame sets' acknowledgements.
    pub(super) max_ack_gap: Duration,
    pub(super) error: Option<String>,
}

/// The good frame source: every camera's frame at the camera rate, stamped with the capture
/// clock, each acknowledged before the next set.
pub(super) struct Feeder {
    pub(super) stop: Arc<AtomicBool>,
    pub(super) handle: Option<JoinHandle<FeedStats>>,
}

impl Feeder {
    pub(super) fn start(
        addr: SocketAddr,
        frames: Arc<Vec<Vec<Frame>>>,
        rate_hz: f64,
        t0: Instant,
    ) -> Self {
        let stop = Arc::new(AtomicBool::new(false));
        let s = stop.clone();
        let handle = std::thread::spawn(move || {
            let mut st = FeedStats::default();
            if let Err(e) = feed(addr, &frames, rate_hz, t0, &s, &mut st) {
                st.error = Some(format!("frame set {}: {e}", st.sets));
            }
            st
        });
        Self {
            stop,
            handle: Some(handle),
        }
    }

    pub(super) fn finish(mut self) -> FeedStats {
        self.stop.store(true, Ordering::Relaxed);
        self.handle
            .take()
            .and_then(|h| h.join().ok())
            .unwrap_or_default()
    }
}

pub(super) fn feed(
    addr: SocketAddr,
    frames: &[Vec<Frame>],
    rate_hz: f64,
    t0: Instant,
    stop: &AtomicBool,
    st: &mut FeedStats,
) -> std::io::Result<()> {
    let mut sock = TcpStream::connect(addr)?;
    sock.set_nodelay(true)?;
    sock.set_read_timeout(Some(Duration::from_secs(5)))?;
    let period = Duration::from_secs_f64(1.0 / rate_hz);
    let mut next = Instant::now();
    let mut last_ack = Instant::now();
    let mut wire = Vec::new();
    let mut k = 0usize;
    while !stop.load(Ordering::Relaxed) {
        let ts = t0.elapsed().as_micros() as u64;
        wire.clear();
        for (i, cam) in frames.iter().enumerate() {
            let mut f = cam[k % cam.len()].clone();
            f.seq = k as u64;
            f.timestamp_us = ts;
            stream::encode_grey_frame(i as u32, &f, &mut wire);
        }
        sock.write_all(&wire)?;
        for _ in frames {
            let mut b = [0u8; 16];
            sock.read_exact(&mut b)?;
            stream::decode_ack(&b)?;
        }
        st.max_ack_gap = st.max_ack_gap.max(last_ack.elapsed());
        last_ack = Instant::now();
        st.sets += 1;
        k += 1;
        next += period;
        if let Some(d) = next.checked_duration_since(Instant::now()) {
            std::thread::sleep(d);
        } else {
            next = Instant::now();
        }
    }
    Ok(())
}

//! The frame stream under hostile or broken senders: oversized headers, wrong sizes, unknown
//! camera ids, too many connections, a sender that dribbles one byte at a time. In each case
//! the daemon drops the bad connection, keeps serving good ones, and its memory stays bounded.

mod common;

use std::sync::atomic::Ordering;
use std::time::Duration;

use fisheye_mocap::daemon::{Daemon, DaemonOptions};
use fisheye_mocap::source::stream::{self, Header, PixelFormat};
use nalgebra::Vector3;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use tokio::io::{AsyncReadExt, AsyncWriteExt};
use tokio::net::TcpStream;

async fn start(edit: impl FnOnce(&mut fisheye_mocap::config::Config)) -> Daemon {
    let mut cfg = common::daemon::config("127.0.0.1:0", "udpout:127.0.0.1:9", "");
    edit(&mut cfg);
    Daemon::start(
        &cfg,
        &DaemonOptions {
            dry_run: true,
            ..DaemonOptions::default()
        },
    )
    .await
    .unwrap()
}

/// True when the daemon closed `sock` within 5 s.
async fn closed(sock: &mut TcpStream) -> bool {
    let mut b = [0u8; 16];
    matches!(
        tokio::time::timeout(Duration::from_secs(5), sock.read(&mut b)).await,
        Ok(Ok(0)) | Ok(Err(_))
    )
}

/// One good frame in, its acknowledgement back.
async fn good_frame_is_served(d: &Daemon, seq: u64) {
    let cfg = common::daemon::config("127.0.0.1:0", "udpout:127.0.0.1:9", "");
    let cams = cfg.cameras().unwrap();
    let mut good = TcpStream::connect(d.listening.tcp().unwrap())
        .await
        .unwrap();
    let mut rng = ChaCha8Rng::seed_from_u64(seq);
    let f = common::daemon::frame_of(&cams[0], &Vector3::new(0.0, 0.0, 1.0), seq, 5, &mut rng);
    stream::write_grey_frame(&mut good, 0, &f).await.unwrap();
    let ack = tokio::time::timeout(Duration::from_secs(5), stream::read_ack(&mut good))
        .await
        .expect("no acknowledgement in 5 s")
        .unwrap();
    assert_eq!(ack, (0, seq));
}

fn resident_bytes() -> u64 {
    let statm = std::fs::read_to_string("/proc/self/statm").unwrap_or_default();
    let pages: u64 = statm
        .split_whitespace()
        .nth(1)
        .and_then(|v| v.parse().ok())
        .unwrap_or(0);
    pages * 4096
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn headers_alone_cannot_make_the_daemon_allocate() {
    let d = start(|_| {}).await;
    let before = resident_bytes();
    // Eight connections, each a header for 8192 x 8192 RGB (201 MB) and 1 kB of payload.
    let h = Header {
        format: PixelFormat::Rgb8,
        camera: 0,
        width: 8192,
        height: 8192,
        seq: 0,
        timestamp_us: 0,
        payload_len: 8192 * 8192 * 3,
    };
    let mut socks = Vec::new();
    for _ in 0..8 {
        let mut s = TcpStream::connect(d.listening.tcp().unwrap())
            .await
            .unwrap();
        s.write_all(&h.encode()).await.unwrap();
        let _ = s.write_all(&[0u8; 1024]).await;
        socks.push(s);
    }
    for s in &mut socks {
        assert!(
            closed(s).await,
            "a frame of the wrong size must drop its connection"
        );
    }
    let grown = resident_bytes().saturating_sub(before);
    assert!(
        grown < 64 << 20,
        "resident memory grew {} MB on headers alone",
        grown >> 20
    );
    assert!(d.stats.bad_connections.load(Ordering::Relaxed) >= 8);
    good_frame_is_served(&d, 3).await;
    d.stop().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn unknown_camera_ids_are_discarded_and_the_connection_goes_on() {
    let d = start(|_| {}).await;
    let cfg = common::daemon::config("127.0.0.1:0", "udpout:127.0.0.1:9", "");
    let cams = cfg.cameras().unwrap();
    let mut s = TcpStream::connect(d.listening.tcp().unwrap())
        .await
        .unwrap();
    let mut rng = ChaCha8Rng::seed_from_u64(4);
    let f = common::daemon::frame_of(&cams[0], &Vector3::new(0.0, 0.0, 1.0), 11, 5, &mut rng);
    stream::write_grey_frame(&mut s, 42, &f).await.unwrap();
    stream::write_grey_frame(&mut s, 0, &f).await.unwrap();
    for want in [(42, 11), (0, 11)] {
        let ack = tokio::time::timeout(Duration::from_secs(5), stream::read_ack(&mut s))
            .await
            .unwrap()
            .unwrap();
        assert_eq!(ack, want);
    }
    assert_eq!(d.stats.frames_unknown_camera.load(Ordering::Relaxed), 1);
    d.stop().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn connections_beyond_the_limit_are_refused_and_slots_come_back() {
    let d = start(|c| c.stream.max_connections = 3).await;
    let addr = d.listening.tcp().unwrap();
    let mut held = Vec::new();
    for _ in 0..3 {
        held.push(TcpStream::connect(addr).await.unwrap());
    }
    tokio::time::sleep(Duration::from_millis(100)).await;
    let mut extra = TcpStream::connect(addr).await.unwrap();
    assert!(
        closed(&mut extra).await,
        "the fourth connection must be refused"
    );
    assert_eq!(d.stats.refused_connections.load(Ordering::Relaxed), 1);
    held.clear();
    tokio::time::sleep(Duration::from_millis(200)).await;
    good_frame_is_served(&d, 5).await;
    d.stop().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_sender_of_one_byte_a_second_is_dropped() {
    let d = start(|c| c.stream.frame_timeout_ms = 300).await;
    let mut s = TcpStream::connect(d.listening.tcp().unwrap())
        .await
        .unwrap();
    let mut dropped = false;
    for b in stream::MAGIC.iter().chain([1u8, 0, 0, 0].iter()) {
        if s.write_all(&[*b]).await.is_err() {
            dropped = true;
            break;
        }
        tokio::time::sleep(Duration::from_millis(200)).await;
    }
    assert!(
        dropped || closed(&mut s).await,
        "a frame must complete within frame_timeout_ms"
    );
    assert!(d.stats.bad_connections.load(Ordering::Relaxed) >= 1);
    good_frame_is_served(&d, 6).await;
    d.stop().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn stop_waits_for_every_worker_even_with_a_source_connected() {
    let d = start(|_| {}).await;
    // A source that stays connected, mid-stream.
    let mut s = TcpStream::connect(d.listening.tcp().unwrap())
        .await
        .unwrap();
    good_frame_is_served(&d, 8).await;
    s.write_all(&stream::MAGIC).await.unwrap();
    let t0 = std::time::Instant::now();
    assert_eq!(d.stop().await, 0, "worker threads still running after stop");
    assert!(
        t0.elapsed() < Duration::from_secs(3),
        "stop took {:?}",
        t0.elapsed()
    );
    assert!(closed(&mut s).await);
}

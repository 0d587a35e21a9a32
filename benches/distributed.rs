//! Cameras on several hosts (issue 16): 8 cameras x 120 Hz from two camera-node processes over
//! Zenoh on loopback into one fusion node.
//!
//! `cargo bench --bench distributed` starts the real `fisheye-mocap run` as the fusion node with
//! eight `source = "zenoh"` cameras (the four of config/four-camera.toml, each twice), and this
//! bench again twice as camera nodes (`--node`), each publishing four cameras' detections at
//! 120 Hz for 14 s on the shared time base: the point a light on a small circle projects to
//! through each camera's lens, stamped with the time it is published. Detection itself is left
//! out (it runs on the camera hosts; `cargo bench --bench latency` measures it), so what is
//! measured is what the network and the fusion of eight cameras add. A fake autopilot on
//! loopback UDP receives the messages. Read off:
//!
//! * transit, publish -> the fusion node has the message, from the fusion node's status line
//!   (`capture -> here` per camera; one host, so one clock);
//! * the fusion node's own cost, message in -> MAVLink written (its `latency p50/p99`);
//! * end to end, publish -> VISION_POSITION_ESTIMATE received by the autopilot (the message's
//!   `usec` is the capture time on the fusion node's clock, which is the bench's: one host).
//!
//! It runs twice: at normal priority, then with the fusion node and the camera nodes at
//! SCHED_FIFO 10 as the shipped systemd units run them (skipped, saying so, where `chrt -f` is
//! not permitted).
//!
//! The first status interval with traffic (the nodes joining: their sessions' first messages
//! and first clock measurements) is reported on its own; the figures are the steady state after
//! it. Figures go to BENCHMARKS.md.

#[path = "common/realtime.rs"]
mod realtime;

use std::io::{BufRead, BufReader};
use std::net::UdpSocket;
use std::process::Stdio;
use std::time::{Duration, Instant};

use fisheye_mocap::config::{CameraSource, Config};
use fisheye_mocap::geometry::RoomPoint;
use fisheye_mocap::net::{CameraPublisher, TimeBase, ZenohSettings};
use fisheye_mocap::pipeline::{DetectedBlob, Detections, TrackStatus};
use mavlink::dialects::common::MavMessage;
use mavlink::MavlinkVersion;
use nalgebra::Vector3;

const RATE_HZ: f64 = 120.0;
const SECONDS: f64 = 14.0;
const NODES: usize = 2;

fn main() {
    let args: Vec<String> = std::env::args().collect();
    if let Some(i) = args.iter().position(|a| a == "--node") {
        node(&args[i + 1], &args[i + 2..]);
        return;
    }
    experiment(false);
    // As the shipped systemd units run them: the fusion node and the camera nodes at
    // SCHED_FIFO 10 (chrt -f; root or CAP_SYS_NICE).
    if realtime::permitted() {
        println!();
        experiment(true);
    } else {
        println!(
            "\nchrt -f {} is not permitted here: the real-time run is skipped",
            realtime::PRIORITY
        );
    }
}

/// One run: the fusion node, two camera nodes and the autopilot; prints the figures.
fn experiment(realtime: bool) {
    let ap = UdpSocket::bind("127.0.0.1:0").unwrap();
    ap.set_read_timeout(Some(Duration::from_millis(1))).unwrap();
    let port = ap.local_addr().unwrap().port();
    let zport = std::net::TcpListener::bind("127.0.0.1:0")
        .unwrap()
        .local_addr()
        .unwrap()
        .port();
    let base = std::fs::read_to_string(concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/config/four-camera.toml"
    ))
    .unwrap();
    let mut cfg = Config::parse(&base, std::path::Path::new("config/four-camera.toml"))
        .expect("config/four-camera.toml must load");
    let four = cfg.cameras.clone();
    cfg.cameras.clear();
    for copy in 0..2 {
        for c in &four {
            let mut c = c.clone();
            c.name = format!("{}-{copy}", c.name);
            c.id = cfg.cameras.len() as u32;
            c.source = CameraSource::Zenoh;
            cfg.cameras.push(c);
        }
    }
    let endpoint = format!("tcp/127.0.0.1:{zport}");
    cfg.zenoh = Some(ZenohSettings::loopback(
        "bench",
        Some(&endpoint),
        Some(&endpoint),
    ));
    cfg.link.address = format!("udpout:127.0.0.1:{port}");
    cfg.link.rate_hz = 1000.0;
    cfg.link.timestamps = fisheye_mocap::config::TimestampSource::Source;
    cfg.stream.listen = "127.0.0.1:0".into();
    let dir = tempfile::tempdir().unwrap();
    let cfg_path = dir.path().join("eight.toml");
    std::fs::write(&cfg_path, toml::to_string(&cfg).unwrap()).unwrap();
    let cfg = Config::load(&cfg_path).unwrap();

    let mut fusion = realtime::command(env!("CARGO_BIN_EXE_fisheye-mocap"), realtime)
        .args(["run", "--status-every", "4", "--config"])
        .arg(&cfg_path)
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    let stderr = fusion.stderr.take().unwrap();
    let (tx, rx) = std::sync::mpsc::channel::<String>();
    let log = std::thread::spawn(move || {
        let mut all = Vec::new();
        for l in BufReader::new(stderr).lines().map_while(Result::ok) {
            let _ = tx.send(l.clone());
            all.push(l);
        }
        all
    });
    // The fusion node's session is up once its frame stream is.
    let t = Instant::now();
    while !rx
        .recv_timeout(Duration::from_secs(20))
        .is_ok_and(|l| l.contains("frame stream listening"))
    {
        assert!(
            t.elapsed() < Duration::from_secs(20),
            "the fusion node did not start"
        );
    }
    let start_ms = now_ms() + 2000;
    let per_node = cfg.cameras.len() / NODES;
    let nodes: Vec<_> = (0..NODES)
        .map(|k| {
            let names: Vec<String> = cfg.cameras[k * per_node..(k + 1) * per_node]
                .iter()
                .map(|c| c.name.clone())
                .collect();
            realtime::command(std::env::current_exe().unwrap(), realtime)
                .arg("--node")
                .arg(&cfg_path)
                .arg(start_ms.to_string())
                .args(&names)
                .spawn()
                .unwrap()
        })
        .collect();
    // The autopilot: every VISION_POSITION_ESTIMATE, its capture time against now.
    let mut e2e: Vec<f64> = Vec::new();
    let mut buf = [0u8; 2048];
    let until = Instant::now()
        + Duration::from_millis(start_ms.saturating_sub(now_ms()))
        + Duration::from_secs_f64(SECONDS + 0.5);
    while Instant::now() < until {
        if let Ok((len, _)) = ap.recv_from(&mut buf) {
            let now = fisheye_mocap::clock::now_us();
            // The first 2 s of traffic are the start-up interval's.
            let steady = now_ms() >= start_ms + 2000;
            let mut r = mavlink::MavlinkReader::new(&buf[..len]);
            while let Ok((_, m)) = r.read_message::<MavMessage>(MavlinkVersion::V2) {
                if let (MavMessage::VISION_POSITION_ESTIMATE(v), true) = (m, steady) {
                    e2e.push(now.saturating_sub(v.usec) as f64);
                }
            }
        }
    }
    for mut n in nodes {
        assert!(n.wait().unwrap().success(), "a camera node failed");
    }
    std::thread::sleep(Duration::from_millis(500));
    // SAFETY: SIGTERM to our own child.
    unsafe { libc::kill(fusion.id() as i32, libc::SIGTERM) };
    let _ = fusion.wait();
    let lines = log.join().unwrap();
    // The status lines of the flight (the last ones cover the end, with no traffic).
    let status: Vec<&String> = lines.iter().filter(|l| l.contains("latency p50")).collect();
    // The first interval with traffic holds the nodes' start (their first clock measurement,
    // the sessions' first messages): reported on its own, the rest is the steady state.
    let first = status
        .iter()
        .position(|l| !numbers_after(l, "capture -> here p50 ").is_empty())
        .unwrap_or(0);
    let startup: Vec<(f64, f64)> = status
        .get(first)
        .map(|l| numbers_after(l, "capture -> here p50 "))
        .unwrap_or_default();
    let mut transit = Vec::new();
    let mut fusion_p99 = Vec::new();
    for l in status.iter().skip(first + 1) {
        for (p50, p99) in numbers_after(l, "capture -> here p50 ") {
            transit.push((p50, p99));
        }
        if let Some((p50, p99)) = numbers_after(l, "latency p50 ").into_iter().next() {
            if p50 > 0.0 {
                fusion_p99.push((p50, p99));
            }
        }
    }
    e2e.sort_by(|a, b| a.total_cmp(b));
    let pct = |p: f64| e2e[((e2e.len() - 1) as f64 * p).round() as usize];
    assert!(
        e2e.len() as f64 > 0.8 * (SECONDS - 2.0) * RATE_HZ,
        "the autopilot received {} estimates\n{}",
        e2e.len(),
        lines.join("\n")
    );
    assert!(
        !transit.is_empty(),
        "no transit figures in the status lines"
    );
    println!(
        "8 cameras x {RATE_HZ} Hz from {NODES} camera nodes over Zenoh (loopback TCP), {SECONDS} s{}",
        if realtime {
            ", the fusion node and the camera nodes at SCHED_FIFO 10"
        } else {
            ""
        }
    );
    println!(
        "  start-up interval (the nodes joining; not in the figures below): transit p99 {:.0}-{:.0} us",
        min(startup.iter().map(|t| t.1)),
        max(startup.iter().map(|t| t.1)),
    );
    println!(
        "  transit, publish -> fusion node, per camera and 4 s interval: p50 {:.0}-{:.0} us, p99 {:.0}-{:.0} us ({} of {} figures over the 1 ms target)",
        min(transit.iter().map(|t| t.0)),
        max(transit.iter().map(|t| t.0)),
        min(transit.iter().map(|t| t.1)),
        max(transit.iter().map(|t| t.1)),
        transit.iter().filter(|t| t.1 > 1000.0).count(),
        transit.len()
    );
    println!(
        "  fusion node, message in -> MAVLink written, per 4 s interval: p50 {:.0}-{:.0} us, p99 {:.0}-{:.0} us ({} of {} intervals over the 2 ms target)",
        min(fusion_p99.iter().map(|t| t.0)),
        max(fusion_p99.iter().map(|t| t.0)),
        min(fusion_p99.iter().map(|t| t.1)),
        max(fusion_p99.iter().map(|t| t.1)),
        fusion_p99.iter().filter(|t| t.1 > 2000.0).count(),
        fusion_p99.len()
    );
    println!(
        "  end to end, publish -> VISION_POSITION_ESTIMATE received: {} messages, p50 {:.0} us, p99 {:.0} us, max {:.0} us",
        e2e.len(),
        pct(0.5),
        pct(0.99),
        pct(1.0)
    );
    for l in status {
        println!("  | {}", l.split("INFO").last().unwrap_or(l).trim());
    }
}

fn min(v: impl Iterator<Item = f64>) -> f64 {
    v.fold(f64::INFINITY, f64::min)
}

fn max(v: impl Iterator<Item = f64>) -> f64 {
    v.fold(f64::NEG_INFINITY, f64::max)
}

/// Every "`key`A us p99 B" in `line`, as (A, B).
fn numbers_after(line: &str, key: &str) -> Vec<(f64, f64)> {
    line.match_indices(key)
        .filter_map(|(i, _)| {
            let rest = &line[i + key.len()..];
            let mut words = rest.split_whitespace();
            let a: f64 = words.next()?.parse().ok()?;
            let _us = words.next()?;
            let _p99 = words.next()?;
            let b: f64 = words.next()?.parse().ok()?;
            Some((a, b))
        })
        .collect()
}

fn now_ms() -> u64 {
    std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .unwrap()
        .as_millis() as u64
}

/// A camera node: `names`' detections of a light on a 5 cm circle at 1 m, published at
/// `RATE_HZ` from `start_ms` (CLOCK_REALTIME) for `SECONDS`, stamped with the time of
/// publishing.
fn node(cfg_path: &str, rest: &[String]) {
    let start_ms: u64 = rest[0].parse().unwrap();
    let names = &rest[1..];
    let cfg = Config::load(std::path::Path::new(cfg_path)).unwrap();
    let cams = cfg.cameras().unwrap();
    let mut z = cfg.zenoh.clone().unwrap();
    z.time_base = fisheye_mocap::net::TimeBaseSetting::Shared;
    let rt = tokio::runtime::Builder::new_multi_thread()
        .worker_threads(1)
        .enable_all()
        .build()
        .unwrap();
    let session = rt.block_on(fisheye_mocap::net::open(&z, false)).unwrap();
    let mine: Vec<(usize, CameraPublisher)> = names
        .iter()
        .map(|n| {
            let i = cfg.cameras.iter().position(|c| &c.name == n).unwrap();
            let p = rt
                .block_on(CameraPublisher::declare(
                    &session,
                    &z.rig,
                    n,
                    TimeBase::Shared,
                ))
                .unwrap();
            (i, p)
        })
        .collect();
    let wait = (start_ms as i64 * 1000 - fisheye_mocap::clock::realtime_us()).max(0);
    std::thread::sleep(Duration::from_micros(wait as u64));
    let period = Duration::from_secs_f64(1.0 / RATE_HZ);
    let t0 = Instant::now();
    for k in 0..(SECONDS * RATE_HZ) as u64 {
        let due = t0 + period * k as u32;
        match due.checked_duration_since(Instant::now()) {
            Some(w) => std::thread::sleep(w),
            // A camera that falls behind loses frames; it does not send them in a burst.
            None if Instant::now() - due > period => continue,
            None => {}
        }
        let a = k as f64 / RATE_HZ;
        let p = Vector3::new(0.05 * a.cos(), 0.1 + 0.05 * a.sin(), 1.0);
        for (i, publisher) in &mine {
            let Some(px) = cams[*i].project_room(&RoomPoint(p)) else {
                continue;
            };
            let mut d = Detections::empty(
                cfg.cameras[*i].id,
                k,
                fisheye_mocap::clock::now_us(),
                TrackStatus::Tracked,
            );
            d.blobs = vec![DetectedBlob::isotropic(px, 0.03, 2000.0, 12)];
            d.candidates = 1;
            d.detect_us = 50;
            publisher.publish(&d).unwrap();
        }
    }
    std::thread::sleep(Duration::from_millis(200));
    drop(mine);
    let _ = rt.block_on(async { session.close().await });
}

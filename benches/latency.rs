//! End-to-end latency of the daemon: 4 cameras at 120 Hz, 1280x800.
//!
//! `cargo bench --bench latency` starts the real `fisheye-mocap run` as a child process with a
//! four-camera config, streams pre-rendered frames (a light moving slowly back and forth, seen
//! by all four cameras) to
//! its frame socket at 120 Hz per camera for 12 s, plays a fake autopilot on loopback UDP, then
//! reads from the daemon's status line its frame-arrival -> MAVLink-write latency (p50, p99),
//! measures from outside the frame-written -> message-received time, and reads its peak RSS
//! from /proc. Figures go to BENCHMARKS.md.

#[path = "../tests/common/spots.rs"]
mod spots;

use std::io::{BufRead, BufReader, Write};
use std::net::{TcpStream, UdpSocket};
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

use fisheye_mocap::config::Config;
use fisheye_mocap::detect::Frame;
use fisheye_mocap::geometry::RoomPoint;
use fisheye_mocap::source::stream::{Header, PixelFormat};
use mavlink::dialects::common::MavMessage;
use mavlink::MavlinkVersion;
use nalgebra::Vector3;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;

const RATE_HZ: f64 = 120.0;
const SECONDS: f64 = 12.0;
const FRAMES_PER_CAMERA: usize = 24;

fn main() {
    let ap = UdpSocket::bind("127.0.0.1:0").unwrap();
    ap.set_read_timeout(Some(Duration::from_millis(1))).unwrap();
    let port = ap.local_addr().unwrap().port();
    let base = std::fs::read_to_string(concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/config/four-camera.toml"
    ))
    .unwrap();
    // The output rate limit (Hz); 200 by default, FISHEYE_BENCH_RATE_HZ to change it.
    let limit: f64 = std::env::var("FISHEYE_BENCH_RATE_HZ")
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(200.0);
    println!("link rate limit {limit} Hz");
    // The shipped config with the bench's link and stream, edited as data (not as text), so
    // that a change in the shipped file cannot silently leave the bench's autopilot unfed.
    let mut cfg = Config::parse(&base, std::path::Path::new("config/four-camera.toml"))
        .expect("config/four-camera.toml must load");
    cfg.link.address = format!("udpout:127.0.0.1:{port}");
    cfg.link.rate_hz = limit;
    cfg.link.timestamps = fisheye_mocap::config::TimestampSource::Source;
    cfg.stream.listen = "127.0.0.1:5711".into();
    let text = toml::to_string(&cfg).expect("the config serialises");
    let dir = tempfile::tempdir().unwrap();
    let cfg_path = dir.path().join("four.toml");
    std::fs::write(&cfg_path, &text).unwrap();
    let cfg = Config::load(&cfg_path).unwrap();
    assert_eq!(cfg.link.address, format!("udpout:127.0.0.1:{port}"));
    let cams = cfg.cameras().unwrap();

    // Pre-render the frames: the light on a small circle near the room centre.
    let mut rng = ChaCha8Rng::seed_from_u64(7);
    let mut frames: Vec<Vec<Vec<u8>>> = vec![Vec::new(); cams.len()];
    for k in 0..FRAMES_PER_CAMERA {
        // A slow, physical motion (looped back and forth below): 2 cm in 0.2 s.
        let x = -0.01 + 0.02 * k as f64 / (FRAMES_PER_CAMERA - 1) as f64;
        let p = Vector3::new(x, 0.1, 1.0);
        for (i, cam) in cams.iter().enumerate() {
            let px = cam.project_room(&RoomPoint(p)).unwrap();
            let mut f = Frame::new();
            spots::render(
                &mut f,
                cam.width,
                cam.height,
                &[spots::Spot {
                    u: px.u,
                    v: px.v,
                    sigma: 1.2,
                    peak: 200.0,
                }],
                5.0,
                1.0,
                &mut rng,
            );
            frames[i].push(f.packed());
        }
    }

    let mut child = Command::new(env!("CARGO_BIN_EXE_fisheye-mocap"))
        .args(["run", "--status-every", "4", "--config"])
        .arg(&cfg_path)
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    let stderr = child.stderr.take().unwrap();
    let log = std::thread::spawn(move || {
        BufReader::new(stderr)
            .lines()
            .map_while(Result::ok)
            .collect::<Vec<String>>()
    });
    let mut sock = loop {
        match TcpStream::connect("127.0.0.1:5711") {
            Ok(s) => break s,
            Err(_) => std::thread::sleep(Duration::from_millis(50)),
        }
    };
    sock.set_nodelay(true).unwrap();

    let period = Duration::from_secs_f64(1.0 / RATE_HZ);
    let n = (SECONDS * RATE_HZ) as u64;
    let start = Instant::now();
    let mut sent_at: std::collections::HashMap<u64, Instant> = std::collections::HashMap::new();
    let mut e2e: Vec<f64> = Vec::new();
    let mut buf = [0u8; 2048];
    let mut header_buf = Vec::new();
    for k in 0..n {
        let due = start + period * k as u32;
        // Receive while waiting for the next frame time.
        while Instant::now() < due {
            if let Ok((len, _)) = ap.recv_from(&mut buf) {
                let now = Instant::now();
                let mut r = mavlink::MavlinkReader::new(&buf[..len]);
                while let Ok((_, m)) = r.read_message::<MavMessage>(MavlinkVersion::V2) {
                    if let MavMessage::VISION_POSITION_ESTIMATE(v) = m {
                        if let Some(t0) = sent_at.remove(&v.usec) {
                            e2e.push((now - t0).as_secs_f64() * 1e6);
                        }
                    }
                }
            }
        }
        let t_us = 1_000_000 + (k as f64 * 1e6 / RATE_HZ) as u64;
        for (i, cam) in cams.iter().enumerate() {
            let h = Header {
                format: PixelFormat::Grey8,
                camera: i as u32,
                width: cam.width,
                height: cam.height,
                seq: k,
                timestamp_us: t_us,
                payload_len: cam.width * cam.height,
            };
            header_buf.clear();
            header_buf.extend_from_slice(&h.encode());
            sock.write_all(&header_buf).unwrap();
            // Back and forth through the rendered positions.
            let m = 2 * (FRAMES_PER_CAMERA - 1);
            let j = k as usize % m;
            let j = if j < FRAMES_PER_CAMERA { j } else { m - j };
            sock.write_all(&frames[i][j]).unwrap();
        }
        sent_at.insert(t_us, Instant::now());
    }
    let elapsed = start.elapsed().as_secs_f64();
    std::thread::sleep(Duration::from_millis(300));
    let status =
        std::fs::read_to_string(format!("/proc/{}/status", child.id())).unwrap_or_default();
    let hwm = status
        .lines()
        .find(|l| l.starts_with("VmHWM"))
        .unwrap_or("VmHWM: ? kB")
        .to_string();
    let rss = status
        .lines()
        .find(|l| l.starts_with("VmRSS"))
        .unwrap_or("VmRSS: ? kB")
        .to_string();
    // SAFETY: sending SIGTERM to our own child process.
    unsafe { libc::kill(child.id() as i32, libc::SIGTERM) };
    let _ = child.wait();
    let lines = log.join().unwrap();
    let status_lines: Vec<&String> = lines.iter().filter(|l| l.contains("latency p50")).collect();
    assert!(
        !e2e.is_empty(),
        "the bench's autopilot on UDP {port} received no VISION_POSITION_ESTIMATE: the setup does not hold"
    );
    assert!(
        !status_lines.is_empty(),
        "no daemon status line with latencies: the daemon's log changed or it did not run"
    );
    e2e.sort_by(|a, b| a.total_cmp(b));
    let pct = |p: f64| {
        if e2e.is_empty() {
            f64::NAN
        } else {
            e2e[((e2e.len() - 1) as f64 * p) as usize]
        }
    };
    println!(
        "\n4 cameras x {RATE_HZ} Hz x 1280x800 for {SECONDS} s ({n} groups sent in {elapsed:.2} s)"
    );
    println!("daemon status lines (frame arrival -> MAVLink write, per 4 s interval):");
    for l in &status_lines {
        let i = l.find("south-west").unwrap_or(0);
        println!("  {}", &l[i..]);
    }
    println!("outside view, frame written -> VISION_POSITION_ESTIMATE received: {} messages, p50 {:.0} us, p99 {:.0} us, max {:.0} us", e2e.len(), pct(0.5), pct(0.99), pct(1.0));
    println!("daemon memory after the run: {rss}, peak {hwm}");
}

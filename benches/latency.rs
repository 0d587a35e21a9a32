//! End-to-end latency of the daemon: 4 cameras at 120 Hz, 1280x800.
//!
//! `cargo bench --bench latency` starts the real `fisheye-mocap run` as a child process with a
//! four-camera config, streams pre-rendered frames (a light moving slowly back and forth, seen
//! by all four cameras) to
//! its frame socket at 120 Hz per camera for 12 s, plays a fake autopilot on loopback UDP, then
//! reads from the daemon's status line its frame-arrival -> MAVLink-write latency (p50, p99),
//! measures from outside the frame-written -> message-received time, and reads its peak RSS
//! from /proc. Figures go to BENCHMARKS.md.
//!
//! It runs the daemon several times in one go, so that costs are read as ratios within one
//! run: without the view; tracking a vehicle with four LEDs (issue 14) instead of one light;
//! four single-light vehicles (`[[vehicles]]`, issue 28), each on a link of its own to an
//! autopilot of its own, with the VRPN server on and a client reading every report, three
//! runs interleaved with three of one light, pooled for issue 28's target (the daemon's p99
//! over every vehicle's messages within 0.2 ms of one light's); with the view served (`[ui]`) and a WebSocket client
//! reading every message (the daemon's own cost: a browser elsewhere); with headless Chromium
//! drawing the page on this machine, at normal priority and at `nice -n 19` (skipped, saying
//! so, without Chromium); with Chromium watching and without the view, the daemon at a
//! real-time priority (`chrt -f 10`, as config/fisheye-mocap.service runs it; skipped, saying
//! so, where that is not permitted), three runs of each interleaved, their steady states
//! pooled for issue 15's target; and without the view again. The bench's autopilot is a
//! thread of its own that stamps each message as it arrives; in the real-time runs it and the
//! frame writer run at the daemon's priority too (a camera's driver and a flight controller do
//! not wait for a browser either), so that what is measured is the daemon.

#[path = "common/fleet.rs"]
mod bench_fleet;
#[path = "common/realtime.rs"]
mod realtime;
#[path = "../tests/common/spots.rs"]
mod spots;
#[path = "../tests/common/ws.rs"]
mod ws;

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
/// Runs of the four vehicles and of one light, each, for issue 28's target.
const FLEET_PAIRS: usize = 3;
/// Runs with and without the view at the real-time priority, each.
const PAIRS: usize = 3;
/// The pooled figures leave out each run's first seconds (Chromium starting).
const SETTLE_SECONDS: f64 = 2.0;

/// One run's figures: the outside view's latencies (us, sorted; `steady`: those of frames
/// after the first [`SETTLE_SECONDS`]), the status lines, memory.
struct Figures {
    e2e: Vec<f64>,
    steady: Vec<f64>,
    status_lines: Vec<String>,
    rss: String,
    hwm: String,
    groups: u64,
    elapsed: f64,
}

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
    let mut with_ui = cfg.clone();
    with_ui.ui = Some(fisheye_mocap::ui::UiSettings::loopback(UI_ADDRESS));
    let ui_path = dir.path().join("four-ui.toml");
    std::fs::write(&ui_path, toml::to_string(&with_ui).unwrap()).unwrap();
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

    // The same daemon tracking a vehicle with four LEDs (issue 14: every blob's ray, the
    // labelling, the pose and the attitude filter), frames pre-rendered the same way: the
    // constellation of sitl/scenarios/paper-6dof.toml moving as above while it turns slowly.
    let leds: [[f64; 3]; 4] = [
        [0.224, 0.0, -0.032],
        [-0.112, 0.16, 0.096],
        [-0.144, -0.16, -0.064],
        [0.032, 0.048, -0.224],
    ];
    let mut body = cfg.clone();
    body.vehicle.light_offset_frd_m = None;
    body.vehicle.lights_frd_m = Some(leds.to_vec());
    let body_path = dir.path().join("four-leds.toml");
    std::fs::write(&body_path, toml::to_string(&body).unwrap()).unwrap();
    let mut body_frames: Vec<Vec<Vec<u8>>> = vec![Vec::new(); cams.len()];
    for k in 0..FRAMES_PER_CAMERA {
        let f = k as f64 / (FRAMES_PER_CAMERA - 1) as f64;
        let p = Vector3::new(-0.01 + 0.02 * f, 0.1, 1.0);
        // Body FRD -> room: level, heading 0.3 rad plus 2 degrees over the loop.
        let flu_to_frd = nalgebra::Matrix3::from_diagonal(&Vector3::new(1.0, -1.0, -1.0));
        let r =
            nalgebra::Rotation3::from_euler_angles(0.0, 0.0, 0.3 + 0.035 * f).matrix() * flu_to_frd;
        let points: Vec<Vector3<f64>> = leds.iter().map(|b| p + r * Vector3::from(*b)).collect();
        for (i, cam) in cams.iter().enumerate() {
            body_frames[i].push(render_points(cam, &points, &mut rng));
        }
    }

    // Four single-light vehicles (issue 28): one light each at the corners of a 0.6 m
    // square around the room centre, moving as above; a link and an autopilot each, and the
    // VRPN server serving a tracker per vehicle to a client that reads every report.
    let fleet_aps: Vec<UdpSocket> = bench_fleet::CORNERS
        .iter()
        .map(|_| {
            let s = UdpSocket::bind("127.0.0.1:0").unwrap();
            s.set_read_timeout(Some(Duration::from_millis(1))).unwrap();
            s
        })
        .collect();
    let ports: Vec<u16> = fleet_aps
        .iter()
        .map(|ap| ap.local_addr().unwrap().port())
        .collect();
    let mut fleet = bench_fleet::four_vehicles(&cfg, [ports[0], ports[1], ports[2], ports[3]]);
    fleet.vrpn = Some(fisheye_mocap::vrpn::VrpnSettings {
        listen: VRPN_ADDRESS.into(),
        allow_remote: false,
    });
    let fleet_path = dir.path().join("four-vehicles.toml");
    std::fs::write(&fleet_path, toml::to_string(&fleet).unwrap()).unwrap();
    Config::load(&fleet_path).expect("the four-vehicle config loads");
    let mut fleet_frames: Vec<Vec<Vec<u8>>> = vec![Vec::new(); cams.len()];
    for k in 0..FRAMES_PER_CAMERA {
        let x = -0.01 + 0.02 * k as f64 / (FRAMES_PER_CAMERA - 1) as f64;
        let points: Vec<Vector3<f64>> = bench_fleet::CORNERS
            .iter()
            .map(|c| Vector3::new(c.0 + x, c.1 + 0.1, 1.0))
            .collect();
        for (i, cam) in cams.iter().enumerate() {
            fleet_frames[i].push(render_points(cam, &points, &mut rng));
        }
    }
    let fleet_ap_refs: Vec<&UdpSocket> = fleet_aps.iter().collect();

    let chromium =
        std::env::var("FISHEYE_MOCAP_CHROMIUM").unwrap_or_else(|_| "/usr/bin/chromium".into());
    let have_browser = std::path::Path::new(&chromium).exists();
    let mut runs: Vec<(&str, Figures)> = Vec::new();
    let mut pooled: Option<(Vec<f64>, Vec<f64>)> = None;
    runs.push((
        "without the live view",
        run(&cfg_path, &cams, &frames, &[&ap], None),
    ));
    runs.push((
        "a vehicle with four LEDs (pose and attitude), without the live view",
        run(&body_path, &cams, &body_frames, &[&ap], None),
    ));
    // Issue 28's target: FLEET_PAIRS runs of the four vehicles and FLEET_PAIRS of one light,
    // interleaved ABBAAB so that a drift of the machine falls on both, each run's steady
    // state pooled (the outside view), and the daemon's own p99 of each steady interval.
    let (mut fleet_pool, mut single_pool) = (Pooled::default(), Pooled::default());
    for i in 0..2 * FLEET_PAIRS {
        if matches!(i % 4, 0 | 3) {
            let f = run(&fleet_path, &cams, &fleet_frames, &fleet_ap_refs, None);
            fleet_pool.add(&f);
            runs.push((
                "four single-light vehicles, a link each, VRPN served to a client (issue 28)",
                f,
            ));
        } else {
            let f = run(&cfg_path, &cams, &frames, &[&ap], None);
            single_pool.add(&f);
            runs.push(("without the live view, between the four-vehicle runs", f));
        }
    }
    // The daemon's own cost of the view: a client that reads every message and draws nothing
    // (a browser on another machine).
    runs.push((
        "live view, a WebSocket reader watching (the daemon's own cost)",
        run(&ui_path, &cams, &frames, &[&ap], Some(READER)),
    ));
    if have_browser {
        runs.push((
            "live view, headless Chromium watching",
            run(&ui_path, &cams, &frames, &[&ap], Some(&chromium)),
        ));
        // The same browser at the lowest CPU priority, as a viewer beside the daemon on a
        // small machine should run.
        let niced = format!("nice:{chromium}");
        runs.push((
            "live view, headless Chromium at nice 19 watching",
            run(&ui_path, &cams, &frames, &[&ap], Some(&niced)),
        ));
        // The daemon at a real-time priority (as config/fisheye-mocap.service runs it): the
        // browser, at its normal priority, no longer preempts the pipeline.
        // The target is judged here: PAIRS runs with Chromium watching and PAIRS
        // without the view, interleaved ABBAAB so that a drift of the machine falls on both,
        // each run's steady state pooled.
        if realtime::permitted() {
            let (mut watched, mut unwatched) = (Vec::new(), Vec::new());
            for i in 0..2 * PAIRS {
                let (name, cfg, browser, pool) = if matches!(i % 4, 0 | 3) {
                    (
                        "live view, headless Chromium watching, the daemon at SCHED_FIFO 10",
                        &ui_path,
                        Some(chromium.as_str()),
                        &mut watched,
                    )
                } else {
                    (
                        "without the live view, the daemon at SCHED_FIFO 10",
                        &cfg_path,
                        None,
                        &mut unwatched,
                    )
                };
                let f = run_daemon(cfg, &cams, &frames, &[&ap], browser, true);
                pool.extend_from_slice(&f.steady);
                runs.push((name, f));
            }
            watched.sort_by(|a, b| a.total_cmp(b));
            unwatched.sort_by(|a, b| a.total_cmp(b));
            pooled = Some((watched, unwatched));
        } else {
            println!(
                "chrt -f {} is not permitted here: the real-time runs are skipped",
                realtime::PRIORITY
            );
        }
        runs.push((
            "without the live view, again",
            run(&cfg_path, &cams, &frames, &[&ap], None),
        ));
    } else {
        println!(
            "no Chromium at {chromium} (FISHEYE_MOCAP_CHROMIUM): the live-view run is skipped"
        );
    }
    println!("\n4 cameras x {RATE_HZ} Hz x 1280x800 for {SECONDS} s, link rate limit {limit} Hz");
    for (name, f) in &runs {
        let pct = |p: f64| percentile(&f.e2e, p);
        println!("\n{name} ({} groups sent in {:.2} s):", f.groups, f.elapsed);
        println!("  daemon status lines (frame arrival -> MAVLink write, per 4 s interval):");
        for l in &f.status_lines {
            let i = l.find("south-west").or(l.find("vehicles | ")).unwrap_or(0);
            println!("    {}", &l[i..]);
        }
        println!("  outside view, frame written -> VISION_POSITION_ESTIMATE received: {} messages, p50 {:.0} us, p99 {:.0} us, max {:.0} us", f.e2e.len(), pct(0.5), pct(0.99), pct(1.0));
        println!("  daemon memory after the run: {}, peak {}", f.rss, f.hwm);
    }
    {
        let (f, o) = (&mut fleet_pool, &mut single_pool);
        f.outside.sort_by(|a, b| a.total_cmp(b));
        o.outside.sort_by(|a, b| a.total_cmp(b));
        let (fo, oo) = (percentile(&f.outside, 0.99), percentile(&o.outside, 0.99));
        let mean = |v: &[f64]| v.iter().sum::<f64>() / v.len().max(1) as f64;
        let median = |v: &[f64]| {
            let mut v = v.to_vec();
            v.sort_by(|a, b| a.total_cmp(b));
            v.get(v.len() / 2).copied().unwrap_or(f64::NAN)
        };
        let (fd, od) = (mean(&f.daemon_p99), mean(&o.daemon_p99));
        let (fm, om) = (median(&f.daemon_p99), median(&o.daemon_p99));
        println!(
            "\nissue 28's target, {FLEET_PAIRS} runs each interleaved, four vehicles x four cameras against one light:"
        );
        println!(
            "  the daemon's own p99 (every vehicle's messages) of the steady 4 s intervals: mean {fd:.0} us against {od:.0} us, {:+.2} ms; median {fm:.0} against {om:.0} us, {:+.2} ms (target within +0.2 ms); by interval {:?} against {:?}",
            (fd - od) / 1000.0,
            (fm - om) / 1000.0,
            f.daemon_p99,
            o.daemon_p99
        );
        println!(
            "  outside view after each run's first {SETTLE_SECONDS} s: {} messages p99 {fo:.0} us against {} messages p99 {oo:.0} us, {:+.2} ms",
            f.outside.len(),
            o.outside.len(),
            (fo - oo) / 1000.0
        );
    }
    if let Some((watched, unwatched)) = pooled {
        let (a, b) = (percentile(&watched, 0.99), percentile(&unwatched, 0.99));
        println!(
            "\nissue 15's target, at SCHED_FIFO 10, {PAIRS} runs each interleaved, after each run's first {SETTLE_SECONDS} s:"
        );
        println!(
            "  Chromium watching: {} messages, p50 {:.0} us, p99 {a:.0} us; without the view: {} messages, p50 {:.0} us, p99 {b:.0} us; p99 ratio {:+.1} % (target within 10 %)",
            watched.len(),
            percentile(&watched, 0.5),
            unwatched.len(),
            percentile(&unwatched, 0.5),
            (a / b - 1.0) * 100.0
        );
    }
}

/// A camera's frame of lights at `points` (room frame), packed as streamed.
fn render_points(
    cam: &fisheye_mocap::camera::Camera,
    points: &[Vector3<f64>],
    rng: &mut ChaCha8Rng,
) -> Vec<u8> {
    let spots_here: Vec<spots::Spot> = points
        .iter()
        .filter_map(|p| cam.project_room(&RoomPoint(*p)))
        .map(|px| spots::Spot {
            u: px.u,
            v: px.v,
            sigma: 1.2,
            peak: 200.0,
        })
        .collect();
    let mut fr = Frame::new();
    spots::render(&mut fr, cam.width, cam.height, &spots_here, 5.0, 1.0, rng);
    fr.packed()
}

/// Runs of one kind pooled: the outside view's steady latencies (us) and the daemon's own
/// p99 (us) of each status line after the first (which holds the start).
#[derive(Default)]
struct Pooled {
    outside: Vec<f64>,
    daemon_p99: Vec<f64>,
}

impl Pooled {
    fn add(&mut self, f: &Figures) {
        self.outside.extend_from_slice(&f.steady);
        let daemon_lines = f.status_lines.iter().filter(|l| l.contains("latency p50"));
        for l in daemon_lines.skip(1) {
            let p99 = l
                .split("latency p50 ")
                .nth(1)
                .and_then(|r| r.split(" p99 ").nth(1))
                .and_then(|r| r.split(' ').next())
                .and_then(|v| v.parse::<f64>().ok());
            self.daemon_p99
                .push(p99.expect("a status line without its latency p99"));
        }
    }
}

/// The `p` quantile (0..=1) of sorted, non-empty `v`.
fn percentile(v: &[f64], p: f64) -> f64 {
    v[((v.len() - 1) as f64 * p) as usize]
}

/// The live view's address in the run that serves it.
const UI_ADDRESS: &str = "127.0.0.1:5712";
/// The VRPN server's in the four-vehicle run.
const VRPN_ADDRESS: &str = "127.0.0.1:5713";

/// A VRPN client until `stop`: the cookie exchanged, then every byte the server sends read
/// (and counted) as a tracking client would.
fn read_vrpn(stop: std::sync::Arc<std::sync::atomic::AtomicBool>) -> u64 {
    use std::io::Read;
    let mut s = loop {
        match TcpStream::connect(VRPN_ADDRESS) {
            Ok(s) => break s,
            Err(_) => std::thread::sleep(Duration::from_millis(50)),
        }
    };
    s.write_all(&fisheye_mocap::vrpn::wire::cookie()).unwrap();
    s.set_read_timeout(Some(Duration::from_millis(50))).unwrap();
    let (mut n, mut buf) = (0u64, vec![0u8; 65536]);
    while !stop.load(std::sync::atomic::Ordering::Relaxed) {
        match s.read(&mut buf) {
            Ok(0) => break,
            Ok(k) => n += k as u64,
            Err(_) => {}
        }
    }
    n
}
/// `browser` for the run watched by [`read_feed`] instead of a browser.
const READER: &str = "reader";

/// Reads the view's feed until `stop`: every frame, payloads dropped. Returns the messages.
fn read_feed(stop: std::sync::Arc<std::sync::atomic::AtomicBool>) -> u64 {
    let (status, mut r) = loop {
        match ws::connect(UI_ADDRESS, "/ws", Duration::from_millis(200)) {
            Ok(c) => break c,
            Err(_) => std::thread::sleep(Duration::from_millis(50)),
        }
    };
    assert_eq!(status, 101, "the view refused the reader");
    let mut n = 0;
    while !stop.load(std::sync::atomic::Ordering::Relaxed) {
        if ws::read_frame(&mut r).is_ok() {
            n += 1;
        }
    }
    n
}

/// The bench's autopilot until `stop`: every VISION_POSITION_ESTIMATE's `usec` and when it
/// arrived (at SCHED_FIFO with `realtime`).
fn receive(
    ap: &UdpSocket,
    stop: &std::sync::atomic::AtomicBool,
    realtime: bool,
) -> Vec<(u64, Instant)> {
    if realtime {
        assert!(realtime::this_thread(true), "SCHED_FIFO refused");
    }
    let mut got = Vec::new();
    let mut buf = [0u8; 2048];
    while !stop.load(std::sync::atomic::Ordering::Relaxed) {
        if let Ok((len, _)) = ap.recv_from(&mut buf) {
            let now = Instant::now();
            let mut r = mavlink::MavlinkReader::new(&buf[..len]);
            while let Ok((_, m)) = r.read_message::<MavMessage>(MavlinkVersion::V2) {
                if let MavMessage::VISION_POSITION_ESTIMATE(v) = m {
                    got.push((v.usec, now));
                }
            }
        }
    }
    got
}

/// One run of the daemon on `cfg_path`; with `browser`, a headless Chromium watches its view.
fn run(
    cfg_path: &std::path::Path,
    cams: &[fisheye_mocap::camera::Camera],
    frames: &[Vec<Vec<u8>>],
    aps: &[&UdpSocket],
    browser: Option<&str>,
) -> Figures {
    run_daemon(cfg_path, cams, frames, aps, browser, false)
}

/// One daemon run, an autopilot on each of `aps` (one per vehicle); with `realtime` the
/// daemon runs under SCHED_FIFO (`chrt -f`). A config with `[vrpn]` gets a VRPN client.
fn run_daemon(
    cfg_path: &std::path::Path,
    cams: &[fisheye_mocap::camera::Camera],
    frames: &[Vec<Vec<u8>>],
    aps: &[&UdpSocket],
    browser: Option<&str>,
    realtime: bool,
) -> Figures {
    let ports: Vec<u16> = aps.iter().map(|a| a.local_addr().unwrap().port()).collect();
    let vrpn = Config::load(cfg_path).is_ok_and(|c| c.vrpn.is_some());
    let mut child = realtime::command(env!("CARGO_BIN_EXE_fisheye-mocap"), realtime)
        .args(["run", "--status-every", "4", "--config"])
        .arg(cfg_path)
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
    let profile = tempfile::tempdir().unwrap();
    let stop_reader = std::sync::Arc::new(std::sync::atomic::AtomicBool::new(false));
    let reader = (browser == Some(READER)).then(|| {
        let stop = stop_reader.clone();
        std::thread::spawn(move || read_feed(stop))
    });
    let mut watcher = browser.filter(|b| *b != READER).map(|b| {
        // `nice:PATH` runs the browser through `nice -n 19` (which execs it: the child is the
        // browser).
        let mut cmd = match b.strip_prefix("nice:") {
            Some(path) => {
                let mut c = Command::new("nice");
                c.args(["-n", "19", path]);
                c
            }
            None => Command::new(b),
        };
        cmd.args([
            "--headless=new",
            "--no-sandbox",
            "--disable-gpu",
            "--remote-debugging-port=0",
        ])
        .arg(format!("--user-data-dir={}", profile.path().display()))
        .arg(format!("http://{UI_ADDRESS}/"))
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .spawn()
        .expect("cannot start Chromium")
    });
    if browser.is_some() {
        // Let the page load and start drawing before the frames come.
        std::thread::sleep(Duration::from_secs(3));
    }

    // The autopilot: a thread of its own that stamps each message as it arrives (so that
    // writing the next frames never delays a reception's stamp).
    let mut buf = [0u8; 2048];
    for ap in aps {
        while ap.recv_from(&mut buf).is_ok() {} // what an earlier run left
    }
    let stop_ap = std::sync::Arc::new(std::sync::atomic::AtomicBool::new(false));
    let autopilots: Vec<_> = aps
        .iter()
        .map(|ap| {
            let ap = ap.try_clone().unwrap();
            let stop = stop_ap.clone();
            std::thread::spawn(move || receive(&ap, &stop, realtime))
        })
        .collect();
    let vrpn_reader = vrpn.then(|| {
        let stop = stop_ap.clone();
        std::thread::spawn(move || read_vrpn(stop))
    });
    // The cameras (this thread): at the daemon's priority in the real-time runs, as a camera's
    // driver would not wait for a browser either.
    if realtime {
        assert!(realtime::this_thread(true), "SCHED_FIFO refused");
    }
    let period = Duration::from_secs_f64(1.0 / RATE_HZ);
    let n = (SECONDS * RATE_HZ) as u64;
    let start = Instant::now();
    let mut sent_at: std::collections::HashMap<u64, Instant> = std::collections::HashMap::new();
    let mut header_buf = Vec::new();
    for k in 0..n {
        let due = start + period * k as u32;
        if let Some(wait) = due.checked_duration_since(Instant::now()) {
            std::thread::sleep(wait);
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
    if realtime {
        realtime::this_thread(false);
    }
    std::thread::sleep(Duration::from_millis(300));
    stop_ap.store(true, std::sync::atomic::Ordering::Relaxed);
    let settle_us = 1_000_000 + (SETTLE_SECONDS * 1e6) as u64;
    let got: Vec<(u64, f64)> = autopilots
        .into_iter()
        .flat_map(|a| a.join().unwrap())
        .filter_map(|(usec, at)| {
            sent_at
                .get(&usec)
                .map(|t0| (usec, (at - *t0).as_secs_f64() * 1e6))
        })
        .collect();
    let mut e2e: Vec<f64> = got.iter().map(|g| g.1).collect();
    let mut steady: Vec<f64> = got
        .iter()
        .filter(|g| g.0 >= settle_us)
        .map(|g| g.1)
        .collect();
    steady.sort_by(|a, b| a.total_cmp(b));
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
    if let Some(r) = vrpn_reader {
        let n = r.join().unwrap();
        println!("(the VRPN client read {n} bytes)");
        assert!(n > 10_000, "the VRPN client read only {n} bytes");
    }
    if let Some(w) = watcher.as_mut() {
        let _ = w.kill();
        let _ = w.wait();
    }
    stop_reader.store(true, std::sync::atomic::Ordering::Relaxed);
    if let Some(r) = reader {
        let n = r.join().unwrap();
        println!("(the reader received {n} messages)");
        assert!(
            n > 100,
            "the reader received only {n} messages from the view"
        );
    }
    // SAFETY: sending SIGTERM to our own child process.
    unsafe { libc::kill(child.id() as i32, libc::SIGTERM) };
    let _ = child.wait();
    let lines = log.join().unwrap();
    let status_lines: Vec<String> = lines
        .iter()
        .filter(|l| l.contains("latency p50") || l.contains("vehicles | "))
        .cloned()
        .collect();
    if browser.is_some() {
        assert!(
            lines.iter().any(|l| l.contains("a viewer connected")),
            "Chromium never watched the live view"
        );
    }
    assert!(
        !e2e.is_empty(),
        "the bench's autopilots on UDP {ports:?} received no VISION_POSITION_ESTIMATE: the setup does not hold"
    );
    assert!(
        !status_lines.is_empty(),
        "no daemon status line with latencies: the daemon's log changed or it did not run"
    );
    e2e.sort_by(|a, b| a.total_cmp(b));
    Figures {
        e2e,
        steady,
        status_lines,
        rss,
        hwm,
        groups: n,
        elapsed,
    }
}

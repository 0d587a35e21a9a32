//! The VRPN server against clients others wrote and against misbehaving peers.
//!
//! `libmotioncapture` (the Python package `motioncapture`, what Crazyswarm2 reads motion
//! capture with) reads the daemon's tracker while frames stream in: every pose it receives
//! must be one of ours (the estimates CSV) to float precision, two clients at once, one of
//! them leaving and coming back. It needs Python with `motioncapture`, so it is not part of
//! the plain `cargo test`: `FISHEYE_MOCAP_PYTHON=venv/bin/python cargo test --test vrpn --
//! --ignored` (CI does, in its virtual environment). The misbehaving peers need nothing.

mod common;

use std::io::BufRead;
use std::process::{Command, Stdio};
use std::time::Duration;

use fisheye_mocap::config::Config;
use fisheye_mocap::daemon::{Daemon, DaemonOptions};
use nalgebra::Vector3;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use tokio::io::{AsyncReadExt, AsyncWriteExt};

/// The daemon's config with the VRPN server on `ip` (beyond loopback with `allow_remote`).
fn vrpn_config_at(ip: &str) -> Config {
    let remote = if ip == "127.0.0.1" {
        ""
    } else {
        "allow_remote = true\n"
    };
    let text = common::daemon::config_text("127.0.0.1:0", "udpout:127.0.0.1:9", "")
        .replace("[vehicle]\n", "[vehicle]\nname = \"cf1\"\n")
        + &format!("\n[vrpn]\nlisten = \"{ip}:0\"\n{remote}");
    Config::parse(&text, std::path::Path::new("test.toml")).unwrap()
}

fn vrpn_config() -> Config {
    vrpn_config_at("127.0.0.1")
}

/// The namespace's address the server listens on beyond loopback.
const NETNS_ADDRESS: &str = "10.253.1.1";
const INNER: &str = "FISHEYE_MOCAP_VRPN_IN_NETNS";

/// Streams `n` frame groups of a light flying a line at 30 Hz (in lockstep with the daemon).
async fn fly(d: &Daemon, cfg: &Config, n: u64, pace: Duration) {
    let cams = cfg.cameras().unwrap();
    let mut sock = tokio::net::TcpStream::connect(d.listening.tcp().unwrap())
        .await
        .unwrap();
    let mut rng = ChaCha8Rng::seed_from_u64(3);
    for k in 0..n {
        let t = 1_000_000 + k * 33_333;
        let p = Vector3::new(-0.5 + 0.004 * k as f64, 0.3 - 0.002 * k as f64, 1.0);
        common::daemon::send_group_lockstep(&mut sock, &cams, &p, k, t, &mut rng).await;
        tokio::time::sleep(pace).await;
    }
}

/// The positions of the estimates CSV.
fn estimates(path: &std::path::Path) -> Vec<[f64; 3]> {
    let text = std::fs::read_to_string(path).unwrap();
    text.lines()
        .skip(1)
        .map(|l| {
            let c: Vec<f64> = l
                .split(',')
                .skip(1)
                .take(3)
                .map(|v| v.parse().unwrap())
                .collect();
            [c[0], c[1], c[2]]
        })
        .collect()
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
#[ignore = "needs motioncapture: pip install motioncapture numpy && FISHEYE_MOCAP_PYTHON=python cargo test --test vrpn -- --ignored"]
async fn libmotioncapture_reads_every_pose_as_ours() {
    read_with_libmotioncapture("127.0.0.1").await;
}

#[test]
#[ignore = "needs root, ip and motioncapture: cargo test --test vrpn -- --ignored"]
fn libmotioncapture_reads_the_server_on_a_lan_address_of_a_namespace_of_its_own() {
    // As deployed in a lab: the server on the LAN with `allow_remote`, the client calling it by
    // that address (and called back there). A namespace of this test's own stands for the LAN.
    let passed = common::netns::run_inside(
        "fmvrpn",
        NETNS_ADDRESS,
        "inside_a_namespace_libmotioncapture_reads_the_lan_address",
        INNER,
    );
    assert!(passed != Some(false), "VRPN beyond loopback failed (above)");
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
#[ignore = "run by libmotioncapture_reads_the_server_on_a_lan_address_of_a_namespace_of_its_own"]
async fn inside_a_namespace_libmotioncapture_reads_the_lan_address() {
    if std::env::var_os(INNER).is_none() {
        eprintln!("SKIPPED here: the namespace test runs this inside its namespace");
        return;
    }
    read_with_libmotioncapture(NETNS_ADDRESS).await;
}

/// Two libmotioncapture clients read the tracker on `ip` while a light flies; every pose they
/// get is one of ours.
async fn read_with_libmotioncapture(ip: &str) {
    let python = std::env::var("FISHEYE_MOCAP_PYTHON").unwrap_or_else(|_| "python3".into());
    let cfg = vrpn_config_at(ip);
    let dir = std::env::temp_dir().join(format!("fm-vrpn-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let csv = dir.join("estimates.csv");
    let opts = DaemonOptions {
        estimates_csv: Some(csv.clone()),
        ..DaemonOptions::default()
    };
    let d = Daemon::start(&cfg, &opts).await.unwrap();
    let addr = d.vrpn_address.unwrap();
    assert_eq!(addr.ip().to_string(), ip);
    let script = concat!(env!("CARGO_MANIFEST_DIR"), "/tests/fixtures/vrpn_read.py");
    let client = move |seconds: &str| -> Vec<serde_json::Value> {
        let out = Command::new(&python)
            .args([script, &addr.to_string(), seconds])
            .stdout(Stdio::piped())
            .stderr(Stdio::piped())
            .output()
            .unwrap();
        assert!(
            out.status.success(),
            "client failed: {}",
            String::from_utf8_lossy(&out.stderr)
        );
        out.stdout
            .lines()
            .map(|l| serde_json::from_str::<serde_json::Value>(&l.unwrap()).unwrap())
            .collect()
    };
    // A stays for the whole flight; B leaves and comes back twice (three processes in turn).
    let ca = client.clone();
    let a = tokio::task::spawn_blocking(move || vec![ca("9")]);
    let b = tokio::task::spawn_blocking(move || (0..3).map(|_| client("2.5")).collect::<Vec<_>>());
    // 10 s of frames at about 30 Hz.
    fly(&d, &cfg, 300, Duration::from_millis(28)).await;
    let (ra, rb) = (a.await.unwrap(), b.await.unwrap());
    let stats = d.vrpn.clone().unwrap();
    d.stop().await;
    let ours = estimates(&csv);
    assert!(ours.len() > 200, "{} estimates", ours.len());
    for (who, runs) in [("A", &ra), ("B", &rb)] {
        for (k, lines) in runs.iter().enumerate() {
            assert_eq!(lines.last().unwrap()["done"], true, "{who} {k}");
            let poses: Vec<&serde_json::Value> =
                lines.iter().filter(|l| l.get("pos").is_some()).collect();
            assert!(poses.len() > 30, "{who} {k}: {} poses", poses.len());
            for p in &poses {
                assert_eq!(p["name"], "cf1", "{who}");
                let got: Vec<f64> = p["pos"]
                    .as_array()
                    .unwrap()
                    .iter()
                    .map(|v| v.as_f64().unwrap())
                    .collect();
                // libmotioncapture hands positions on as f32: ours to float precision.
                let nearest = ours
                    .iter()
                    .map(|o| (0..3).map(|i| (o[i] - got[i]).abs()).fold(0.0, f64::max))
                    .fold(f64::INFINITY, f64::min);
                assert!(
                    nearest < 1e-6,
                    "{who} {k}: {got:?} is {nearest} m from every estimate of ours"
                );
                // One light: the identity quaternion.
                let q: Vec<f64> = p["quat"]
                    .as_array()
                    .unwrap()
                    .iter()
                    .map(|v| v.as_f64().unwrap())
                    .collect();
                assert_eq!(q, vec![1.0, 0.0, 0.0, 0.0], "{who}");
            }
            eprintln!(
                "client {who}, connection {k}: {} poses, each one of ours",
                poses.len()
            );
        }
    }
    let c = stats.connections.load(std::sync::atomic::Ordering::Relaxed);
    assert!(c >= 4, "{c} connections (A once, B three times)");
    std::fs::remove_dir_all(&dir).ok();
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
#[ignore = "needs motioncapture: pip install motioncapture numpy && FISHEYE_MOCAP_PYTHON=python cargo test --test vrpn -- --ignored"]
async fn libmotioncapture_reads_every_vehicle_of_a_fleet_by_name() {
    // Two single-light vehicles ([[vehicles]]), each a tracker named after it: a client reads
    // both, and each pose under a name is one of that vehicle's estimates (its own CSV),
    // never the other's.
    let python = std::env::var("FISHEYE_MOCAP_PYTHON").unwrap_or_else(|_| "python3".into());
    let text = common::daemon::fleet_config_text(
        "127.0.0.1:0",
        &[
            ("cf1", [-0.5, 0.3, 1.0], "udpout:127.0.0.1:9"),
            ("cf2", [0.5, -0.3, 1.0], "udpout:127.0.0.1:10"),
        ],
    ) + "\n[vrpn]\nlisten = \"127.0.0.1:0\"\n";
    let cfg = Config::parse(&text, std::path::Path::new("test.toml")).unwrap();
    let dir = std::env::temp_dir().join(format!("fm-vrpn-fleet-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let opts = DaemonOptions {
        estimates_csv: Some(dir.join("estimates.csv")),
        ..DaemonOptions::default()
    };
    let d = Daemon::start(&cfg, &opts).await.unwrap();
    let addr = d.vrpn_address.unwrap();
    let script = concat!(env!("CARGO_MANIFEST_DIR"), "/tests/fixtures/vrpn_read.py");
    let reader = tokio::task::spawn_blocking(move || {
        Command::new(&python)
            .args([script, &addr.to_string(), "6"])
            .output()
            .unwrap()
    });
    // 7 s of frames at about 30 Hz: the two lights fly lines from their pads, 0.6 m apart.
    let cams = cfg.cameras().unwrap();
    let mut sock = tokio::net::TcpStream::connect(d.listening.tcp().unwrap())
        .await
        .unwrap();
    let mut rng = ChaCha8Rng::seed_from_u64(4);
    for k in 0..210u64 {
        let t = 1_000_000 + k * 33_333;
        let s = 0.002 * k as f64;
        let lights = [
            Vector3::new(-0.5 + s, 0.3, 1.0),
            Vector3::new(0.5 - s, -0.3, 1.0),
        ];
        common::daemon::send_lights_lockstep(&mut sock, &cams, &lights, k, t, &mut rng).await;
        tokio::time::sleep(Duration::from_millis(28)).await;
    }
    let out = reader.await.unwrap();
    d.stop().await;
    assert!(
        out.status.success(),
        "client failed: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    let ours = [
        estimates(&dir.join("estimates-cf1.csv")),
        estimates(&dir.join("estimates-cf2.csv")),
    ];
    let mut seen = [0usize; 2];
    for line in out.stdout.lines() {
        let p: serde_json::Value = serde_json::from_str(&line.unwrap()).unwrap();
        let Some(pos) = p.get("pos") else { continue };
        let got: Vec<f64> = pos
            .as_array()
            .unwrap()
            .iter()
            .map(|v| v.as_f64().unwrap())
            .collect();
        let i = match p["name"].as_str() {
            Some("cf1") => 0,
            Some("cf2") => 1,
            other => panic!("a tracker we do not have: {other:?}"),
        };
        let nearest = |o: &Vec<[f64; 3]>| {
            o.iter()
                .map(|e| (0..3).map(|k| (e[k] - got[k]).abs()).fold(0.0, f64::max))
                .fold(f64::INFINITY, f64::min)
        };
        assert!(
            nearest(&ours[i]) < 1e-6,
            "{}: {got:?} is {} m from its every estimate ({} from the other's)",
            p["name"],
            nearest(&ours[i]),
            nearest(&ours[1 - i])
        );
        seen[i] += 1;
    }
    eprintln!(
        "libmotioncapture: cf1 {} poses, cf2 {} poses, each its own",
        seen[0], seen[1]
    );
    assert!(seen.iter().all(|&n| n > 30), "{seen:?}");
    std::fs::remove_dir_all(&dir).ok();
}

/// Each vehicle's estimates CSV: (position, body FRD -> room quaternion w, x, y, z).
fn body_estimates(path: &std::path::Path) -> Vec<([f64; 3], [f64; 4])> {
    let text = std::fs::read_to_string(path).unwrap();
    let mut lines = text.lines();
    let header: Vec<&str> = lines.next().unwrap().split(',').collect();
    let col = |name: &str| header.iter().position(|h| *h == name).unwrap();
    let (x, qw) = (col("x_m"), col("qw"));
    lines
        .filter_map(|l| {
            let c: Vec<&str> = l.split(',').collect();
            let f = |i: usize| c[i].parse::<f64>().ok();
            Some((
                [f(x)?, f(x + 1)?, f(x + 2)?],
                [f(qw)?, f(qw + 1)?, f(qw + 2)?, f(qw + 3)?],
            ))
        })
        .collect()
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
#[ignore = "needs motioncapture: pip install motioncapture numpy && FISHEYE_MOCAP_PYTHON=python cargo test --test vrpn -- --ignored"]
async fn libmotioncapture_reads_each_constellation_pose_as_ours_rotation_too() {
    // Two vehicles with LED constellations ([[vehicles]]), banked and turning: a client reads
    // both trackers, and each pose is one of that vehicle's estimates, its position within
    // 1e-6 m and its quaternion (body FLU -> room, REP 103) within 1e-6 rad of ours (the CSV's
    // body FRD -> room turned by FLU -> FRD, 180 degrees about x).
    let python = std::env::var("FISHEYE_MOCAP_PYTHON").unwrap_or_else(|_| "python3".into());
    let leds = |l: &[[f64; 3]; 4]| {
        l.iter()
            .map(|p| format!("[{}, {}, {}]", p[0], p[1], p[2]))
            .collect::<Vec<_>>()
            .join(", ")
    };
    let text = common::daemon::fleet_config_text(
        "127.0.0.1:0",
        &[
            ("amber", [-0.5, 0.3, 1.0], "udpout:127.0.0.1:9"),
            ("cyan", [0.5, -0.3, 1.0], "udpout:127.0.0.1:10"),
        ],
    )
    .replacen(
        "light_offset_frd_m = [0.0, 0.0, -0.03]",
        &format!("lights_frd_m = [{}]", leds(&common::daemon::AMBER)),
        1,
    )
    .replacen(
        "light_offset_frd_m = [0.0, 0.0, -0.03]",
        &format!("lights_frd_m = [{}]", leds(&common::daemon::CYAN)),
        1,
    ) + "\n[vrpn]\nlisten = \"127.0.0.1:0\"\n";
    let cfg = Config::parse(&text, std::path::Path::new("test.toml")).unwrap();
    let dir = std::env::temp_dir().join(format!("fm-vrpn-bodies-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let opts = DaemonOptions {
        estimates_csv: Some(dir.join("estimates.csv")),
        ..DaemonOptions::default()
    };
    let d = Daemon::start(&cfg, &opts).await.unwrap();
    let addr = d.vrpn_address.unwrap();
    let script = concat!(env!("CARGO_MANIFEST_DIR"), "/tests/fixtures/vrpn_read.py");
    let reader = tokio::task::spawn_blocking(move || {
        Command::new(&python)
            .args([script, &addr.to_string(), "6"])
            .output()
            .unwrap()
    });
    let cams = cfg.cameras().unwrap();
    let mut sock = tokio::net::TcpStream::connect(d.listening.tcp().unwrap())
        .await
        .unwrap();
    let mut rng = ChaCha8Rng::seed_from_u64(6);
    let flu_to_frd = nalgebra::Matrix3::from_diagonal(&Vector3::new(1.0, -1.0, -1.0));
    for k in 0..210u64 {
        let t = 1_000_000 + k * 33_333;
        let s = 0.002 * k as f64;
        let mut lights = Vec::new();
        for (i, (p, l)) in [
            (Vector3::new(-0.5 + s, 0.3, 1.0), &common::daemon::AMBER),
            (Vector3::new(0.5 - s, -0.3, 1.0), &common::daemon::CYAN),
        ]
        .into_iter()
        .enumerate()
        {
            // Banked 8 degrees, turning at 20 and -30 degrees a second.
            let yaw = (20.0 - 50.0 * i as f64) * s / 0.066;
            let flu = nalgebra::Rotation3::from_euler_angles(0.14, -0.1, yaw.to_radians());
            let frd = flu.matrix() * flu_to_frd;
            lights.extend(l.iter().map(|b| p + frd * Vector3::from(*b)));
        }
        common::daemon::send_lights_lockstep(&mut sock, &cams, &lights, k, t, &mut rng).await;
        tokio::time::sleep(Duration::from_millis(28)).await;
    }
    let out = reader.await.unwrap();
    d.stop().await;
    assert!(
        out.status.success(),
        "client failed: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    let ours = [
        body_estimates(&dir.join("estimates-amber.csv")),
        body_estimates(&dir.join("estimates-cyan.csv")),
    ];
    assert!(
        ours.iter().all(|o| o.len() > 150),
        "{:?}",
        ours.map(|o| o.len())
    );
    let lines: Vec<String> = out.stdout.lines().map(|l| l.unwrap()).collect();
    let (seen, worst) = check_body_poses(&lines, &["amber", "cyan"], &ours);
    eprintln!(
        "libmotioncapture: amber {} poses (rotation within {:.1e} rad), cyan {} ({:.1e}), each its own",
        seen[0], worst[0], seen[1], worst[1]
    );
    assert!(seen.iter().all(|&n| n > 30), "{seen:?}");
    std::fs::remove_dir_all(&dir).ok();
}

/// Every pose a client printed (`vrpn_read.py`'s JSON lines) against the vehicles' estimates
/// (`ours[i]` for tracker `names[i]`): its position within 1e-6 m of one of that vehicle's
/// estimates and its quaternion (body FLU -> room, REP 103) within 1e-6 rad of that estimate's
/// (the CSV's body FRD -> room turned by FLU -> FRD, 180 degrees about x). How many poses each
/// tracker gave and the worst rotation.
fn check_body_poses(
    lines: &[String],
    names: &[&str],
    ours: &[Vec<([f64; 3], [f64; 4])>],
) -> (Vec<usize>, Vec<f64>) {
    let (mut seen, mut worst) = (vec![0usize; names.len()], vec![0.0f64; names.len()]);
    for line in lines {
        let p: serde_json::Value = serde_json::from_str(line).unwrap();
        let Some(pos) = p.get("pos") else { continue };
        let num = |v: &serde_json::Value| -> Vec<f64> {
            v.as_array()
                .unwrap()
                .iter()
                .map(|x| x.as_f64().unwrap())
                .collect()
        };
        let (got, q) = (num(pos), num(&p["quat"]));
        let Some(i) = names.iter().position(|n| p["name"].as_str() == Some(n)) else {
            panic!("a tracker we do not have: {}", p["name"]);
        };
        let off = |e: &[f64; 3]| (0..3).map(|k| (e[k] - got[k]).abs()).fold(0.0, f64::max);
        let (e, q_frd) = ours[i]
            .iter()
            .min_by(|a, b| off(&a.0).total_cmp(&off(&b.0)))
            .unwrap();
        assert!(
            off(e) < 1e-6,
            "{}: {got:?} is {} m from its every estimate",
            p["name"],
            off(e)
        );
        let ours_flu = nalgebra::UnitQuaternion::from_quaternion(nalgebra::Quaternion::new(
            q_frd[0], q_frd[1], q_frd[2], q_frd[3],
        )) * nalgebra::UnitQuaternion::from_axis_angle(
            &Vector3::x_axis(),
            std::f64::consts::PI,
        );
        let theirs = nalgebra::UnitQuaternion::from_quaternion(nalgebra::Quaternion::new(
            q[0], q[1], q[2], q[3],
        ));
        let angle = ours_flu.angle_to(&theirs);
        assert!(
            angle < 1e-6,
            "{}: its quaternion {q:?} is {angle} rad from ours",
            p["name"]
        );
        worst[i] = worst[i].max(angle);
        seen[i] += 1;
    }
    (seen, worst)
}

/// Every connection of every client (`vrpn_read.py`'s lines per connection) read both
/// crossing vehicles, more than 20 poses each, every one of them ours ([`check_body_poses`]).
fn check_clients(
    what: &str,
    a: &[Vec<String>],
    b: &[Vec<String>],
    ours: &[Vec<([f64; 3], [f64; 4])>],
) {
    for (who, runs) in [("A", a), ("B", b)] {
        for (k, lines) in runs.iter().enumerate() {
            let (seen, worst) = check_body_poses(lines, &["amber", "cyan"], ours);
            eprintln!(
                "{what}, client {who} connection {k}: amber {} poses, cyan {} (rotation within {:.1e} rad), each its own",
                seen[0], seen[1], worst[0].max(worst[1])
            );
            assert!(seen.iter().all(|&n| n > 20), "{who} {k}: {seen:?}");
        }
    }
}

/// Two clients of `addr` at once: A reads for `a_seconds`, B `b_turns` times in turn for
/// `b_seconds` each (leaving and coming back, a process per connection); each connection's
/// lines, once both are done.
fn two_clients(
    addr: &str,
    a_seconds: &'static str,
    b_turns: usize,
    b_seconds: &'static str,
) -> (Vec<Vec<String>>, Vec<Vec<String>>) {
    let a = {
        let addr = addr.to_owned();
        std::thread::spawn(move || vec![read_client(&addr, a_seconds)])
    };
    let addr = addr.to_owned();
    let b = std::thread::spawn(move || {
        (0..b_turns)
            .map(|_| read_client(&addr, b_seconds))
            .collect()
    });
    (a.join().unwrap(), b.join().unwrap())
}

/// The crossing vehicles' estimates CSVs in `dir` (amber's, cyan's), as [`body_estimates`].
fn crossing_estimates(dir: &std::path::Path) -> Vec<Vec<([f64; 3], [f64; 4])>> {
    ["amber", "cyan"]
        .iter()
        .map(|n| body_estimates(&dir.join(format!("estimates-{n}.csv"))))
        .collect()
}

/// `vrpn_read.py` against `addr` for `seconds`, in a process of its own: its JSON lines.
fn read_client(addr: &str, seconds: &str) -> Vec<String> {
    let python = std::env::var("FISHEYE_MOCAP_PYTHON").unwrap_or_else(|_| "python3".into());
    let script = concat!(env!("CARGO_MANIFEST_DIR"), "/tests/fixtures/vrpn_read.py");
    let out = Command::new(&python)
        .args([script, addr, seconds])
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "client failed: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    let lines: Vec<String> = out.stdout.lines().map(|l| l.unwrap()).collect();
    assert_eq!(lines.last().map(String::as_str), Some("{\"done\": true}"));
    lines
}

/// The crossing scenario (two quadrotors with LED constellations, amber and cyan), its true
/// lenses and its calibration, as the SITL harness prepares them.
fn crossing() -> (
    fisheye_mocap_sitl::scenario::Scenario,
    Vec<fisheye_mocap::camera::Lens>,
    fisheye_mocap_sitl::measure::Setup,
) {
    let path = concat!(env!("CARGO_MANIFEST_DIR"), "/sitl/scenarios/crossing.toml");
    let sc = fisheye_mocap_sitl::scenario::Scenario::load(std::path::Path::new(path)).unwrap();
    let lenses = fisheye_mocap_sitl::measure::true_lenses(&sc);
    let setup = fisheye_mocap_sitl::measure::prepare(&sc, &lenses).unwrap();
    (sc, lenses, setup)
}

#[test]
#[ignore = "needs motioncapture: pip install motioncapture numpy && FISHEYE_MOCAP_PYTHON=python cargo test --test vrpn -- --ignored"]
fn libmotioncapture_reads_each_vehicle_by_name_during_a_replay_of_a_recorded_fleet_flight() {
    // `fisheye-mocap-sitl record` of the crossing (two constellations), then the daemon binary
    // `replay --vrpn` at the recorded pace, as a lab would replay a flight into its tools:
    // client A reads throughout, B leaves and comes back three times; every pose is one of that
    // vehicle's replayed estimates (its own CSV), position and rotation.
    let (sc, lenses, setup) = crossing();
    let dir = tempfile::tempdir().unwrap();
    let data = dir.path().join("data");
    let r = fisheye_mocap_sitl::record::record(&sc, &data, Some(7.0), &lenses, &setup).unwrap();
    assert_eq!(r.truths.len(), 2);
    let addr = format!("127.0.0.1:{}", common::free_port());
    let est = dir.path().join("estimates.csv");
    let replay = Command::new(env!("CARGO_BIN_EXE_fisheye-mocap"))
        .arg("replay")
        .arg("--config")
        .arg(data.join("daemon.toml"))
        .arg("--data")
        .arg(&data)
        .arg("--out")
        .arg(&est)
        .args(["--vrpn", &addr])
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    let (ra, rb) = two_clients(&addr, "6", 3, "1.6");
    let out = replay.wait_with_output().unwrap();
    let said = String::from_utf8_lossy(&out.stderr);
    assert!(out.status.success(), "replay failed: {said}");
    assert!(said.contains("VRPN server: 127.0.0.1:"), "{said}");
    let ours = crossing_estimates(dir.path());
    assert!(
        ours.iter().all(|o| o.len() > 190),
        "{:?}",
        ours.iter().map(Vec::len).collect::<Vec<_>>()
    );
    check_clients("replay", &ra, &rb, &ours);
}

#[test]
#[ignore = "needs motioncapture: pip install motioncapture numpy && FISHEYE_MOCAP_PYTHON=python cargo test --test vrpn -- --ignored"]
fn libmotioncapture_reads_each_vehicle_by_name_during_a_sitl_closed_loop_run() {
    // The built-in closed loop of the crossing (each vehicle on its own autopilot) with the
    // daemon serving VRPN (`fisheye-mocap-sitl run --vrpn`): A reads throughout, B twice; every
    // pose is one of the daemon's estimates of that vehicle.
    let (sc, lenses, setup) = crossing();
    let dir = tempfile::tempdir().unwrap();
    let addr = format!("127.0.0.1:{}", common::free_port());
    let run = {
        let (dir, addr) = (dir.path().to_owned(), addr.clone());
        std::thread::spawn(move || {
            fisheye_mocap_sitl::closed_loop_fleet::run(
                &sc,
                Some(8.0),
                &dir,
                false,
                &lenses,
                &setup,
                Some(&addr),
            )
            .unwrap()
        })
    };
    let (ra, rb) = two_clients(&addr, "4", 2, "1.5");
    let s = run.join().unwrap();
    assert!(s.vehicles.iter().all(|v| v.identity_swaps == 0));
    let ours = crossing_estimates(dir.path());
    check_clients("SITL run", &ra, &rb, &ours);
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_peer_that_is_not_vrpn_or_stops_reading_does_not_disturb_the_others() {
    let cfg = vrpn_config();
    let d = Daemon::start(&cfg, &DaemonOptions::default())
        .await
        .unwrap();
    let addr = d.vrpn_address.unwrap();
    // A peer that speaks HTTP: dropped after its "cookie".
    let mut http = tokio::net::TcpStream::connect(addr).await.unwrap();
    http.write_all(b"GET / HTTP/1.1\r\nHost: x\r\n\r\n")
        .await
        .unwrap();
    let mut cookie = [0u8; 24];
    http.read_exact(&mut cookie).await.unwrap();
    assert_eq!(&cookie[..19], b"vrpn: ver. 07.38  0");
    let mut rest = Vec::new();
    // Closed by the server (an end of stream, or a reset for the bytes it did not read).
    tokio::time::timeout(Duration::from_secs(5), http.read_to_end(&mut rest))
        .await
        .expect("the server closes it")
        .ok();
    // Malformed UDP connection requests: ignored (a port below 1024, garbage).
    let udp = tokio::net::UdpSocket::bind("127.0.0.1:0").await.unwrap();
    for junk in [&b"127.0.0.1 80\0"[..], b"\xff\xfe", b"x;rm 4000\0"] {
        udp.send_to(junk, addr).await.unwrap();
    }
    // A peer that handshakes and then never reads, and one that reads.
    let handshake = |mut s: tokio::net::TcpStream| async move {
        let mut c = [0u8; 24];
        s.read_exact(&mut c).await.unwrap();
        s.write_all(&c).await.unwrap();
        s
    };
    let _stuck = handshake(tokio::net::TcpStream::connect(addr).await.unwrap()).await;
    let mut good = handshake(tokio::net::TcpStream::connect(addr).await.unwrap()).await;
    let reader = tokio::spawn(async move {
        // The descriptions, then tracker reports: count Pos_Quat headers (type 0).
        let mut reports = 0;
        let mut header = [0u8; 24];
        let deadline = tokio::time::Instant::now() + Duration::from_secs(20);
        while reports < 150 && tokio::time::Instant::now() < deadline {
            if good.read_exact(&mut header).await.is_err() {
                break;
            }
            let len = u32::from_be_bytes(header[..4].try_into().unwrap()) as usize - 24;
            let mut p = vec![0u8; len.div_ceil(8) * 8];
            good.read_exact(&mut p).await.unwrap();
            if i32::from_be_bytes(header[16..20].try_into().unwrap()) == 0 {
                reports += 1;
            }
        }
        reports
    });
    // A light flying, fast enough to fill the stuck peer's socket buffers.
    fly(&d, &cfg, 200, Duration::ZERO).await;
    let reports = reader.await.unwrap();
    assert!(reports >= 150, "the reading client got {reports} reports");
    d.stop().await;
}

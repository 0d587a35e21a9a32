//! Offline replay of a recorded dataset (checked in, produced by the SITL recorder), checked
//! against its truth; and the replay command's handling of an unreadable frame.

use std::path::{Path, PathBuf};

use fisheye_mocap::config::Config;
use nalgebra::Vector3;

fn fixture() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/fixtures/replay-paper")
}

fn truth(dir: &Path) -> Vec<(u64, Vector3<f64>)> {
    std::fs::read_to_string(dir.join("truth.csv"))
        .unwrap()
        .lines()
        .skip(1)
        .map(|l| {
            let f: Vec<f64> = l.split(',').map(|v| v.parse().unwrap()).collect();
            (f[0] as u64, Vector3::new(f[4], f[5], f[6]))
        })
        .collect()
}

fn estimates(path: &Path) -> Vec<(u64, Vector3<f64>, f64)> {
    std::fs::read_to_string(path)
        .unwrap()
        .lines()
        .skip(1)
        .map(|l| {
            let f: Vec<f64> = l.split(',').map(|v| v.parse().unwrap()).collect();
            (f[0] as u64, Vector3::new(f[1], f[2], f[3]), f[7])
        })
        .collect()
}

#[test]
fn replayed_positions_match_the_recorded_truth() {
    let dir = fixture();
    let cfg = Config::load(&dir.join("daemon.toml")).unwrap();
    let out = tempfile::tempdir().unwrap();
    let csv = out.path().join("estimates.csv");
    let s = fisheye_mocap::replay::replay(&cfg, &dir, &csv).unwrap();
    assert_eq!(s.frames, 12);
    assert_eq!(s.unreadable, 0);
    let est = estimates(&csv);
    assert!(est.len() >= 5, "{} estimates", est.len());
    let truth = truth(&dir);
    for (t, p, cxx) in &est {
        let (_, want) = truth
            .iter()
            .find(|(tt, _)| tt == t)
            .expect("estimate at a capture time");
        let err = (p - want).norm();
        assert!(err < 3e-3, "at {t} us: {err} m off");
        assert!(*cxx > 0.0 && *cxx < 1e-4);
    }
}

#[test]
fn replay_command_skips_an_unreadable_frame_and_says_which() {
    let src = fixture();
    let dir = tempfile::tempdir().unwrap();
    for sub in ["cam0", "cam1"] {
        std::fs::create_dir_all(dir.path().join(sub)).unwrap();
        for e in std::fs::read_dir(src.join(sub)).unwrap() {
            let e = e.unwrap();
            std::fs::copy(e.path(), dir.path().join(sub).join(e.file_name())).unwrap();
        }
    }
    for f in ["index.csv", "truth.csv", "daemon.toml"] {
        std::fs::copy(src.join(f), dir.path().join(f)).unwrap();
    }
    let victim = dir.path().join("cam1/000003.png");
    let bytes = std::fs::read(&victim).unwrap();
    std::fs::write(&victim, &bytes[..bytes.len() / 4]).unwrap();
    let out = dir.path().join("est.csv");
    let o = std::process::Command::new(env!("CARGO_BIN_EXE_fisheye-mocap"))
        .args(["replay", "--config"])
        .arg(dir.path().join("daemon.toml"))
        .arg("--data")
        .arg(dir.path())
        .arg("--out")
        .arg(&out)
        .output()
        .unwrap();
    let err = String::from_utf8_lossy(&o.stderr);
    assert_eq!(o.status.code(), Some(1), "{err}");
    assert!(err.contains("000003.png"), "{err}");
    assert!(err.contains("1 unreadable frames skipped"), "{err}");
    // The other frames still gave estimates.
    assert!(estimates(&out).len() >= 4);
}

#[test]
fn a_gap_longer_than_the_lost_timeout_increments_the_reset_counter() {
    // The fixture without captures 2 and 3 (a 100 ms hole), with a 50 ms lost timeout.
    let src = fixture();
    let dir = tempfile::tempdir().unwrap();
    let index = std::fs::read_to_string(src.join("index.csv")).unwrap();
    let mut kept = String::new();
    for (i, line) in index.lines().enumerate() {
        let f: Vec<&str> = line.split(',').collect();
        if i == 0 {
            kept.push_str(line);
        } else if f[1] == "2" || f[1] == "3" {
            continue;
        } else {
            let file = src.join(f[3]);
            kept.push_str(&format!("{},{},{},{}", f[0], f[1], f[2], file.display()));
        }
        kept.push('\n');
    }
    std::fs::write(dir.path().join("index.csv"), kept).unwrap();
    let mut cfg = Config::load(&src.join("daemon.toml")).unwrap();
    cfg.link.lost_timeout_ms = 50;
    let csv = dir.path().join("estimates.csv");
    let s = fisheye_mocap::replay::replay(&cfg, dir.path(), &csv).unwrap();
    assert_eq!(s.frames, 8);
    let text = std::fs::read_to_string(&csv).unwrap();
    let header: Vec<&str> = text.lines().next().unwrap().split(',').collect();
    let col = |name: &str| header.iter().position(|h| *h == name).unwrap();
    let (ti, ri, li) = (col("capture_us"), col("reset_counter"), col("latency_us"));
    let rows: Vec<(u64, u32, f64)> = text
        .lines()
        .skip(1)
        .map(|l| {
            let f: Vec<&str> = l.split(',').collect();
            (
                f[ti].parse().unwrap(),
                f[ri].parse().unwrap(),
                f[li].parse().unwrap(),
            )
        })
        .collect();
    for (t, reset, latency) in &rows {
        assert_eq!(*reset, u32::from(*t > 100_000), "at {t} us");
        assert!(*latency > 0.0 && *latency < 1e6, "latency {latency} us");
    }
    assert!(
        rows.iter().any(|r| r.0 > 100_000),
        "no estimate after the gap"
    );
}

#[test]
fn a_realtime_replay_plays_the_flight_into_an_autopilot_at_the_recorded_pace() {
    use mavlink::dialects::common::MavMessage;
    let dir = fixture();
    let cfg = Config::load(&dir.join("daemon.toml")).unwrap();
    let ap = std::net::UdpSocket::bind("127.0.0.1:0").unwrap();
    ap.set_read_timeout(Some(std::time::Duration::from_millis(50)))
        .unwrap();
    let port = ap.local_addr().unwrap().port();
    let out = tempfile::tempdir().unwrap();
    let csv = out.path().join("estimates.csv");
    let (c, d, p) = (cfg.clone(), dir.clone(), csv.clone());
    let started = std::time::Instant::now();
    let player = std::thread::spawn(move || {
        fisheye_mocap::replay::replay_with(
            &c,
            &d,
            &p,
            &fisheye_mocap::replay::ReplayOptions {
                realtime: true,
                link: Some(format!("udpout:127.0.0.1:{port}")),
                ..Default::default()
            },
        )
        .unwrap()
    });
    let mut got = Vec::new();
    let mut buf = [0u8; 2048];
    while started.elapsed() < std::time::Duration::from_secs(2) {
        if let Ok(n) = ap.recv(&mut buf) {
            let mut r = mavlink::MavlinkReader::new(&buf[..n]);
            while let Ok((_, m)) = r.read_message::<MavMessage>(mavlink::MavlinkVersion::V2) {
                if let MavMessage::VISION_POSITION_ESTIMATE(v) = m {
                    got.push((started.elapsed(), v));
                }
            }
        }
        if player.is_finished() && got.len() >= 5 {
            break;
        }
    }
    let s = player.join().unwrap();
    let played = started.elapsed();
    let est = estimates(&csv);
    assert_eq!(s.estimates, est.len());
    assert!(
        got.len() >= est.len() - 1,
        "{} of {} estimates sent",
        got.len(),
        est.len()
    );
    // The recording spans 5 frame intervals of 33.3 ms: played at that pace, not at once.
    assert!(
        played >= std::time::Duration::from_millis(160),
        "played in {played:?}"
    );
    let spread = got.last().unwrap().0 - got.first().unwrap().0;
    assert!(
        spread >= std::time::Duration::from_millis(100),
        "sent within {spread:?}"
    );
    // Each message is its estimate in NED (heading 0: north = room x, east = -room y), the
    // light's 3 cm lever arm removed with a level attitude (no ATTITUDE from this autopilot).
    for (_, v) in &got {
        let (t, p, _) = est
            .iter()
            .find(|(t, _, _)| *t == v.usec)
            .expect("a message for a recorded capture time");
        let ned = [p.x, -p.y, -p.z + 0.03];
        for (a, b) in [v.x, v.y, v.z].iter().zip(ned) {
            assert!(
                (f64::from(*a) - b).abs() < 1e-5,
                "at {t} us: {a} against {b}"
            );
        }
    }
}

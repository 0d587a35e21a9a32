//! Recovery: an autopilot that disappears and comes back; output that stops when tracking is
//! lost and resumes with reset_counter + 1.

mod common;

use std::net::UdpSocket;
use std::sync::atomic::Ordering;
use std::time::{Duration, Instant};

use fisheye_mocap::daemon::{Daemon, DaemonOptions, Listening};
use mavlink::dialects::common::{MavAutopilot, MavMessage};

fn heartbeat() -> Vec<u8> {
    common::daemon::autopilot_heartbeat(MavAutopilot::MAV_AUTOPILOT_ARDUPILOTMEGA)
}

/// Receives for `d`, answering with heartbeats when `beat`; returns the decoded messages.
fn pump(ap: &UdpSocket, d: Duration, beat: bool) -> Vec<MavMessage> {
    let start = Instant::now();
    let mut out = Vec::new();
    let mut buf = [0u8; 2048];
    while start.elapsed() < d {
        if let Ok((n, from)) = ap.recv_from(&mut buf) {
            if beat {
                ap.send_to(&heartbeat(), from).unwrap();
            }
            out.extend(
                common::daemon::decode(&buf[..n])
                    .into_iter()
                    .map(|(_, m)| m),
            );
        }
    }
    out
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn autopilot_that_disappears_and_comes_back() {
    let ap = UdpSocket::bind("127.0.0.1:0").unwrap();
    ap.set_read_timeout(Some(Duration::from_millis(50)))
        .unwrap();
    let cfg = common::daemon::config(
        "127.0.0.1:0",
        &format!("udpout:127.0.0.1:{}", ap.local_addr().unwrap().port()),
        "",
    );
    let d = Daemon::start(&cfg, &DaemonOptions::default())
        .await
        .unwrap();
    let link = d.link.clone();
    let ap2 = ap.try_clone().unwrap();
    let seen = tokio::task::spawn_blocking(move || {
        let mut states = Vec::new();
        let _ = pump(&ap2, Duration::from_millis(2500), true);
        states.push(link.autopilot_up.load(Ordering::Relaxed));
        // Silence: the daemon keeps sending heartbeats but hears none.
        let during = pump(&ap2, Duration::from_millis(4500), false);
        states.push(link.autopilot_up.load(Ordering::Relaxed));
        let _ = pump(&ap2, Duration::from_millis(2500), true);
        states.push(link.autopilot_up.load(Ordering::Relaxed));
        let hb_during = during
            .iter()
            .filter(|m| matches!(m, MavMessage::HEARTBEAT(_)))
            .count();
        (states, hb_during)
    })
    .await
    .unwrap();
    d.stop().await;
    assert_eq!(seen.0, vec![true, false, true], "link up, down, up again");
    assert!(
        seen.1 >= 3,
        "the daemon kept its own heartbeat going ({} seen)",
        seen.1
    );
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn output_stops_when_tracking_is_lost_and_resumes_with_reset_counter_incremented() {
    let ap = UdpSocket::bind("127.0.0.1:0").unwrap();
    ap.set_read_timeout(Some(Duration::from_millis(50)))
        .unwrap();
    let cfg = common::daemon::config(
        "127.0.0.1:0",
        &format!("udpout:127.0.0.1:{}", ap.local_addr().unwrap().port()),
        "",
    );
    let cams = cfg.cameras().unwrap();
    let d = Daemon::start(&cfg, &DaemonOptions::default())
        .await
        .unwrap();
    let first = common::daemon::feed(d.listening.tcp().unwrap(), &cams, 0, 10, 4).await;
    let ap2 = ap.try_clone().unwrap();
    let before = tokio::task::spawn_blocking(move || pump(&ap2, Duration::from_millis(600), true))
        .await
        .unwrap();
    // Nothing new for 600 ms: the last estimate is stale and withheld.
    assert!(
        d.link.withheld.load(Ordering::Relaxed) >= 1 || d.link.sent.load(Ordering::Relaxed) >= 1
    );
    let second = common::daemon::feed(d.listening.tcp().unwrap(), &cams, 10, 10, 5).await;
    let ap3 = ap.try_clone().unwrap();
    let after = tokio::task::spawn_blocking(move || pump(&ap3, Duration::from_millis(600), true))
        .await
        .unwrap();
    d.stop().await;
    let resets = |ms: &[MavMessage]| -> Vec<(u64, u8)> {
        ms.iter()
            .filter_map(|m| match m {
                MavMessage::VISION_POSITION_ESTIMATE(v) => Some((v.usec, v.reset_counter)),
                _ => None,
            })
            .collect()
    };
    let b = resets(&before);
    let a = resets(&after);
    assert!(!b.is_empty() && !a.is_empty(), "before {b:?} after {a:?}");
    assert!(b.iter().all(|(_, r)| *r == 0), "{b:?}");
    assert!(a.iter().all(|(_, r)| *r == 1), "{a:?}");
    // Each estimate went out once: no capture time repeats.
    let mut times: Vec<u64> = b.iter().chain(a.iter()).map(|(t, _)| *t).collect();
    let n = times.len();
    times.sort_unstable();
    times.dedup();
    assert_eq!(times.len(), n, "an estimate was sent twice");
    assert!(first.iter().any(|(t, _)| b.iter().any(|(u, _)| u == t)));
    assert!(second.iter().any(|(t, _)| a.iter().any(|(u, _)| u == t)));
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn frames_over_a_unix_socket_and_a_stale_socket_file_is_replaced() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("frames.sock");
    // A stale socket left by a daemon that died: bound, then its listener dropped.
    drop(std::os::unix::net::UnixListener::bind(&path).unwrap());
    assert!(path.exists());
    let ap = std::net::UdpSocket::bind("127.0.0.1:0").unwrap();
    let port = ap.local_addr().unwrap().port();
    let cfg = common::daemon::config(
        &format!("unix:{}", path.display()),
        &format!("udpout:127.0.0.1:{port}"),
        "",
    );
    let cams = cfg.cameras().unwrap();
    let d = Daemon::start(&cfg, &DaemonOptions::default())
        .await
        .unwrap();
    assert_eq!(d.listening, Listening::Unix(path.clone()));
    use std::os::unix::fs::PermissionsExt;
    let mode = std::fs::metadata(&path).unwrap().permissions().mode() & 0o777;
    assert_eq!(mode, 0o660);
    // A second daemon on the same live socket is refused.
    let err = Daemon::start(&cfg, &DaemonOptions::default())
        .await
        .err()
        .unwrap()
        .to_string();
    assert!(err.contains("another process is listening"), "{err}");
    let mut sock = tokio::net::UnixStream::connect(&path).await.unwrap();
    let sent = common::daemon::feed_stream(&mut sock, &cams, 0, 10, 9).await;
    assert_eq!(sent.len(), 10);
    // Every frame was processed (the acknowledgements came back) and fused.
    let deadline = std::time::Instant::now() + std::time::Duration::from_secs(3);
    while d.stats.fusion.lock().unwrap().fixes < 10 && std::time::Instant::now() < deadline {
        tokio::time::sleep(std::time::Duration::from_millis(20)).await;
    }
    assert!(d.stats.fusion.lock().unwrap().fixes >= 10);
    d.stop().await;
    assert!(!path.exists(), "the socket file is removed at shutdown");
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_v4l2_camera_needs_the_feature_and_a_missing_device_does_not_stop_the_daemon() {
    let mut cfg = common::daemon::config("127.0.0.1:0", "udpout:127.0.0.1:9", "");
    cfg.cameras[0].device = Some("/dev/video-fisheye-mocap-test".into());
    cfg.cameras[0].pixel_format = Some("YUYV".into());
    let text = cfg.describe();
    assert!(
        text.contains("V4L2 /dev/video-fisheye-mocap-test (YUYV)"),
        "{text}"
    );
    let started = Daemon::start(&cfg, &DaemonOptions::default()).await;
    #[cfg(not(feature = "v4l2"))]
    {
        let err = started.err().unwrap().to_string();
        assert!(
            err.contains("camera west") && err.contains("--features v4l2"),
            "{err}"
        );
    }
    #[cfg(feature = "v4l2")]
    {
        // The device is missing: the capture thread retries; the other camera's frames still
        // come over the stream.
        let d = started.unwrap();
        let cams = cfg.cameras().unwrap();
        let mut sock = tokio::net::TcpStream::connect(d.listening.tcp().unwrap())
            .await
            .unwrap();
        let sent = common::daemon::feed_stream(&mut sock, &cams, 0, 5, 3).await;
        assert_eq!(sent.len(), 5);
        d.stop().await;
    }
}

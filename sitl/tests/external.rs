//! Alongside an autopilot SITL, with the simulator and the autopilot played by fakes on
//! loopback UDP: the fake simulator streams HIL_STATE_QUATERNION (as PX4 does once asked with
//! MAV_CMD_SET_MESSAGE_INTERVAL), the harness renders that vehicle, and the daemon's
//! VISION_POSITION_ESTIMATE reaching the fake autopilot must be that vehicle's position.

use std::net::UdpSocket;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::time::{Duration, Instant};

use fisheye_mocap_sitl::external::{self, ExternalOptions, Simulator};
use fisheye_mocap_sitl::measure;
use fisheye_mocap_sitl::scenario::Scenario;
use mavlink::dialects::common::{MavMessage, HIL_STATE_QUATERNION_DATA};
use mavlink::MavHeader;

const ORIGIN: (f64, f64, f64) = (47.397742, 8.545594, 488.0);

fn decode(buf: &[u8]) -> Vec<MavMessage> {
    let mut r = mavlink::MavlinkReader::new(buf);
    let mut v = Vec::new();
    while let Ok((_, m)) = r.read_message::<MavMessage>(mavlink::MavlinkVersion::V2) {
        v.push(m);
    }
    v
}

#[test]
fn the_daemon_reports_the_simulated_vehicle_to_the_autopilot() {
    let sc = Scenario::load(std::path::Path::new(concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/scenarios/paper.toml"
    )))
    .unwrap();
    let sim = UdpSocket::bind("127.0.0.1:0").unwrap();
    sim.set_read_timeout(Some(Duration::from_millis(5)))
        .unwrap();
    let sim_port = sim.local_addr().unwrap().port();
    let ap = UdpSocket::bind("127.0.0.1:0").unwrap();
    ap.set_read_timeout(Some(Duration::from_millis(20)))
        .unwrap();
    let ap_port = ap.local_addr().unwrap().port();
    let done = Arc::new(AtomicBool::new(false));

    // The fake simulator: 0.8 m up, 0.1 m east, moving north at 5 cm/s from 0.2 m, level.
    let stop = done.clone();
    let simulator = std::thread::spawn(move || {
        let mut buf = [0u8; 2048];
        let mut peer = None;
        let mut asked_for = None;
        let mut t0 = None;
        let mut last = Instant::now();
        while !stop.load(Ordering::Relaxed) {
            if let Ok((n, from)) = sim.recv_from(&mut buf) {
                for m in decode(&buf[..n]) {
                    if let MavMessage::COMMAND_LONG(c) = m {
                        if c.command as u32 == 511 {
                            asked_for = Some(c.param1 as u32);
                            peer = Some(from);
                        }
                    }
                }
            }
            let (Some(p), Some(115)) = (peer, asked_for) else {
                continue;
            };
            if last.elapsed() < Duration::from_millis(10) {
                continue;
            }
            last = Instant::now();
            // The vehicle's clock starts when the harness first asks.
            let t = t0.get_or_insert_with(Instant::now).elapsed().as_secs_f64();
            let north = 0.2 + 0.05 * t;
            let lat = ORIGIN.0 + (north / 6_371_000.0f64).to_degrees();
            let lon = ORIGIN.1 + (0.1 / (6_371_000.0 * ORIGIN.0.to_radians().cos())).to_degrees();
            let msg = MavMessage::HIL_STATE_QUATERNION(HIL_STATE_QUATERNION_DATA {
                time_usec: (t * 1e6) as u64,
                attitude_quaternion: [1.0, 0.0, 0.0, 0.0],
                lat: (lat * 1e7).round() as i32,
                lon: (lon * 1e7).round() as i32,
                alt: ((ORIGIN.2 + 0.8) * 1000.0) as i32,
                vx: 5,
                ..HIL_STATE_QUATERNION_DATA::default()
            });
            let mut out = Vec::new();
            let h = MavHeader {
                system_id: 1,
                component_id: 1,
                sequence: 0,
            };
            mavlink::write_v2_msg(&mut out, h, &msg).unwrap();
            let _ = sim.send_to(&out, p);
        }
        asked_for
    });

    // The fake autopilot: collects what the daemon sends.
    let stop = done.clone();
    let autopilot = std::thread::spawn(move || {
        let mut buf = [0u8; 2048];
        let mut vpe = Vec::new();
        while !stop.load(Ordering::Relaxed) {
            if let Ok(n) = ap.recv(&mut buf) {
                for m in decode(&buf[..n]) {
                    if let MavMessage::VISION_POSITION_ESTIMATE(v) = m {
                        vpe.push(v);
                    }
                }
            }
        }
        vpe
    });

    let lenses = measure::true_lenses(&sc);
    let setup = measure::prepare(&sc, &lenses).unwrap();
    let dir = tempfile::tempdir().unwrap();
    let s = external::run(
        &sc,
        &ExternalOptions {
            simulator: Simulator::Px4,
            truth_address: format!("udpout:127.0.0.1:{sim_port}"),
            link_address: format!("udpout:127.0.0.1:{ap_port}"),
            origin: Some(ORIGIN),
            heading_deg: 0.0,
            duration: 3.0,
            truth_rate_hz: 100.0,
            pilot_address: None,
            mission: None,
            feed: external::Feed::Ours,
            out: dir.path().to_owned(),
            ui: None,
        },
        &lenses,
        &setup,
    )
    .unwrap();
    std::thread::sleep(Duration::from_millis(200));
    done.store(true, Ordering::Relaxed);
    assert_eq!(
        simulator.join().unwrap(),
        Some(115),
        "the harness asked for HIL_STATE_QUATERNION"
    );
    let vpe = autopilot.join().unwrap();
    // This runs in real time in a debug build, on CI machines that are busy: the rates are
    // checked loosely (half of the nominal 90 frames and 300 truth samples); what the test is
    // about is the positions below.
    assert!(
        s.frames >= 45,
        "{} frames in 3 s at 30 Hz (fewer than half)",
        s.frames
    );
    assert!(s.truth.len() >= 150, "{} truth samples", s.truth.len());
    // The recorder saw what the autopilot received.
    assert!(
        s.sent.len() + 5 >= vpe.len(),
        "{} recorded, {} received",
        s.sent.len(),
        vpe.len()
    );
    assert!(
        vpe.len() >= 30,
        "{} estimates reached the autopilot",
        vpe.len()
    );
    // East and down are constant: within 2 mm of the truth as HIL_STATE_QUATERNION carries it
    // (degE7: 7.5 mm steps in east here); north grows from 0.2 m at 5 cm/s.
    let lon_sent =
        (ORIGIN.1 + (0.1 / (6_371_000.0 * ORIGIN.0.to_radians().cos())).to_degrees()) * 1e7;
    let east = external::to_ned(
        Simulator::Px4,
        ORIGIN.0,
        lon_sent.round() * 1e-7,
        ORIGIN.2,
        ORIGIN,
    )
    .y;
    for v in &vpe {
        assert!(
            (f64::from(v.y) - east).abs() < 2e-3,
            "east {} against {east}",
            v.y
        );
        assert!((f64::from(v.z) + 0.8).abs() < 2e-3, "down {}", v.z);
        assert!(
            f64::from(v.x) > 0.19 && f64::from(v.x) < 0.2 + 0.05 * 4.0,
            "north {}",
            v.x
        );
    }
    let first = f64::from(vpe[0].x);
    let last = f64::from(vpe[vpe.len() - 1].x);
    assert!(last - first > 0.08, "north moved {} m", last - first);
    assert!(dir.path().join("truth.csv").exists() && dir.path().join("daemon.toml").exists());
}

//! Several vehicles in the daemon (issue 28): `[[vehicles]]` checked at load, and two
//! single-light vehicles flown past each other through the frame stream, each autopilot (a
//! fake one on a UDP socket) getting its own vehicle's VISION_POSITION_ESTIMATE and never the
//! other's.

mod common;

use std::net::UdpSocket;
use std::time::{Duration, Instant};

use common::daemon::{autopilot_heartbeat, decode, fleet_config_text, AMBER, CYAN};
use fisheye_mocap::config::Config;
use fisheye_mocap::daemon::{Daemon, DaemonOptions};
use mavlink::dialects::common::{MavAutopilot, MavMessage, VISION_POSITION_ESTIMATE_DATA};
use nalgebra::Vector3;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;

const PAD_A: [f64; 3] = [-0.5, 0.0, 0.5];
const PAD_B: [f64; 3] = [0.5, 0.0, 0.5];

#[test]
fn vehicles_are_checked_at_load_each_error_naming_its_field() {
    let path = std::path::Path::new("lab.toml");
    let good = fleet_config_text(
        "127.0.0.1:0",
        &[
            ("red", PAD_A, "udpout:127.0.0.1:14550"),
            ("blue", PAD_B, "udpout:127.0.0.1:14560"),
        ],
    );
    let cfg = Config::parse(&good, path).unwrap();
    assert!(cfg.is_fleet());
    assert_eq!(cfg.vehicle_entries().len(), 2);
    // `check` names every vehicle, its pad and its link.
    let d = cfg.describe();
    for want in [
        "vehicles: 2, one light each",
        "vehicle red: light at (0.000, 0.000, -0.030) m FRD",
        "take-off pad (0.500, 0.000, 0.500) m",
        "red link: udpout:127.0.0.1:14550",
        "blue link: udpout:127.0.0.1:14560",
        "MAVLink to 127.0.0.1:14560",
    ] {
        assert!(d.contains(want), "`{want}` not in:\n{d}");
    }
    let with_vrpn = format!("{good}\n[vrpn]\nlisten = \"127.0.0.1:3883\"\n");
    let d = Config::parse(&with_vrpn, path).unwrap().describe();
    assert!(
        d.contains("tracker \"red\"") && d.contains("tracker \"blue\""),
        "{d}"
    );

    let cases = [
        (
            good.replace("name = \"blue\"", "name = \"red\""),
            "vehicles[1].name",
        ),
        (
            good.replace("udpout:127.0.0.1:14560", "udpout:localhost:14550"),
            "vehicles[1].link.address",
        ),
        (
            good.replace("udpout:127.0.0.1:14550", "udpin:0.0.0.0:14550")
                .replace("udpout:127.0.0.1:14560", "udpin:127.0.0.1:14550"),
            "vehicles[1].link.address",
        ),
        (
            good.replace(
                "start_position_m = [0.5, 0, 0.5]",
                "start_position_m = [-0.4, 0, 0.5]",
            ),
            "vehicles[1].start_position_m",
        ),
        (
            good.replacen(
                "light_offset_frd_m = [0.0, 0.0, -0.03]",
                "lights_frd_m = [[0.2, 0.0, 0.0], [0.0, 0.2, 0.0], [-0.2, 0.0, 0.0]]",
                1,
            ),
            "vehicles[0].lights_frd_m",
        ),
        (
            format!("{good}\n[vehicle]\nlight_offset_frd_m = [0.0, 0.0, 0.0]\n"),
            "vehicle",
        ),
        (
            good.replacen("start_position_m = [-0.5, 0, 0.5]\n", "", 1),
            "vehicles[0].start_position_m",
        ),
        (
            good.replacen("rate_hz = 50.0", "rate_hz = 0.0", 1),
            "vehicles[0].link.rate_hz",
        ),
        (
            good.replacen("address = \"udpout:127.0.0.1:14550\"\n", "", 1),
            "vehicles[0]",
        ),
    ];
    for (text, field) in cases {
        let e = Config::parse(&text, path).unwrap_err().to_string();
        assert!(e.starts_with("lab.toml"), "{e}");
        assert!(e.contains(field), "expected `{field}` in: {e}");
        assert!(!e.contains('\n'), "one line: {e}");
    }
    // A file with neither [vehicle] nor [[vehicles]] names what is missing.
    let start = good.find("[[vehicles]]").unwrap();
    let e = Config::parse(&good[..start], path).unwrap_err().to_string();
    assert!(e.contains("vehicle.light_offset_frd_m"), "{e}");
}

/// A fake autopilot: a UDP socket that answers with heartbeats and keeps every
/// VISION_POSITION_ESTIMATE.
fn autopilot() -> UdpSocket {
    let ap = UdpSocket::bind("127.0.0.1:0").unwrap();
    ap.set_read_timeout(Some(Duration::from_millis(20)))
        .unwrap();
    ap
}

fn drain(ap: &UdpSocket, got: &mut Vec<VISION_POSITION_ESTIMATE_DATA>) {
    let mut buf = [0u8; 2048];
    while let Ok((n, from)) = ap.recv_from(&mut buf) {
        let _ = ap.send_to(&autopilot_heartbeat(MavAutopilot::MAV_AUTOPILOT_PX4), from);
        for (_, m) in decode(&buf[..n]) {
            if let MavMessage::VISION_POSITION_ESTIMATE(v) = m {
                got.push(v);
            }
        }
    }
}

/// What two vehicles crossing gave: each autopilot's estimates, the truth by capture time, and
/// the fleet's counters.
struct Crossing {
    got: [Vec<VISION_POSITION_ESTIMATE_DATA>; 2],
    truth: Vec<(u64, [Vector3<f64>; 2])>,
    vehicles: Vec<fisheye_mocap::daemon::VehicleStatus>,
}

/// Red flies from its pad to blue's and blue the other way, `2 * bump` metres apart in y where
/// they cross; 90 frames at 30 Hz through the frame stream, two fake autopilots listening.
async fn cross(bump: f64) -> Crossing {
    let (ap_a, ap_b) = (autopilot(), autopilot());
    let addr = |ap: &UdpSocket| format!("udpout:127.0.0.1:{}", ap.local_addr().unwrap().port());
    let (la, lb) = (addr(&ap_a), addr(&ap_b));
    let text = fleet_config_text("127.0.0.1:0", &[("red", PAD_A, &la), ("blue", PAD_B, &lb)]);
    let cfg = Config::parse(&text, std::path::Path::new("test.toml")).unwrap();
    let cams = cfg.cameras().unwrap();
    let d = Daemon::start(&cfg, &DaemonOptions::default())
        .await
        .unwrap();
    assert_eq!(d.links.len(), 2);
    let mut sock = tokio::net::TcpStream::connect(d.listening.tcp().unwrap())
        .await
        .unwrap();
    sock.set_nodelay(true).unwrap();
    let n = 90u64;
    let at = |k: u64| -> [Vector3<f64>; 2] {
        let s = k as f64 / (n - 1) as f64;
        let b = bump * (std::f64::consts::PI * s).sin();
        [
            Vector3::new(-0.5 + s, b, 0.5 + 0.3 * s),
            Vector3::new(0.5 - s, -b, 0.5 + 0.3 * s),
        ]
    };
    let mut rng = ChaCha8Rng::seed_from_u64(5);
    let mut truth = Vec::new();
    let (mut got_a, mut got_b) = (Vec::new(), Vec::new());
    for k in 0..n {
        let t = 1_000_000 + k * 33_333;
        let lights = at(k);
        common::daemon::send_lights_lockstep(&mut sock, &cams, &lights, k, t, &mut rng).await;
        truth.push((t, lights));
        drain(&ap_a, &mut got_a);
        drain(&ap_b, &mut got_b);
    }
    let end = Instant::now() + Duration::from_millis(500);
    while Instant::now() < end {
        drain(&ap_a, &mut got_a);
        drain(&ap_b, &mut got_b);
    }
    let stats = d.stats.clone();
    d.stop().await;
    let vehicles = stats.vehicles.lock().unwrap().clone();
    Crossing {
        got: [got_a, got_b],
        truth,
        vehicles,
    }
}

/// Every estimate an autopilot got is its own vehicle's light (NED, the CoG 3 cm below it),
/// within 5 mm; prints each one's count and worst.
fn each_its_own(c: &Crossing) {
    let mut worst = [0.0f64; 2];
    for (mine, got) in c.got.iter().enumerate() {
        for v in got {
            let (_, lights) = c
                .truth
                .iter()
                .find(|(t, _)| *t == v.usec)
                .expect("usec is a capture time");
            let ned = |p: &Vector3<f64>| Vector3::new(p.x, -p.y, -p.z + 0.03);
            let sent = Vector3::new(f64::from(v.x), f64::from(v.y), f64::from(v.z));
            let err = (sent - ned(&lights[mine])).norm();
            let other = (sent - ned(&lights[1 - mine])).norm();
            assert!(
                err < 5e-3,
                "vehicle {mine} at {}: {err} m off its own light ({other} m from the other's)",
                v.usec
            );
            worst[mine] = worst[mine].max(err);
        }
        eprintln!(
            "{}: {} estimates, worst {:.2} mm, {:?}",
            c.vehicles[mine].name,
            got.len(),
            worst[mine] * 1e3,
            c.vehicles[mine]
        );
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn two_vehicles_cross_and_each_autopilot_gets_its_own() {
    // 0.3 m apart where they cross (about 5 degrees from either camera): told apart in every
    // frame. And 0.08 m apart, where the two lights' blobs join above the threshold: the
    // detector splits the blob into its two lights (`detect::split`), told apart as well.
    for bump in [0.15, 0.04] {
        let c = cross(bump).await;
        each_its_own(&c);
        for (i, name) in ["red", "blue"].iter().enumerate() {
            assert!(
                c.got[i].len() >= 75,
                "{name} ({bump}): {} estimates",
                c.got[i].len()
            );
            assert!(!c.vehicles[i].identity_lost, "{name} ({bump})");
        }
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn two_vehicles_too_close_to_tell_apart_are_withheld_never_swapped() {
    // 0.08 m apart where they cross: the two lights crowd in a camera, the guard withholds
    // them, their identities are lost; nothing sent is the other vehicle's.
    let c = cross(0.01).await;
    each_its_own(&c);
    for (i, name) in ["red", "blue"].iter().enumerate() {
        assert!(!c.got[i].is_empty(), "{name}: nothing before the crossing");
    }
    let withheld: u64 = c.vehicles.iter().map(|v| v.tracking.withheld).sum();
    let lost: u64 = c.vehicles.iter().map(|v| v.tracking.identity_losses).sum();
    assert!(withheld > 0 || lost > 0, "{:?}", c.vehicles);
}

/// `text` with each vehicle's light replaced by its constellation.
fn with_constellations(text: &str, lights: &[&[[f64; 3]; 4]]) -> String {
    let mut out = text.to_string();
    for l in lights {
        let leds: Vec<String> = l
            .iter()
            .map(|p| format!("[{}, {}, {}]", p[0], p[1], p[2]))
            .collect();
        out = out.replacen(
            "light_offset_frd_m = [0.0, 0.0, -0.03]",
            &format!("lights_frd_m = [{}]", leds.join(", ")),
            1,
        );
    }
    out
}

#[test]
fn constellations_in_vehicles_are_described_and_two_alike_refused_naming_both() {
    let path = std::path::Path::new("lab.toml");
    let good = with_constellations(
        &fleet_config_text(
            "127.0.0.1:0",
            &[
                ("amber", PAD_A, "udpout:127.0.0.1:14550"),
                ("cyan", PAD_B, "udpout:127.0.0.1:14560"),
            ],
        ),
        &[&AMBER, &CYAN],
    );
    let d = Config::parse(&good, path).unwrap().describe();
    assert!(d.contains("vehicles: 2, an LED constellation each"), "{d}");
    assert!(d.contains("vehicle cyan: 4 LEDs"), "{d}");
    // Cyan given three of amber's LEDs (in another order) and one of its own: a cold
    // start could take amber's LEDs for cyan's.
    let alike = [AMBER[1], [-0.1, 0.0, -0.02], AMBER[3], AMBER[0]];
    let bad = with_constellations(
        &fleet_config_text(
            "127.0.0.1:0",
            &[
                ("amber", PAD_A, "udpout:127.0.0.1:14550"),
                ("cyan", PAD_B, "udpout:127.0.0.1:14560"),
            ],
        ),
        &[&AMBER, &alike],
    );
    let e = Config::parse(&bad, path).unwrap_err().to_string();
    for want in [
        "vehicles[1].lights_frd_m",
        "\"cyan\"",
        "\"amber\"",
        "cannot tell",
    ] {
        assert!(e.contains(want), "`{want}` not in: {e}");
    }
    assert!(!e.contains('\n'), "{e}");
}

/// Body FRD -> room for a level vehicle heading `yaw` (radians from room +X toward +Y).
fn level(yaw: f64) -> nalgebra::Rotation3<f64> {
    let flu_to_frd = nalgebra::Matrix3::from_diagonal(&Vector3::new(1.0, -1.0, -1.0));
    nalgebra::Rotation3::from_matrix_unchecked(
        nalgebra::Rotation3::from_axis_angle(&Vector3::z_axis(), yaw).matrix() * flu_to_frd,
    )
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn two_constellations_cross_and_each_autopilot_gets_its_own_pose() {
    // Amber from its pad to cyan's at 0.5 m, cyan the other way at 1.0 m, turning: 0.5 m over
    // each other where they cross. Each autopilot gets its own vehicle's centre of gravity and
    // heading, never the other's, from the first frames (both start cold, anywhere).
    let (ap_a, ap_b) = (autopilot(), autopilot());
    let addr = |ap: &UdpSocket| format!("udpout:127.0.0.1:{}", ap.local_addr().unwrap().port());
    let (la, lb) = (addr(&ap_a), addr(&ap_b));
    let text = with_constellations(
        &fleet_config_text(
            "127.0.0.1:0",
            &[("amber", PAD_A, &la), ("cyan", PAD_B, &lb)],
        ),
        &[&AMBER, &CYAN],
    );
    let cfg = Config::parse(&text, std::path::Path::new("test.toml")).unwrap();
    let cams = cfg.cameras().unwrap();
    let d = Daemon::start(&cfg, &DaemonOptions::default())
        .await
        .unwrap();
    let mut sock = tokio::net::TcpStream::connect(d.listening.tcp().unwrap())
        .await
        .unwrap();
    sock.set_nodelay(true).unwrap();
    let n = 90u64;
    // (centre of gravity, heading) of each at frame k.
    let at = |k: u64| -> [(Vector3<f64>, f64); 2] {
        let s = k as f64 / (n - 1) as f64;
        [
            (Vector3::new(-0.5 + s, 0.0, 0.5), 0.0),
            (Vector3::new(0.5 - s, 0.0, 1.0), 1.5 + 1.2 * s),
        ]
    };
    let mut rng = ChaCha8Rng::seed_from_u64(7);
    let mut truth = Vec::new();
    let (mut got_a, mut got_b) = (Vec::new(), Vec::new());
    for k in 0..n {
        let t = 1_000_000 + k * 33_333;
        let poses = at(k);
        let mut leds = Vec::new();
        for ((p, yaw), l) in poses.iter().zip([&AMBER, &CYAN]) {
            leds.extend(l.iter().map(|b| p + level(*yaw) * Vector3::from(*b)));
        }
        common::daemon::send_lights_lockstep(&mut sock, &cams, &leds, k, t, &mut rng).await;
        truth.push((t, poses));
        drain(&ap_a, &mut got_a);
        drain(&ap_b, &mut got_b);
    }
    let end = Instant::now() + Duration::from_millis(500);
    while Instant::now() < end {
        drain(&ap_a, &mut got_a);
        drain(&ap_b, &mut got_b);
    }
    d.stop().await;
    for (mine, got) in [got_a, got_b].iter().enumerate() {
        let (mut worst, mut worst_yaw) = (0.0f64, 0.0f64);
        for v in got {
            let (_, poses) = truth.iter().find(|(t, _)| *t == v.usec).unwrap();
            let ned = |p: &Vector3<f64>| Vector3::new(p.x, -p.y, -p.z);
            let sent = Vector3::new(f64::from(v.x), f64::from(v.y), f64::from(v.z));
            let err = (sent - ned(&poses[mine].0)).norm();
            let other = (sent - ned(&poses[1 - mine].0)).norm();
            // NED yaw is the room heading's negative; level.
            let dyaw = fisheye_mocap::geometry::math::wrap_angle(f64::from(v.yaw) + poses[mine].1);
            assert!(
                err < 5e-3 && dyaw.abs() < 0.5f64.to_radians(),
                "vehicle {mine} at {}: {err} m off its own centre ({other} m from the other's), yaw {dyaw} rad off",
                v.usec
            );
            assert!(f64::from(v.roll).abs() < 0.01 && f64::from(v.pitch).abs() < 0.01);
            worst = worst.max(err);
            worst_yaw = worst_yaw.max(dyaw.abs());
        }
        eprintln!(
            "vehicle {mine}: {} estimates, worst {:.2} mm, {:.3} deg",
            got.len(),
            worst * 1e3,
            worst_yaw.to_degrees()
        );
        assert!(got.len() >= 80, "vehicle {mine}: {} estimates", got.len());
    }
}

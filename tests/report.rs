//! The report from outside: a hand-made run through `fisheye-mocap report`, a telemetry log,
//! and (opt-in, needs Chromium) loading the HTML in a headless browser.

use std::path::Path;
use std::process::Command;

use fisheye_mocap::report::inputs;
use mavlink::dialects::common::{MavMessage, SIM_STATE_DATA, VISION_POSITION_ESTIMATE_DATA};
use mavlink::MavHeader;

fn bin() -> Command {
    Command::new(env!("CARGO_BIN_EXE_fisheye-mocap"))
}

/// Truth on a circle; estimates 1 mm high with 1 mm sigmas.
fn write_run(dir: &Path) {
    let mut truth = String::from("t_s,x_m,y_m,z_m\n");
    let mut est = String::from("t_s,method,x_m,y_m,z_m,sigma_x_m,sigma_y_m,sigma_z_m,cameras\n");
    for k in 0..=300 {
        let t = k as f64 / 30.0;
        let (x, y) = (0.5 * (0.3 * t).cos(), 0.5 * (0.3 * t).sin());
        truth.push_str(&format!("{t:.6},{x:.6},{y:.6},1.0\n"));
        if k < 300 {
            let te = t + 1.0 / 60.0;
            let (xe, ye) = (0.5 * (0.3 * te).cos(), 0.5 * (0.3 * te).sin());
            est.push_str(&format!(
                "{te:.6},ours,{xe:.6},{ye:.6},1.001,0.001,0.001,0.001,2\n"
            ));
        }
    }
    std::fs::write(dir.join("truth.csv"), truth).unwrap();
    std::fs::write(dir.join("estimates.csv"), est).unwrap();
}

#[test]
fn report_command_writes_html_json_and_markdown_with_every_table_cell() {
    let dir = tempfile::tempdir().unwrap();
    write_run(dir.path());
    let out = dir.path().join("report");
    let o = bin()
        .args(["report", "--truth"])
        .arg(dir.path().join("truth.csv"))
        .arg("--estimates")
        .arg(dir.path().join("estimates.csv"))
        .args(["--window", "5", "--out"])
        .arg(&out)
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let json: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("summary.json")).unwrap()).unwrap();
    let m = &json["methods"][0];
    assert_eq!(m["name"], "ours");
    for table in ["flight", "window"] {
        for axis in ["x", "y", "z", "total"] {
            for cell in ["mean", "rms", "var", "std"] {
                assert!(
                    m[table][axis][cell].is_number(),
                    "{table}.{axis}.{cell} missing"
                );
            }
        }
    }
    // The estimates are 1 mm high (the truth is interpolated at their times).
    assert!((m["flight"]["z"]["mean"].as_f64().unwrap() - 0.001).abs() < 1e-6);
    assert!(m["flight"]["x"]["rms"].as_f64().unwrap() < 1e-5);
    assert_eq!(m["window"]["n"], 150);
    for p in ["p50", "p95", "p99", "max"] {
        assert!(m["percentiles"][p].is_number());
    }
    // Errors of exactly one sigma (along z): NEES 1.
    assert!((m["consistency"]["mean_nees"].as_f64().unwrap() - 1.0).abs() < 0.02);
    assert_eq!(m["by_cameras"][0]["label"], "2");
    assert!(json["seed_published"]["pose_from_p3p_total_rms_m"].is_number());
    let html = std::fs::read_to_string(out.join("index.html")).unwrap();
    assert!(html.matches("<svg").count() >= 4, "figures missing");
    assert!(!html.contains("figure failed"));
    assert!(
        !html.contains("http://") || html.contains("xmlns"),
        "no network resources"
    );
    let md = std::fs::read_to_string(out.join("summary.md")).unwrap();
    assert!(md.contains("| ours | 300 |"), "{md}");
}

#[test]
fn several_estimate_files_are_compared_with_their_latency_and_resets() {
    let dir = tempfile::tempdir().unwrap();
    write_run(dir.path());
    // A second file: 3 mm east, a logged latency of 2 ms + k us and a reset at t = 5 s.
    let mut other = String::from("t_s,x_m,y_m,z_m,latency_us,reset_counter\n");
    for k in 0..300 {
        let t = k as f64 / 30.0 + 1.0 / 60.0;
        let (x, y) = (0.5 * (0.3 * t).cos(), 0.5 * (0.3 * t).sin());
        let reset = u32::from(k >= 150);
        other.push_str(&format!(
            "{t:.6},{x:.6},{:.6},1.0,{},{reset}\n",
            y + 0.003,
            2000 + k
        ));
    }
    let second = dir.path().join("second.csv");
    std::fs::write(&second, other).unwrap();
    let out = dir.path().join("report");
    let o = bin()
        .args(["report", "--truth"])
        .arg(dir.path().join("truth.csv"))
        .arg("--estimates")
        .arg(dir.path().join("estimates.csv"))
        .arg("--estimates")
        .arg(&second)
        .arg("--out")
        .arg(&out)
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let json: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("summary.json")).unwrap()).unwrap();
    let m = json["methods"].as_array().unwrap();
    assert_eq!(m.len(), 2);
    assert_eq!(m[0]["name"], "ours");
    assert!(m[0]["latency"].is_null() && m[0]["resets"].is_null());
    assert_eq!(m[1]["name"], "second");
    assert!((m[1]["flight"]["y"]["mean"].as_f64().unwrap() - 0.003).abs() < 1e-5);
    // Latencies 2000..2299 us: nearest-rank median is the 150th, 2.149 ms.
    assert!((m[1]["latency"]["p50_ms"].as_f64().unwrap() - 2.149).abs() < 1e-9);
    assert!((m[1]["latency"]["max_ms"].as_f64().unwrap() - 2.299).abs() < 1e-9);
    assert_eq!(m[1]["resets"]["count"], 1);
    let at = m[1]["resets"]["times_s"][0].as_f64().unwrap();
    assert!((at - (150.0 / 30.0 + 1.0 / 60.0)).abs() < 1e-6, "{at}");
    let html = std::fs::read_to_string(out.join("index.html")).unwrap();
    assert!(html.contains("Latency and reset events"));
    assert!(html.contains("latency, frame arrival to estimate out"));
}

#[test]
fn a_log_with_only_ardupilots_simstate_is_refused_with_the_reason() {
    // SIMSTATE (id 164, ardupilotmega) is not in the common dialect: write its frame by hand.
    // Payload: 9 floats, then lat and lng as int32 degE7 (44 bytes).
    let mut payload = vec![0u8; 36];
    payload.extend_from_slice(&480_000_000i32.to_le_bytes());
    payload.extend_from_slice(&110_000_000i32.to_le_bytes());
    let mut frame = vec![0xFD, payload.len() as u8, 0, 0, 0, 1, 1, 164, 0, 0];
    frame.extend_from_slice(&payload);
    frame.extend_from_slice(&[0, 0]); // the checksum is not checked before the id is seen
    let mut bytes = Vec::new();
    for k in 0..5u64 {
        bytes.extend_from_slice(&(1_700_000_000_000_000 + k * 20_000).to_be_bytes());
        bytes.extend_from_slice(&frame);
    }
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("ardupilot.tlog");
    std::fs::write(&path, &bytes).unwrap();
    let err = inputs::read_tlog(&path, 0.0, None).unwrap_err().to_string();
    assert!(
        err.contains("ardupilot.tlog")
            && err.contains("5 of ArduPilot's SIMSTATE")
            && err.contains("no altitude"),
        "{err}"
    );
}

#[test]
fn telemetry_logs_give_truth_and_estimates() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("flight.tlog");
    let mut bytes = Vec::new();
    let h = MavHeader {
        system_id: 1,
        component_id: 1,
        sequence: 0,
    };
    let (lat0, lon0) = (48.0, 11.0);
    // The autopilot's EKF origin 1 m south of where the vehicle starts (our estimates are
    // relative to it), at altitude 0 as the daemon sends it; the simulator's altitude is
    // above its own sea level (584 m, ArduPilot's default home).
    let origin_lat = lat0 - (1.0 / 6_378_137.0_f64).to_degrees();
    let gpo = MavMessage::GPS_GLOBAL_ORIGIN(mavlink::dialects::common::GPS_GLOBAL_ORIGIN_DATA {
        latitude: (origin_lat * 1e7).round() as i32,
        longitude: (lon0 * 1e7) as i32,
        altitude: 0,
        ..Default::default()
    });
    bytes.extend_from_slice(&1_699_999_999_000_000u64.to_be_bytes());
    mavlink::write_v2_msg(&mut bytes, h, &gpo).unwrap();
    for k in 0..50u64 {
        let t = 1_700_000_000_000_000 + k * 20_000;
        // The vehicle moves north at 1 m/s and climbs at 0.5 m/s; our estimate says the same,
        // 2 mm east.
        let north = k as f64 * 0.02;
        let up = k as f64 * 0.01;
        let lat = lat0 + (north / 6_378_137.0).to_degrees();
        let sim = MavMessage::SIM_STATE(SIM_STATE_DATA {
            lat: 0.0,
            lon: 0.0,
            alt: (584.0 + up) as f32,
            lat_int: (lat * 1e7).round() as i32,
            lon_int: (lon0 * 1e7) as i32,
            ..SIM_STATE_DATA::default()
        });
        bytes.extend_from_slice(&t.to_be_bytes());
        mavlink::write_v2_msg(&mut bytes, h, &sim).unwrap();
        let vpe = MavMessage::VISION_POSITION_ESTIMATE(VISION_POSITION_ESTIMATE_DATA {
            usec: k,
            x: (north + 1.0) as f32,
            y: 0.002,
            z: -up as f32,
            ..VISION_POSITION_ESTIMATE_DATA::default()
        });
        bytes.extend_from_slice(&(t + 1).to_be_bytes());
        mavlink::write_v2_msg(
            &mut bytes,
            MavHeader {
                system_id: 1,
                component_id: 197,
                sequence: 0,
            },
            &vpe,
        )
        .unwrap();
    }
    std::fs::write(&path, &bytes).unwrap();
    let analysed = |origin: Option<(f64, f64)>| {
        let log = inputs::read_tlog(&path, 0.0, origin).unwrap();
        assert_eq!((log.truth.len(), log.estimates.len()), (50, 50));
        let input = fisheye_mocap::report::ReportInput {
            truth: log.truth,
            estimates: log.estimates,
            ..Default::default()
        };
        (fisheye_mocap::report::analyse(&input), log.reference)
    };
    // The log's own GPS_GLOBAL_ORIGIN, and the config's origin (altitude 0 there): the same.
    for (origin, whence) in [
        (None, "GPS_GLOBAL_ORIGIN"),
        (Some((origin_lat, lon0)), "the config's"),
    ] {
        let (s, reference) = analysed(origin);
        assert!(reference.contains(whence), "{reference}");
        let m = &s.methods[0];
        // Room y is west: 2 mm east is -2 mm in y. The latency of 1 us moves it 1 um north.
        assert!(
            (m.flight.y.mean + 0.002).abs() < 2e-5,
            "{}",
            m.flight.y.mean
        );
        // SIM_STATE carries degE7: 1.1 cm steps in latitude, 3.2 mm RMS of rounding.
        assert!(m.flight.x.rms < 4e-3, "{}", m.flight.x.rms);
        // Down from the vehicle's start, not from the origin's altitude 0 (584 m before).
        assert!(m.flight.z.rms < 1e-4, "{}", m.flight.z.rms);
    }
    // And through the command line.
    let out = dir.path().join("rep");
    let o = bin()
        .arg("report")
        .arg("--tlog")
        .arg(&path)
        .arg("--out")
        .arg(&out)
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    assert!(out.join("index.html").exists());
}

#[test]
#[ignore = "needs Chromium: apt-get install chromium && cargo test --test report -- --ignored"]
fn html_loads_in_headless_chromium_without_errors() {
    let dir = tempfile::tempdir().unwrap();
    write_run(dir.path());
    let out = dir.path().join("report");
    let o = bin()
        .args(["report", "--truth"])
        .arg(dir.path().join("truth.csv"))
        .arg("--estimates")
        .arg(dir.path().join("estimates.csv"))
        .arg("--out")
        .arg(&out)
        .output()
        .unwrap();
    assert!(o.status.success());
    let chromium = std::env::var("FISHEYE_MOCAP_CHROMIUM").unwrap_or_else(|_| "chromium".into());
    let profile = dir.path().join("profile");
    let r = Command::new(&chromium)
        .args([
            "--headless",
            "--no-sandbox",
            "--disable-gpu",
            "--disable-quic",
            "--no-first-run",
            "--disable-background-networking",
            "--disable-component-update",
            "--disable-sync",
            "--enable-logging=stderr",
            "--v=0",
        ])
        .arg(format!("--user-data-dir={}", profile.display()))
        .arg("--dump-dom")
        .arg(format!("file://{}", out.join("index.html").display()))
        .output()
        .unwrap_or_else(|e| panic!("cannot run {chromium}: {e}"));
    assert!(
        r.status.success(),
        "chromium failed: {}",
        String::from_utf8_lossy(&r.stderr)
    );
    let dom = String::from_utf8_lossy(&r.stdout);
    assert!(
        dom.contains("<svg") && dom.contains("Beyond the seed"),
        "page did not render"
    );
    let log = String::from_utf8_lossy(&r.stderr);
    assert!(!log.contains("CONSOLE"), "console messages: {log}");
    assert!(!log.contains("net::ERR_"), "failed loads: {log}");
}

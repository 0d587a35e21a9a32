//! The `fisheye-mocap detect` and `learn-static` commands, run as a user would.

mod common;

use std::path::Path;
use std::process::Command;

use common::spots::{render, Spot};
use fisheye_mocap::detect::Frame;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;

fn write_png(path: &Path, f: &Frame) {
    fisheye_mocap::source::save_frame(path, f).unwrap();
}

fn bin() -> Command {
    Command::new(env!("CARGO_BIN_EXE_fisheye-mocap"))
}

fn scene(dir: &Path) -> (std::path::PathBuf, Vec<Spot>) {
    let mut rng = ChaCha8Rng::seed_from_u64(5);
    let spots = vec![
        Spot {
            u: 100.25,
            v: 200.75,
            sigma: 1.2,
            peak: 180.0,
        },
        Spot {
            u: 600.6,
            v: 80.1,
            sigma: 1.4,
            peak: 400.0,
        },
    ];
    let mut f = Frame::new();
    render(&mut f, 800, 600, &spots, 10.0, 2.0, &mut rng);
    let path = dir.join("lights.png");
    write_png(&path, &f);
    (path, spots)
}

#[test]
fn detect_prints_every_blob_as_json() {
    let dir = tempfile::tempdir().unwrap();
    let (path, spots) = scene(dir.path());
    let out = bin()
        .arg("detect")
        .arg(&path)
        .arg("--json")
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let v: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    assert_eq!(v["width"], 800);
    let blobs = v["blobs"].as_array().unwrap();
    assert_eq!(blobs.len(), 2);
    for s in &spots {
        let hit = blobs.iter().any(|b| {
            let u = b["centroid"]["u"].as_f64().unwrap();
            let v = b["centroid"]["v"].as_f64().unwrap();
            (u - s.u).hypot(v - s.v) < 0.1
        });
        assert!(hit, "no blob at {s:?}: {blobs:?}");
    }
    assert!(blobs.iter().any(|b| b["saturated"].as_u64().unwrap() > 0));
}

#[test]
fn detect_text_output_with_threshold_and_roi() {
    let dir = tempfile::tempdir().unwrap();
    let (path, _) = scene(dir.path());
    let out = bin()
        .args(["detect", "--threshold", "60", "--roi", "0,100,400,300"])
        .arg(&path)
        .output()
        .unwrap();
    assert!(out.status.success());
    let text = String::from_utf8(out.stdout).unwrap();
    assert!(text.contains("threshold 60, 1 blobs"), "{text}");
    assert!(text.contains("centroid 100.2"), "{text}");
    let bad = bin()
        .args(["detect", "--roi", "1,2,3"])
        .arg(&path)
        .output()
        .unwrap();
    assert_eq!(bad.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&bad.stderr).contains("x,y,w,h"));
}

#[test]
fn truncated_image_is_reported_by_name_and_the_others_still_processed() {
    let dir = tempfile::tempdir().unwrap();
    let (good, _) = scene(dir.path());
    let bytes = std::fs::read(&good).unwrap();
    let bad = dir.path().join("truncated.png");
    std::fs::write(&bad, &bytes[..bytes.len() / 3]).unwrap();
    let out = bin().arg("detect").arg(&bad).arg(&good).output().unwrap();
    assert_eq!(out.status.code(), Some(1));
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("truncated.png"), "{err}");
    assert_eq!(err.lines().count(), 1, "one line per bad file: {err}");
    assert!(String::from_utf8_lossy(&out.stdout).contains("lights.png: 800x600"));
}

#[test]
fn learn_static_writes_toml_static_lights() {
    let dir = tempfile::tempdir().unwrap();
    let (path, spots) = scene(dir.path());
    let out_file = dir.path().join("static.toml");
    let out = bin()
        .arg("learn-static")
        .arg(&path)
        .arg(&path)
        .arg("--out")
        .arg(&out_file)
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let text = std::fs::read_to_string(&out_file).unwrap();
    let v: toml::Value = toml::from_str(&text).unwrap();
    let lights = v["static_lights"].as_array().unwrap();
    assert_eq!(lights.len(), spots.len());
    let u0 = lights
        .iter()
        .map(|l| l["u"].as_float().unwrap())
        .fold(f64::MAX, f64::min);
    assert!((u0 - 100.25).abs() < 0.1);
}

#[test]
fn learn_static_writes_into_the_cameras_config_keeping_comments() {
    let dir = tempfile::tempdir().unwrap();
    let (path, _) = scene(dir.path());
    let cfg = dir.path().join("lab.toml");
    let text = format!(
        "# my lab, keep this comment\n{}",
        common::daemon::config_text("127.0.0.1:5600", "udpout:127.0.0.1:14550", "")
    );
    std::fs::write(&cfg, &text).unwrap();
    let out = bin()
        .arg("learn-static")
        .arg(&path)
        .arg(&path)
        .args(["--config"])
        .arg(&cfg)
        .args(["--camera", "south"])
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let new = std::fs::read_to_string(&cfg).unwrap();
    assert!(new.starts_with("# my lab, keep this comment"));
    let c = fisheye_mocap::config::Config::load(&cfg).unwrap();
    assert_eq!(c.cameras[0].static_lights.len(), 0);
    assert_eq!(c.cameras[1].static_lights.len(), 2);
    let bad = bin()
        .arg("learn-static")
        .arg(&path)
        .args(["--config"])
        .arg(&cfg)
        .args(["--camera", "north"])
        .output()
        .unwrap();
    assert_eq!(bad.status.code(), Some(2));
    let e = String::from_utf8_lossy(&bad.stderr);
    assert!(
        e.contains("no camera named `north`") && e.contains("west, south"),
        "{e}"
    );
}

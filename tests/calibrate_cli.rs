//! `fisheye-mocap calibrate intrinsics` on rendered chessboards with a known lens, the file it
//! writes read back through a daemon config's `lens_file`, and bad input.

use std::path::{Path, PathBuf};
use std::process::Command;

use fisheye_mocap::calib::file::CalibrationFile;
use fisheye_mocap::camera::LensModel;

fn boards() -> Vec<PathBuf> {
    let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/fixtures/boards-800");
    let mut v: Vec<PathBuf> = std::fs::read_dir(dir)
        .unwrap()
        .map(|e| e.unwrap().path())
        .filter(|p| p.extension().is_some_and(|e| e == "png"))
        .collect();
    v.sort();
    v
}

fn bin() -> Command {
    Command::new(env!("CARGO_BIN_EXE_fisheye-mocap"))
}

#[test]
fn calibrates_the_known_lens_and_the_daemon_reads_the_file() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("cam1.toml");
    let o = bin()
        .args(["calibrate", "intrinsics"])
        .args(boards())
        .args(["--board", "9x6", "--square", "0.06", "--out"])
        .arg(&out)
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let cal = CalibrationFile::read(&out).unwrap();
    assert_eq!((cal.width, cal.height), (800, 800));
    assert!(cal.rms_px.unwrap() < 0.15, "rms {:?}", cal.rms_px);
    let i = cal.lens.intrinsics();
    assert!((i.fx / 247.667 - 1.0).abs() < 2e-3, "fx {}", i.fx);
    assert!(
        (i.cx - 399.600).abs() < 0.5 && (i.cy - 399.867).abs() < 0.5,
        "{i:?}"
    );
    assert_eq!(cal.images.len(), 6);
    assert!(cal.parameters.iter().all(|p| p.std > 0.0));
    assert!(out.with_extension("coverage.svg").exists());
    assert!(out.with_extension("residuals.svg").exists());
    // A daemon config can name the file.
    let text = std::fs::read_to_string(concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/config/paper-lab.toml"
    ))
    .unwrap();
    let text = text.replacen(
        r#"lens_resolution = [2400, 2400]
lens = { model = "kannala_brandt", fx = 743.0, fy = 742.6, cx = 1199.8, cy = 1200.6, k = [0.012, -0.003, 0.0006, -0.00005] }"#,
        r#"lens_file = "cam1.toml""#,
        1,
    );
    assert!(text.contains("lens_file"));
    let cfg_path = dir.path().join("lab.toml");
    std::fs::write(&cfg_path, &text).unwrap();
    let cfg = fisheye_mocap::config::Config::load(&cfg_path).unwrap();
    let cams = cfg.cameras().unwrap();
    assert!((cams[0].lens.intrinsics().fx - i.fx).abs() < 1e-9);
    // Both lens and lens_file is an error naming the field.
    let both = text.replacen(r#"lens_file = "cam1.toml""#, "lens_file = \"cam1.toml\"\nlens = { model = \"kannala_brandt\", fx = 1.0, fy = 1.0, cx = 0.0, cy = 0.0, k = [0.0, 0.0, 0.0, 0.0] }", 1);
    std::fs::write(&cfg_path, both).unwrap();
    let e = fisheye_mocap::config::Config::load(&cfg_path)
        .unwrap_err()
        .to_string();
    assert!(e.contains("cameras[0].lens_file"), "{e}");
}

#[test]
fn wrong_board_size_and_unreadable_images_are_refused_clearly() {
    let dir = tempfile::tempdir().unwrap();
    let junk = dir.path().join("junk.png");
    std::fs::write(&junk, b"not a png").unwrap();
    let o = bin()
        .args(["calibrate", "intrinsics"])
        .args(boards())
        .arg(&junk)
        .args(["--board", "5x4", "--square", "0.06", "--out"])
        .arg(dir.path().join("x.toml"))
        .output()
        .unwrap();
    assert_eq!(o.status.code(), Some(2));
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(err.contains("junk.png"), "{err}");
    assert!(err.contains("wrong --board"), "{err}");
    assert!(err.contains("too few usable views"), "{err}");
    let o = bin()
        .args([
            "calibrate",
            "intrinsics",
            "a.png",
            "--board",
            "9",
            "--square",
            "0.06",
            "--out",
            "x.toml",
        ])
        .output()
        .unwrap();
    assert_eq!(o.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&o.stderr).contains("COLSxROWS"));
}

#[test]
fn extrinsics_from_pattern_images_land_near_the_true_pose() {
    let dir = tempfile::tempdir().unwrap();
    let intr = dir.path().join("cam1.toml");
    let o = bin()
        .args(["calibrate", "intrinsics"])
        .args(boards())
        .args(["--board", "9x6", "--square", "0.06", "--out"])
        .arg(&intr)
        .output()
        .unwrap();
    assert!(o.status.success());
    let fixture = Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/fixtures/pattern-800");
    let mut images: Vec<PathBuf> = std::fs::read_dir(&fixture)
        .unwrap()
        .map(|e| e.unwrap().path())
        .filter(|p| p.extension().is_some_and(|e| e == "png"))
        .collect();
    images.sort();
    let pose = dir.path().join("pose.toml");
    let o = bin()
        .args(["calibrate", "extrinsics"])
        .args(&images)
        .arg("--intrinsics")
        .arg(&intr)
        .arg("--pattern")
        .arg(fixture.join("pattern.toml"))
        .arg("--position=-3.146839,0.449737,1.0")
        .arg("--out")
        .arg(&pose)
        .output()
        .unwrap();
    let stdout = String::from_utf8_lossy(&o.stdout);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    assert!(
        stdout.contains("seed: P3P on triplets")
            && stdout.contains("Kabsch")
            && stdout.contains("ours"),
        "{stdout}"
    );
    // The pose line goes into a camera config as it is.
    #[derive(serde::Deserialize)]
    struct P {
        pose: fisheye_mocap::config::PoseConfig,
    }
    let p: P = toml::from_str(&std::fs::read_to_string(&pose).unwrap()).unwrap();
    let c = nalgebra::Vector3::from(p.pose.centre_m);
    let err = (c - nalgebra::Vector3::new(-3.146839, 0.449737, 1.0)).norm();
    assert!(err < 5e-3, "camera centre {err} m off");
    // A pattern file with four lights is refused, naming the file and the field.
    let bad = dir.path().join("four.toml");
    std::fs::write(
        &bad,
        "lights_m = [[0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 1, 0]]\n",
    )
    .unwrap();
    let o = bin()
        .args(["calibrate", "extrinsics"])
        .args(&images)
        .arg("--intrinsics")
        .arg(&intr)
        .arg("--pattern")
        .arg(&bad)
        .output()
        .unwrap();
    assert_eq!(o.status.code(), Some(2));
    let e = String::from_utf8_lossy(&o.stderr);
    assert!(
        e.contains("four.toml") && e.contains("lights_m") && e.contains("found 4"),
        "{e}"
    );
}

#[test]
fn refine_finds_the_pattern_in_a_recording_and_says_when_the_flight_is_too_short() {
    // The checked-in replay dataset: 6 instants of the paper scenario, pattern lit.
    let data = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/fixtures/replay-paper");
    let tmp = tempfile::tempdir().unwrap();
    let pattern = tmp.path().join("pattern.toml");
    std::fs::write(
        &pattern,
        "lights_m = [[0.05, -0.3, 0], [0.4, -0.3, 0], [0.3, 0.35, 0], [-0.25, 0.3, 0], [-0.4, -0.3, 0]]\n",
    )
    .unwrap();
    let run = |pattern: &std::path::Path| {
        Command::new(env!("CARGO_BIN_EXE_fisheye-mocap"))
            .args(["calibrate", "refine", "--config"])
            .arg(data.join("daemon.toml"))
            .arg("--data")
            .arg(&data)
            .arg("--pattern")
            .arg(pattern)
            .output()
            .unwrap()
    };
    let o = run(&pattern);
    assert!(!o.status.success());
    let err = String::from_utf8_lossy(&o.stderr);
    // The pattern was found in both cameras; only the flight is too short.
    assert!(
        err.contains("replay-paper") && err.contains("only 6 sightings"),
        "{err}"
    );
    // A pattern of another shape is not found, and the camera is named.
    std::fs::write(
        &pattern,
        "lights_m = [[0.0, -0.3, 0], [0.4, -0.3, 0], [0.3, 0.45, 0], [-0.35, 0.3, 0], [-0.4, -0.3, 0]]\n",
    )
    .unwrap();
    let o = run(&pattern);
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(
        err.contains("camera cam1: the pattern is not in its frames")
            && err.contains("fit the pattern"),
        "{err}"
    );
    // And a pattern file of 4 lights is refused by name.
    std::fs::write(
        &pattern,
        "lights_m = [[0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 1, 0]]\n",
    )
    .unwrap();
    let err = String::from_utf8_lossy(&run(&pattern).stderr).into_owned();
    assert!(
        err.contains("pattern.toml") && err.contains("lights_m: the pattern has 5 lights, found 4"),
        "{err}"
    );
}

/// Writes `n` PNG frames of a horizontal light ramp on a sensor of `gain` e-/DN (Poisson
/// photons, 1 DN read noise, black level 6 DN) and returns their paths.
fn ramp_pngs(dir: &Path, n: usize, gain: f64) -> Vec<PathBuf> {
    use rand::SeedableRng;
    use rand_distr::{Distribution, Normal, Poisson};
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(3);
    let read = Normal::new(0.0, 1.0).unwrap();
    let (w, h) = (256u32, 48u32);
    (0..n)
        .map(|i| {
            let img = image::GrayImage::from_fn(w, h, |x, _| {
                let e = Poisson::new(gain * 200.0 * f64::from(x) / f64::from(w) + 1.0)
                    .unwrap()
                    .sample(&mut rng);
                let dn = 6.0 + e / gain + read.sample(&mut rng);
                image::Luma([dn.round().clamp(0.0, 255.0) as u8])
            });
            let p = dir.join(format!("noise{i:02}.png"));
            img.save(&p).unwrap();
            p
        })
        .collect()
}

#[test]
fn calibrate_noise_gives_the_sensor_gain_and_refuses_what_cannot_give_one() {
    let dir = tempfile::tempdir().unwrap();
    let frames = ramp_pngs(dir.path(), 16, 3.0);
    let o = bin()
        .args(["calibrate", "noise"])
        .args(&frames)
        .output()
        .unwrap();
    let out = String::from_utf8_lossy(&o.stdout);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let gain: f64 = out
        .split_whitespace()
        .nth(1)
        .and_then(|g| g.parse().ok())
        .unwrap_or_else(|| panic!("no gain in {out}"));
    assert!((gain - 3.0).abs() < 0.15, "{out}");
    assert!(out.contains("gain_e_per_dn = "), "{out}");
    // Too few frames: refused, saying why.
    let o = bin()
        .args(["calibrate", "noise"])
        .args(&frames[..3])
        .output()
        .unwrap();
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(!o.status.success());
    assert!(err.contains("at least 8 frames"), "{err}");
}

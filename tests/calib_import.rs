//! Calibrations from other tools: files written by OpenCV's own FileStorage (and Kalibr's
//! camchain layout) imported, then checked pixel by pixel against OpenCV's projections
//! (`scripts/gen_import_fixtures.py` made the fixtures).

use std::path::{Path, PathBuf};
use std::process::Command;

use fisheye_mocap::calib::file::CalibrationFile;
use fisheye_mocap::calib::import::{import, Format};
use fisheye_mocap::camera::{Lens, LensModel};
use fisheye_mocap::geometry::CamPoint;
use nalgebra::Vector3;

fn dir() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/fixtures/import")
}

fn projections(file: &str) -> Vec<(Vector3<f64>, f64, f64)> {
    std::fs::read_to_string(dir().join("projections.csv"))
        .unwrap()
        .lines()
        .filter(|l| l.starts_with(&format!("{file},")))
        .map(|l| {
            let f: Vec<f64> = l.split(',').skip(1).map(|v| v.parse().unwrap()).collect();
            (Vector3::new(f[0], f[1], f[2]), f[3], f[4])
        })
        .collect()
}

fn worst_px(lens: &Lens, file: &str) -> f64 {
    let rows = projections(file);
    assert!(rows.len() >= 40, "{file}: {} rows", rows.len());
    rows.iter()
        .map(|(p, u, v)| {
            let px = lens.project(&CamPoint(*p)).expect("projectable");
            (px.u - u).hypot(px.v - v)
        })
        .fold(0.0, f64::max)
}

#[test]
fn opencv_files_project_as_opencv_does() {
    let f = import(&dir().join("opencv_fisheye.yaml"), None, None).unwrap();
    assert_eq!((f.width, f.height), (1280, 800));
    assert!(matches!(f.lens, Lens::KannalaBrandt(_)));
    assert_eq!(f.rms_px, Some(0.0731));
    let e = worst_px(&f.lens, "opencv_fisheye");
    assert!(e < 1e-6, "fisheye: {e} px from cv2.fisheye.projectPoints");
    let f = import(
        &dir().join("opencv_pinhole.yaml"),
        Some(Format::OpenCv),
        None,
    )
    .unwrap();
    assert!(matches!(f.lens, Lens::RadTan(_)));
    let e = worst_px(&f.lens, "opencv_pinhole");
    assert!(e < 1e-6, "pinhole: {e} px from cv2.projectPoints");
}

#[test]
fn kalibr_cameras_project_as_their_models_do() {
    let path = dir().join("kalibr_camchain.yaml");
    let cam0 = import(&path, None, Some("cam0")).unwrap();
    assert!(matches!(cam0.lens, Lens::KannalaBrandt(_)));
    let e = worst_px(&cam0.lens, "kalibr_cam0");
    assert!(
        e < 1e-6,
        "cam0 equidistant: {e} px from cv2.fisheye.projectPoints"
    );
    let cam1 = import(&path, Some(Format::Kalibr), Some("cam1")).unwrap();
    assert!(matches!(cam1.lens, Lens::DoubleSphere(_)));
    let e = worst_px(&cam1.lens, "kalibr_cam1");
    assert!(e < 1e-6, "cam1 ds: {e} px from the paper's projection");
}

#[test]
fn the_import_command_writes_a_lens_file_a_config_reads() {
    let tmp = tempfile::tempdir().unwrap();
    let out = tmp.path().join("cam1.toml");
    let o = Command::new(env!("CARGO_BIN_EXE_fisheye-mocap"))
        .args(["calibrate", "import"])
        .arg(dir().join("kalibr_camchain.yaml"))
        .args(["--camera", "cam1", "--out"])
        .arg(&out)
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let stdout = String::from_utf8_lossy(&o.stdout);
    assert!(stdout.contains("double_sphere at 1280 x 800"), "{stdout}");
    let back = CalibrationFile::read(&out).unwrap();
    assert!(back.source.contains("Kalibr") && back.source.contains("cam1"));
    assert_eq!(back.rms_px, None);
    let e = worst_px(&back.lens, "kalibr_cam1");
    assert!(e < 1e-6, "after the round trip through TOML: {e} px");

    // Without --camera, a two-camera chain is refused with the names.
    let o = Command::new(env!("CARGO_BIN_EXE_fisheye-mocap"))
        .args(["calibrate", "import"])
        .arg(dir().join("kalibr_camchain.yaml"))
        .arg("--out")
        .arg(tmp.path().join("x.toml"))
        .output()
        .unwrap();
    assert!(!o.status.success());
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(
        err.contains("kalibr_camchain.yaml") && err.contains("cam0, cam1"),
        "{err}"
    );
}

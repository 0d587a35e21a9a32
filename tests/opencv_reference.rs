//! Agreement with OpenCV on fixtures produced by `scripts/gen_opencv_fixtures.py`
//! (`cv2.fisheye.projectPoints`, `cv2.projectPoints`, `cv2.solveP3P`).

use fisheye_mocap::calib::p3p;
use fisheye_mocap::camera::{Camera, Intrinsics, KannalaBrandt, RadTan};
use fisheye_mocap::geometry::{CamDir, CameraPose, RoomPoint};
use nalgebra::{Rotation3, Vector3};
use serde_json::Value;

fn load(name: &str) -> Value {
    let path = format!(
        "{}/tests/fixtures/opencv/{name}.json",
        env!("CARGO_MANIFEST_DIR")
    );
    let text = std::fs::read_to_string(&path).unwrap_or_else(|e| panic!("{path}: {e}"));
    serde_json::from_str(&text).unwrap()
}

fn f(v: &Value) -> f64 {
    v.as_f64().unwrap()
}

fn v3(v: &Value) -> Vector3<f64> {
    Vector3::new(f(&v[0]), f(&v[1]), f(&v[2]))
}

fn intrinsics(c: &Value) -> Intrinsics {
    Intrinsics {
        fx: f(&c["fx"]),
        fy: f(&c["fy"]),
        cx: f(&c["cx"]),
        cy: f(&c["cy"]),
    }
}

fn pose(c: &Value) -> CameraPose {
    CameraPose::from_world_to_cam(Rotation3::new(v3(&c["rvec"])), v3(&c["tvec"]))
}

fn check_pixels(cam: &Camera, c: &Value) -> f64 {
    let pts = c["points"].as_array().unwrap();
    let pix = c["pixels"].as_array().unwrap();
    assert_eq!(pts.len(), pix.len());
    let mut worst = 0.0f64;
    for (p, q) in pts.iter().zip(pix) {
        let px = cam.project_room(&RoomPoint(v3(p))).unwrap();
        worst = worst
            .max((px.u - f(&q[0])).abs())
            .max((px.v - f(&q[1])).abs());
    }
    worst
}

#[test]
fn kannala_brandt_matches_cv2_fisheye_project_points() {
    let data = load("fisheye_project");
    let cases = data["cases"].as_array().unwrap();
    assert!(cases.len() >= 6);
    for c in cases {
        let k: Vec<f64> = c["k"].as_array().unwrap().iter().map(f).collect();
        let lens = KannalaBrandt::new(intrinsics(c), [k[0], k[1], k[2], k[3]]).unwrap();
        let cam = Camera::new(lens.into(), 2400, 2400, pose(c)).unwrap();
        let worst = check_pixels(&cam, c);
        assert!(worst < 1e-6, "worst {worst:e} px");
    }
}

#[test]
fn radtan_matches_cv2_project_points() {
    let data = load("pinhole_project");
    for c in data["cases"].as_array().unwrap() {
        let d: Vec<f64> = c["dist"].as_array().unwrap().iter().map(f).collect();
        let lens = RadTan::new(intrinsics(c), [d[0], d[1], d[2], d[3], d[4]]).unwrap();
        let cam = Camera::new(lens.into(), 1920, 1080, pose(c)).unwrap();
        let worst = check_pixels(&cam, c);
        assert!(worst < 1e-6, "worst {worst:e} px");
    }
}

#[test]
fn p3p_finds_every_cv2_solve_p3p_solution_and_the_truth() {
    let data = load("solve_p3p");
    let cases = data["cases"].as_array().unwrap();
    assert!(cases.len() >= 50);
    let mut matched = 0;
    for c in cases {
        let k = &c["K"];
        let (fx, cx, fy, cy) = (f(&k[0][0]), f(&k[0][2]), f(&k[1][1]), f(&k[1][2]));
        let pts: Vec<RoomPoint> = c["points"]
            .as_array()
            .unwrap()
            .iter()
            .map(|p| RoomPoint(v3(p)))
            .collect();
        let bearings: Vec<CamDir> = c["pixels"]
            .as_array()
            .unwrap()
            .iter()
            .map(|q| {
                CamDir::new_normalize(Vector3::new(
                    (f(&q[0]) - cx) / fx,
                    (f(&q[1]) - cy) / fy,
                    1.0,
                ))
                .unwrap()
            })
            .collect();
        let ours = p3p(
            &[bearings[0], bearings[1], bearings[2]],
            &[pts[0], pts[1], pts[2]],
        );
        let truth =
            CameraPose::from_world_to_cam(Rotation3::new(v3(&c["true_rvec"])), v3(&c["true_tvec"]));
        let best_truth = ours
            .iter()
            .map(|s| s.difference(&truth))
            .fold(f64::MAX, |a, (dp, da)| a.min(dp + da));
        assert!(best_truth < 1e-8, "truth missed by {best_truth:e}");
        for s in c["solutions"].as_array().unwrap() {
            let cv = CameraPose::from_world_to_cam(Rotation3::new(v3(&s["rvec"])), v3(&s["tvec"]));
            let best = ours
                .iter()
                .map(|o| o.difference(&cv))
                .fold(f64::MAX, |a, (dp, da)| a.min(dp + da));
            // OpenCV's own solutions carry its numerical error; ours are polished.
            assert!(
                best < 1e-5,
                "OpenCV solution not found by ours (off by {best:e})"
            );
            matched += 1;
        }
    }
    assert!(matched >= 50);
}

//! `calibrate refine` end to end on the paper scenario: a recorded flight, the daemon config
//! with its camera poses deliberately perturbed by 1 degree and 2 cm, and the poses refined
//! from the flight (the pattern lit throughout) compared with the true ones.
//!
//! `FM_REFINE_SECONDS` sets the flight's length (default 20 s, about 6 s of CI time) and
//! `FM_REFINE_CALIBRATED=1` calibrates the intrinsics from rendered boards first, as the main
//! run does; by default the pipeline gets the true lenses, isolating the refinement.

use fisheye_mocap::calib::refine::{refine, RefineParams};
use fisheye_mocap::calib::LightPattern;
use fisheye_mocap::config::Config;
use fisheye_mocap::geometry::rotation::exp_so3;
use fisheye_mocap::geometry::RoomPoint;
use fisheye_mocap::refine_flight as flight;
use fisheye_mocap_sitl::scenario::Scenario;
use nalgebra::{UnitQuaternion, Vector3};

fn paper() -> Scenario {
    Scenario::load(std::path::Path::new(concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/scenarios/paper.toml"
    )))
    .unwrap()
}

#[test]
fn perturbed_poses_come_back_within_0_02_deg_and_3_mm() {
    let sc = paper();
    let seconds: f64 = std::env::var("FM_REFINE_SECONDS")
        .ok()
        .and_then(|s| s.parse().ok())
        .unwrap_or(20.0);
    let lenses = if std::env::var("FM_REFINE_CALIBRATED").is_ok_and(|v| v == "1") {
        fisheye_mocap_sitl::intrinsics::calibrate_all(&sc)
            .unwrap()
            .0
    } else {
        fisheye_mocap_sitl::measure::true_lenses(&sc)
    };
    let dir = tempfile::tempdir().unwrap();
    let setup = fisheye_mocap_sitl::measure::prepare(&sc, &lenses).unwrap();
    fisheye_mocap_sitl::record::record(&sc, dir.path(), Some(seconds), &lenses, &setup).unwrap();
    let mut cfg = Config::load(&dir.path().join("daemon.toml")).unwrap();
    // Perturb: 1 degree about a different axis for each camera, 2 cm along another.
    let axes = [Vector3::new(0.3, -0.8, 0.5), Vector3::new(-0.7, 0.2, 0.68)];
    let shifts = [Vector3::new(0.6, 0.6, -0.5), Vector3::new(-0.2, 0.9, 0.4)];
    for (i, c) in cfg.cameras.iter_mut().enumerate() {
        let pose = c.pose.known_mut().unwrap();
        let q = pose.rotation_wxyz;
        let r = UnitQuaternion::from_quaternion(nalgebra::Quaternion::new(q[0], q[1], q[2], q[3]));
        let turned = UnitQuaternion::from_rotation_matrix(&exp_so3(
            &(axes[i].normalize() * 1f64.to_radians()),
        )) * r;
        pose.rotation_wxyz = [turned.w, turned.i, turned.j, turned.k];
        let m = Vector3::from(pose.centre_m) + shifts[i].normalize() * 0.02;
        pose.centre_m = [m.x, m.y, m.z];
    }
    let lights: [RoomPoint; 5] = sc.pattern_points().try_into().unwrap();
    let pattern = LightPattern::new(lights).unwrap();
    let obs = flight::observe(&cfg, dir.path(), &pattern).unwrap();
    assert_eq!(obs.anchors.len(), 10, "every pattern light of both cameras");
    let r = refine(
        &obs.cameras,
        &obs.anchors,
        &obs.sightings,
        &RefineParams::default(),
    )
    .unwrap();
    eprintln!(
        "{seconds} s: {} instants, {} rays; flight residual {:.4} -> {:.4} mrad, pattern {:.4} -> {:.4} mrad, {} iterations, {} outliers",
        r.points,
        r.rays,
        r.flight_rms_before_rad * 1e3,
        r.flight_rms_after_rad * 1e3,
        r.anchor_rms_before_rad * 1e3,
        r.anchor_rms_after_rad * 1e3,
        r.iterations,
        r.outliers
    );
    for (i, spec) in sc.cameras.iter().enumerate() {
        let (dp, da) = r.poses[i].difference(&spec.pose());
        let c = &r.cameras[i];
        eprintln!(
            "{}: {:.3} mm, {:.5} deg from the truth (moved {:.2} mm, turned {:.4} deg; sigma {:.3} mm, {:.5} deg)",
            spec.name,
            dp * 1e3,
            da.to_degrees(),
            c.moved_m * 1e3,
            c.turned_deg,
            Vector3::from(c.sigma_position_m).norm() * 1e3,
            c.sigma_rotation_deg
        );
        assert!(
            dp < 3e-3,
            "{}: {:.2} mm from the truth",
            spec.name,
            dp * 1e3
        );
        assert!(
            da.to_degrees() < 0.02,
            "{}: {:.4} deg from the truth",
            spec.name,
            da.to_degrees()
        );
    }
    assert!(r.flight_rms_after_rad < 0.2 * r.flight_rms_before_rad);
}

//! A short measured run of the paper-6dof scenario (a quadrotor with four LEDs, yawing and
//! banking): the daemon's pipeline tracks it as a rigid body, position and attitude against
//! the truth, and the 6-DoF covariance is honest. The figures of the whole flight are in
//! BENCHMARKS.md (`fisheye-mocap-sitl run sitl/scenarios/paper-6dof.toml`).

use fisheye_mocap_sitl::measure::{self, body, RunOptions};
use fisheye_mocap_sitl::scenario::Scenario;

#[test]
fn paper_6dof_six_seconds_gives_the_pose_within_the_targets() {
    let path = concat!(env!("CARGO_MANIFEST_DIR"), "/scenarios/paper-6dof.toml");
    let sc = Scenario::load(std::path::Path::new(path)).unwrap();
    let dir = tempfile::tempdir().unwrap();
    let lenses = measure::true_lenses(&sc);
    // Six seconds: most of a full yaw turn and one and a half banked circles.
    let s = body::run(
        &sc,
        &RunOptions {
            duration: Some(6.0),
            out: dir.path().to_owned(),
            progress: false,
        },
        &lenses,
        &measure::prepare(&sc, &lenses).unwrap(),
        "Intrinsics: true (test).",
    )
    .unwrap();
    assert_eq!((s.frames, s.leds), (180, 4));
    let by = |name: &str| s.series.iter().find(|c| c.name == name).unwrap();
    for name in ["pose per frame", "as sent (filtered)"] {
        let e = &by(name).flight;
        assert!(
            by(name).missing <= 2,
            "{name}: {} frames without a pose",
            by(name).missing
        );
        assert!(
            e.position.total.rms < 1e-3,
            "{name}: position RMS {} m",
            e.position.total.rms
        );
        for (axis, m) in [
            ("roll", &e.roll_deg),
            ("pitch", &e.pitch_deg),
            ("yaw", &e.yaw_deg),
        ] {
            assert!(m.rms < 0.1, "{name}: {axis} RMS {} deg", m.rms);
        }
        assert!(
            (3.0..9.0).contains(&e.mean_nees),
            "{name}: mean NEES {}",
            e.mean_nees
        );
    }
    for f in ["poses.csv", "summary.json", "summary.md"] {
        assert!(dir.path().join(f).exists(), "{f}");
    }
}

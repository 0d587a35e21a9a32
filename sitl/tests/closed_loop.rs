//! A short lockstep closed loop, as CI can afford: the built-in autopilot flies three seconds
//! of the paper scenario on the daemon's estimates alone.

use fisheye_mocap_sitl::closed_loop::{self, ClosedLoopOptions};
use fisheye_mocap_sitl::scenario::Scenario;

fn paper() -> Scenario {
    Scenario::load(std::path::Path::new(concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/scenarios/paper.toml"
    )))
    .unwrap()
}

#[test]
fn three_seconds_of_closed_loop_flight_meet_loose_bounds() {
    let dir = tempfile::tempdir().unwrap();
    let s = closed_loop::run(
        &paper(),
        &ClosedLoopOptions {
            heading: Default::default(),
            duration: Some(3.0),
            out: dir.path().to_owned(),
            progress: false,
            faults: Default::default(),
            ui: None,
            vrpn: None,
            distributed: None,
        },
        &fisheye_mocap_sitl::measure::true_lenses(&paper()),
        &fisheye_mocap_sitl::measure::prepare(
            &paper(),
            &fisheye_mocap_sitl::measure::true_lenses(&paper()),
        )
        .unwrap(),
    )
    .unwrap();
    assert_eq!(s.frames, 90);
    // Nearly every frame gave an estimate and the autopilot used it.
    assert!(
        s.estimates_received >= 85,
        "{} estimates",
        s.estimates_received
    );
    assert!(s.estimates_fused >= 80, "{} fused", s.estimates_fused);
    assert_eq!(s.failsafe_s, 0.0);
    assert!(
        s.tracking.total.rms < 0.03,
        "tracking RMS {} m",
        s.tracking.total.rms
    );
    assert!(
        s.autopilot_estimate.total.rms < 0.01,
        "estimate RMS {} m",
        s.autopilot_estimate.total.rms
    );
    // The daemon config that calibration produced is there for a user to read.
    let cfg = std::fs::read_to_string(dir.path().join("daemon.toml")).unwrap();
    fisheye_mocap::config::Config::parse(&cfg, &dir.path().join("daemon.toml")).unwrap();
    assert!(dir.path().join("closed_loop.csv").exists());
}

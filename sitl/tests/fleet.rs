//! Several single-light vehicles in one room (issue 28), open loop on rendered frames: the
//! pads scenario's three vehicles crossing, and the same with two of them on paths five times
//! closer, where two cameras cannot tell the lights apart. The whole flights' figures are in
//! BENCHMARKS.md (`fisheye-mocap-sitl run sitl/scenarios/pads.toml --open-loop-only`). And
//! the same three in closed loop, each on its own built-in autopilot and link.

use fisheye_mocap_sitl::measure::{self, fleet, RunOptions};
use fisheye_mocap_sitl::scenario::{Scenario, TrajectorySpec};

fn pads() -> Scenario {
    let path = format!("{}/scenarios/pads.toml", env!("CARGO_MANIFEST_DIR"));
    Scenario::load(std::path::Path::new(&path)).unwrap()
}

fn fly(sc: &Scenario, seconds: f64) -> fleet::FleetRunSummary {
    let dir = tempfile::tempdir().unwrap();
    let lenses = measure::true_lenses(sc);
    fleet::run(
        sc,
        &RunOptions {
            duration: Some(seconds),
            out: dir.path().to_owned(),
            progress: false,
        },
        &lenses,
        &measure::prepare(sc, &lenses).unwrap(),
        "Intrinsics: true (test).",
    )
    .unwrap()
}

#[test]
fn three_crossing_lights_keep_their_names_and_their_accuracy() {
    // Ten seconds: red and green cross 0.2 m apart at 2 s and 6 s, blue climbs through the
    // crossing; in cam2 the three line up and merge.
    let s = fly(&pads(), 10.0);
    assert_eq!(s.vehicles.len(), 3);
    for v in &s.vehicles {
        assert_eq!(
            v.swaps, 0,
            "{}: {} estimates nearer another light",
            v.name, v.swaps
        );
        assert_eq!(v.identity_losses, 0, "{}: identity lost", v.name);
        let ratio = v.together.total.rms / v.alone.total.rms;
        assert!(
            ratio <= 1.2,
            "{}: {:.3} mm together against {:.3} mm alone",
            v.name,
            v.together.total.rms * 1e3,
            v.alone.total.rms * 1e3
        );
        assert!(
            v.together.total.rms < 1e-3,
            "{}: {} m",
            v.name,
            v.together.total.rms
        );
        assert!(
            v.together.n * 100 >= s.frames * 85,
            "{}: estimates in {} of {} frames",
            v.name,
            v.together.n,
            s.frames
        );
        // Withheld only where another light was a few pixels away in that camera.
        assert!(
            v.withheld_max_separation_px < 10.0,
            "{}: withheld with the nearest other light {} px away",
            v.name,
            v.withheld_max_separation_px
        );
    }
}

#[test]
fn lights_two_cameras_cannot_tell_apart_are_withheld_not_swapped() {
    // Red and green 0.1 m apart, blue between them: in both cameras the three lights merge
    // for a second at each crossing, and nothing can say which light is which afterwards.
    let mut sc = pads();
    let narrow = |t: &TrajectorySpec, y: f64| match t.clone() {
        TrajectorySpec::Shuttle {
            mut from_m,
            mut to_m,
            period_s,
            duration_s,
            yaw_deg,
        } => {
            from_m[1] = y;
            to_m[1] = y;
            TrajectorySpec::Shuttle {
                from_m,
                to_m,
                period_s,
                duration_s,
                yaw_deg,
            }
        }
        other => other,
    };
    sc.trajectory = narrow(&sc.trajectory, 0.05);
    sc.more_vehicles[0].trajectory = narrow(&sc.more_vehicles[0].trajectory, -0.05);
    let s = fly(&sc, 4.0);
    for v in &s.vehicles {
        assert_eq!(
            v.swaps, 0,
            "{}: {} estimates nearer another light",
            v.name, v.swaps
        );
    }
    let lost: u64 = s.vehicles.iter().map(|v| v.identity_losses).sum();
    assert!(lost >= 2, "identities lost {lost} times");
}

#[test]
fn three_vehicles_fly_together_each_on_its_own_autopilot_and_link() {
    // Eight seconds of the pads scenario in closed loop: each vehicle takes off from its pad
    // on the daemon's estimates alone and crosses the others (measured over 40 s: 1053 to 1087
    // of 1170 frames with an estimate, 0.66 to 0.69 mm RMS, no swap; red alone 0.69 mm).
    let sc = pads();
    let dir = tempfile::tempdir().unwrap();
    let lenses = measure::true_lenses(&sc);
    let setup = measure::prepare(&sc, &lenses).unwrap();
    let s = fisheye_mocap_sitl::closed_loop_fleet::run(
        &sc,
        Some(8.0),
        dir.path(),
        false,
        &lenses,
        &setup,
    )
    .unwrap();
    assert_eq!(s.vehicles.len(), 3);
    for v in &s.vehicles {
        assert_eq!(v.identity_swaps, 0, "{}: swapped", v.name);
        assert!(
            v.frames_with_estimate * 100 >= s.judged_frames * 80,
            "{}: an estimate in {} of {} frames",
            v.name,
            v.frames_with_estimate,
            s.judged_frames
        );
        assert!(
            v.daemon_estimate.total.rms < 2e-3,
            "{}: {} m",
            v.name,
            v.daemon_estimate.total.rms
        );
        assert!(
            v.tracking.total.rms < 0.05,
            "{}: tracking {} m",
            v.name,
            v.tracking.total.rms
        );
        assert!(
            v.failsafe_s < 0.5,
            "{}: failsafe {} s",
            v.name,
            v.failsafe_s
        );
        for file in ["vision", "estimates"] {
            assert!(dir.path().join(format!("{file}-{}.csv", v.name)).is_file());
        }
    }
}

//! Several single-light vehicles in one room (issue 28), open loop on rendered frames: the
//! pads scenario's three vehicles crossing, and the same with two of them on paths five times
//! closer, where two cameras cannot tell the lights apart. The whole flights' figures are in
//! BENCHMARKS.md (`fisheye-mocap-sitl run sitl/scenarios/pads.toml --open-loop-only`). And
//! the same three in closed loop, each on its own built-in autopilot and link. Two vehicles
//! with LED constellations (the crossing scenario), open loop passing in line with a camera,
//! and in closed loop.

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
            yaw_rate_deg_s,
        } => {
            from_m[1] = y;
            to_m[1] = y;
            TrajectorySpec::Shuttle {
                from_m,
                to_m,
                period_s,
                duration_s,
                yaw_deg,
                yaw_rate_deg_s,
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

fn crossing() -> Scenario {
    let path = format!("{}/scenarios/crossing.toml", env!("CARGO_MANIFEST_DIR"));
    Scenario::load(std::path::Path::new(&path)).unwrap()
}

#[test]
fn two_constellations_passing_in_line_with_a_camera_keep_their_names_poses_and_accuracy() {
    // The crossing scenario made harder: both at the same height, amber along y = +0.25 and
    // cyan the other way along y = -0.25, so that at 2 s and 6 s they pass 0.5 m apart along
    // cam2's line of sight (its LEDs interleave there) and at 0 s and 8 s they line up along
    // cam1's (amber's LEDs in front of cyan's). Measured over 20 s: 600 of 600 frames each,
    // 1.19x and 1.25x themselves alone, no swap.
    let mut sc = crossing();
    let set = |t: &mut TrajectorySpec, from: [f64; 3], to: [f64; 3]| {
        if let TrajectorySpec::Shuttle { from_m, to_m, .. } = t {
            *from_m = from;
            *to_m = to;
        }
    };
    set(&mut sc.trajectory, [-0.9, 0.25, 0.9], [0.9, 0.25, 1.1]);
    set(
        &mut sc.more_vehicles[0].trajectory,
        [0.9, -0.25, 0.9],
        [-0.9, -0.25, 1.1],
    );
    let s = fly(&sc, 8.0);
    assert_eq!(s.vehicles.len(), 2);
    for v in &s.vehicles {
        eprintln!(
            "{}: {} of {} frames, {:.3} mm together, {:.3} alone, attitude {:?} / {:?}, {} withheld camera frames",
            v.name,
            v.together.n,
            s.frames,
            v.together.total.rms * 1e3,
            v.alone.total.rms * 1e3,
            v.attitude_rms_deg,
            v.alone_attitude_rms_deg,
            v.withheld_camera_frames
        );
        assert_eq!(v.swaps, 0, "{}: swapped", v.name);
        assert!(
            v.together.n * 100 >= s.frames * 98,
            "{}: estimates in {} of {} frames",
            v.name,
            v.together.n,
            s.frames
        );
        let ratio = v.together.total.rms / v.alone.total.rms;
        assert!(ratio <= 1.6, "{}: {ratio:.2}x itself alone", v.name);
        let a = v.attitude_rms_deg.expect("a constellation's attitude");
        assert!(a.iter().all(|d| *d < 0.3), "{}: {a:?} deg", v.name);
        assert!(v.withheld_camera_frames > 0, "{}: never contested", v.name);
    }
}

#[test]
fn two_constellations_fly_the_crossing_each_on_its_own_autopilot() {
    // Six seconds of the crossing scenario in closed loop: amber and cyan pass 0.5 m over each
    // other at 2 s and 6 s, each flying on its own estimates (measured over 40 s: 1170 of
    // 1170 frames each, 0.38 and 0.42 mm RMS, no swap).
    let sc = crossing();
    let dir = tempfile::tempdir().unwrap();
    let lenses = measure::true_lenses(&sc);
    let setup = measure::prepare(&sc, &lenses).unwrap();
    let s = fisheye_mocap_sitl::closed_loop_fleet::run(
        &sc,
        Some(6.0),
        dir.path(),
        false,
        &lenses,
        &setup,
    )
    .unwrap();
    assert_eq!(s.vehicles.len(), 2);
    for v in &s.vehicles {
        eprintln!(
            "{}: {} of {} frames, {:.3} mm, tracking {:.1} mm",
            v.name,
            v.frames_with_estimate,
            s.judged_frames,
            v.daemon_estimate.total.rms * 1e3,
            v.tracking.total.rms * 1e3
        );
        assert_eq!(v.identity_swaps, 0, "{}: swapped", v.name);
        assert!(
            v.frames_with_estimate * 100 >= s.judged_frames * 95,
            "{}: an estimate in {} of {} frames",
            v.name,
            v.frames_with_estimate,
            s.judged_frames
        );
        assert!(
            v.daemon_estimate.total.rms < 1.5e-3,
            "{}: {} m",
            v.name,
            v.daemon_estimate.total.rms
        );
        assert!(
            v.failsafe_s < 0.1,
            "{}: failsafe {} s",
            v.name,
            v.failsafe_s
        );
    }
}

//! Several single-light vehicles in one room (issue 28), open loop on rendered frames: the
//! pads scenario's three vehicles crossing, and the same with two of them on paths five times
//! closer, where two cameras cannot tell the lights apart. The whole flights' figures are in
//! BENCHMARKS.md (`fisheye-mocap-sitl run sitl/scenarios/pads.toml --open-loop-only`).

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

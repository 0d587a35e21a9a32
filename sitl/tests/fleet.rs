//! Several single-light vehicles in one room (issue 28), open loop on rendered frames: the
//! pads scenario's three vehicles crossing, and the same with two of them on paths five times
//! closer, where two cameras cannot tell the lights apart. The whole flights' figures are in
//! BENCHMARKS.md (`fisheye-mocap-sitl run sitl/scenarios/pads.toml --open-loop-only`). And
//! the same three in closed loop, each on its own built-in autopilot and link. Two vehicles
//! with LED constellations (the crossing scenario), open loop passing in line with a camera,
//! and in closed loop. A recorded fleet flight replayed, each vehicle under its own name.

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
    // Red and green 0.04 m apart, blue between them: in both cameras the three lights merge
    // into one round blob for a second at each crossing, and nothing can say which light is
    // which afterwards. (0.1 m apart, their blob's peaks are split into one light each,
    // `detect::split`, and no identity is lost.)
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
    sc.trajectory = narrow(&sc.trajectory, 0.02);
    sc.more_vehicles[0].trajectory = narrow(&sc.more_vehicles[0].trajectory, -0.02);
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
        None,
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
        None,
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

/// A replayed estimates CSV: capture time, light position, and whether its link would send it.
fn replayed(path: &std::path::Path) -> Vec<(u64, [f64; 3], bool)> {
    columns(path, "capture_us", "light_x_m", Some("sent"))
}

/// Column `time`, the three columns from `x` on, and `flag` (1 or 0; true without one).
fn columns(
    path: &std::path::Path,
    time: &str,
    x: &str,
    flag: Option<&str>,
) -> Vec<(u64, [f64; 3], bool)> {
    let text = std::fs::read_to_string(path).unwrap();
    let mut lines = text.lines();
    let header: Vec<&str> = lines.next().unwrap().split(',').collect();
    let col = |name: &str| header.iter().position(|h| *h == name).unwrap();
    let (t, x, flag) = (col(time), col(x), flag.map(col));
    lines
        .map(|l| {
            let c: Vec<&str> = l.split(',').collect();
            let f = |i: usize| c[i].parse::<f64>().unwrap();
            (
                c[t].parse().unwrap(),
                [f(x), f(x + 1), f(x + 2)],
                flag.is_none_or(|k| c[k] == "1"),
            )
        })
        .collect()
}

#[test]
fn a_recorded_fleet_flight_replays_each_vehicle_under_its_own_name() {
    // record -> replay, as a lab would replay a three-vehicle flight: every vehicle in the
    // frames, a truth CSV and an estimates CSV each under its name; each estimate the link would
    // send lies on its own vehicle's light, none nearer another's. Measured on these 6 s: 161,
    // 163 and 164 of 180 sent, 0.65 to 0.74 mm RMS, as the open loop's figures.
    let sc = pads();
    let lenses = measure::true_lenses(&sc);
    let setup = measure::prepare(&sc, &lenses).unwrap();
    let dir = tempfile::tempdir().unwrap();
    let data = dir.path().join("data");
    let r = fisheye_mocap_sitl::record::record(&sc, &data, Some(6.0), &lenses, &setup).unwrap();
    let names: Vec<&str> = r.truths.iter().map(|(n, _)| n.as_str()).collect();
    assert_eq!(names, ["red", "green", "blue"]);
    let cfg = fisheye_mocap::config::Config::load(&data.join("daemon.toml")).unwrap();
    assert_eq!(cfg.vehicles.len(), 3);
    // One address for three autopilots is refused, naming what to do instead.
    let err = fisheye_mocap::replay::replay_with(
        &cfg,
        &data,
        &dir.path().join("x.csv"),
        &fisheye_mocap::replay::ReplayOptions {
            realtime: true,
            link: Some("udpout:127.0.0.1:9".into()),
            ..Default::default()
        },
    )
    .unwrap_err();
    assert!(
        err.to_string()
            .starts_with("--link: the config has [[vehicles]]"),
        "{err}"
    );
    let s = fisheye_mocap::replay::replay(&cfg, &data, &dir.path().join("estimates.csv")).unwrap();
    assert_eq!(s.written.len(), 3);
    // Each vehicle's light by capture time, from its truth CSV (the same columns as replayed).
    let truth: Vec<std::collections::HashMap<u64, [f64; 3]>> = r
        .truths
        .iter()
        .map(|(_, path)| {
            columns(path, "timestamp_us", "light_x_m", None)
                .into_iter()
                .map(|(t, p, _)| (t, p))
                .collect()
        })
        .collect();
    for (i, w) in s.written.iter().enumerate() {
        assert!(
            w.path.ends_with(format!("estimates-{}.csv", names[i])),
            "{w:?}"
        );
        let rows = replayed(&w.path);
        assert_eq!(rows.len(), w.rows);
        let sent: Vec<_> = rows.iter().filter(|r| r.2).collect();
        assert_eq!(rows.len() - sent.len(), w.held_back);
        assert!(
            sent.len() >= 150,
            "{}: {} of {} sent",
            names[i],
            sent.len(),
            rows.len()
        );
        let mut sq = 0.0;
        for (t, p, _) in &sent {
            let d = |j: usize| {
                let q = truth[j][t];
                ((p[0] - q[0]).powi(2) + (p[1] - q[1]).powi(2) + (p[2] - q[2]).powi(2)).sqrt()
            };
            let own = d(i);
            for j in (0..3).filter(|j| *j != i) {
                assert!(own < d(j), "{} at {t}: nearer {}", names[i], names[j]);
            }
            sq += own * own;
        }
        let rms = (sq / sent.len() as f64).sqrt();
        eprintln!(
            "{}: {} of {} sent, {:.3} mm RMS",
            names[i],
            sent.len(),
            rows.len(),
            rms * 1e3
        );
        assert!(rms < 1.5e-3, "{}: {rms} m RMS", names[i]);
    }
}

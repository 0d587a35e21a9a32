//! A short measured run of the paper-6dof scenario (a quadrotor with four LEDs, yawing and
//! banking): the daemon's pipeline tracks it as a rigid body, position and attitude against
//! the truth, and the 6-DoF covariance is honest. The figures of the whole flight are in
//! BENCHMARKS.md (`fisheye-mocap-sitl run sitl/scenarios/paper-6dof.toml`).

use fisheye_mocap_sitl::measure::{self, body, RunOptions};
use fisheye_mocap_sitl::scenario::Scenario;

#[test]
fn paper_6dof_six_seconds_gives_the_pose_within_the_targets() {
    // Six seconds: most of a full yaw turn and one and a half banked circles.
    let (s, dir) = six_seconds("paper-6dof", true);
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
    // The offline report, from the run's truth.csv and estimates.csv alone, finds the same
    // attitude errors as the run measured in memory.
    let input = fisheye_mocap::report::from_run_dir(dir.path()).unwrap();
    let r = fisheye_mocap::report::analyse(&input);
    let att = r.methods[0]
        .attitude
        .as_ref()
        .expect("attitude in the report");
    let sent = &by("as sent (filtered)").flight;
    for (axis, report, run) in [
        ("roll", att.roll_deg.rms, sent.roll_deg.rms),
        ("pitch", att.pitch_deg.rms, sent.pitch_deg.rms),
        ("yaw", att.yaw_deg.rms, sent.yaw_deg.rms),
    ] {
        assert!(
            (report - run).abs() < 1e-3,
            "{axis}: report {report} deg, run {run} deg"
        );
    }
    let nees = att.consistency.unwrap().mean_nees;
    assert!((1.0..6.0).contains(&nees), "attitude NEES {nees}");
}

#[test]
fn a_recorded_constellation_flight_replays_and_reports_its_attitude() {
    // record -> replay -> report, as a user would run them on a 6-DoF flight.
    let path = concat!(env!("CARGO_MANIFEST_DIR"), "/scenarios/paper-6dof.toml");
    let sc = Scenario::load(std::path::Path::new(path)).unwrap();
    let lenses = measure::true_lenses(&sc);
    let setup = measure::prepare(&sc, &lenses).unwrap();
    let dir = tempfile::tempdir().unwrap();
    let data = dir.path().join("data");
    fisheye_mocap_sitl::record::record(&sc, &data, Some(1.5), &lenses, &setup).unwrap();
    let truth = std::fs::read_to_string(data.join("truth.csv")).unwrap();
    assert!(
        truth.starts_with("timestamp_us,x_m,y_m,z_m,qw,qx,qy,qz\n"),
        "{truth:.80}"
    );
    let cfg = fisheye_mocap::config::Config::load(&data.join("daemon.toml")).unwrap();
    let est = dir.path().join("estimates.csv");
    let s = fisheye_mocap::replay::replay(&cfg, &data, &est).unwrap();
    assert_eq!(s.estimates, 45);
    let input = fisheye_mocap::report::ReportInput {
        truth: fisheye_mocap::report::inputs::read_truth(&data.join("truth.csv")).unwrap(),
        estimates: fisheye_mocap::report::inputs::read_estimates(&est, "replay").unwrap(),
        heading_deg: cfg.room.heading_deg,
        ..Default::default()
    };
    let r = fisheye_mocap::report::analyse(&input);
    let m = &r.methods[0];
    assert_eq!(m.compared_with, "true centre of gravity");
    assert!(
        m.flight.total.rms < 1e-3,
        "position {} m",
        m.flight.total.rms
    );
    let a = m.attitude.as_ref().expect("attitude");
    assert_eq!(a.n, 45);
    for v in [a.roll_deg.rms, a.pitch_deg.rms, a.yaw_deg.rms] {
        assert!(v < 0.15, "{a:?}");
    }
}

#[test]
fn the_built_in_autopilot_flies_on_our_yaw_as_well_as_on_a_compass() {
    use fisheye_mocap_sitl::closed_loop::{self, ClosedLoopOptions, HeadingSource};
    let path = concat!(env!("CARGO_MANIFEST_DIR"), "/scenarios/paper-6dof.toml");
    let sc = Scenario::load(std::path::Path::new(path)).unwrap();
    let lenses = measure::true_lenses(&sc);
    let setup = measure::prepare(&sc, &lenses).unwrap();
    let dir = tempfile::tempdir().unwrap();
    let fly = |heading| {
        closed_loop::run(
            &sc,
            &ClosedLoopOptions {
                heading,
                duration: Some(8.0),
                out: dir.path().join(format!("{heading:?}")),
                progress: false,
                faults: Default::default(),
                ui: None,
                vrpn: None,
                distributed: None,
            },
            &lenses,
            &setup,
        )
        .unwrap()
    };
    let (compass, ours) = (fly(HeadingSource::Compass), fly(HeadingSource::Vision));
    eprintln!(
        "tracking {:.4} m on our yaw, {:.4} m on a compass; yaw RMS {:.3} deg",
        ours.tracking.total.rms, compass.tracking.total.rms, ours.autopilot_yaw_deg.rms
    );
    assert_eq!(ours.failsafe_s, 0.0);
    assert!(
        ours.estimates_fused >= 110,
        "{} fused",
        ours.estimates_fused
    );
    // A turn in eight seconds: the AHRS follows our yaw within a degree; the tracking after
    // the first second within 15 % of the compass's plus 5 mm for the first alignment (the
    // AHRS starts 10 degrees off in heading; with the velocity-aided AHRS the tracking is
    // some 30 mm, so that alignment shows: measured 34.1 against 30.3 mm, 1.125x; over 40 s
    // 1.01x).
    assert!(
        ours.autopilot_yaw_deg.rms < 1.0,
        "yaw RMS {} deg",
        ours.autopilot_yaw_deg.rms
    );
    assert!(
        ours.tracking.total.rms < 1.15 * compass.tracking.total.rms + 0.005,
        "tracking {} m on our yaw, {} m on a compass",
        ours.tracking.total.rms,
        compass.tracking.total.rms
    );
}

/// A short run of a scenario, true lenses; `merged` sets `fusion.constellation.merged_blobs`.
fn six_seconds(name: &str, merged: bool) -> (measure::body::BodyRunSummary, tempfile::TempDir) {
    seconds_of(name, merged, 6.0)
}

fn seconds_of(
    name: &str,
    merged: bool,
    seconds: f64,
) -> (measure::body::BodyRunSummary, tempfile::TempDir) {
    let mut sc = scenario(name);
    let mut fusion = sc.fusion.clone().unwrap_or_default();
    fusion.constellation.merged_blobs = merged;
    sc.fusion = Some(fusion);
    run_for(&sc, seconds)
}

fn scenario(name: &str) -> Scenario {
    let path = format!("{}/scenarios/{name}.toml", env!("CARGO_MANIFEST_DIR"));
    Scenario::load(std::path::Path::new(&path)).unwrap()
}

/// `seconds` of `sc` open loop with the true lenses.
fn run_for(sc: &Scenario, seconds: f64) -> (measure::body::BodyRunSummary, tempfile::TempDir) {
    let dir = tempfile::tempdir().unwrap();
    let lenses = measure::true_lenses(sc);
    let s = body::run(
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
    .unwrap();
    (s, dir)
}

#[test]
fn merged_blobs_measured_give_a_better_attitude_than_left_out() {
    // far-6dof: the cameras 4.6 and 5.8 m away, two LEDs merged in one camera or the other in
    // most frames. A merged blob as a ray to the pair's mean point (sigma covering the split)
    // against leaving both LEDs out in that camera.
    let (with, _d1) = six_seconds("far-6dof", true);
    let (without, _d2) = six_seconds("far-6dof", false);
    let per_frame = |s: &measure::body::BodyRunSummary| {
        s.series
            .iter()
            .find(|c| c.name == "pose per frame")
            .unwrap()
            .clone()
    };
    let (a, b) = (per_frame(&with), per_frame(&without));
    assert!(a.missing <= 2, "{} frames without a pose", a.missing);
    let e = &a.flight;
    assert!(
        e.position.total.rms < 1.5e-3,
        "position {}",
        e.position.total.rms
    );
    for m in [&e.roll_deg, &e.pitch_deg, &e.yaw_deg] {
        assert!(m.rms < 0.2, "{} deg", m.rms);
    }
    let total = |e: &body::PoseErrors| {
        (e.roll_deg.rms.powi(2) + e.pitch_deg.rms.powi(2) + e.yaw_deg.rms.powi(2)).sqrt()
    };
    assert!(
        total(&a.flight) < total(&b.flight),
        "merged blobs used: {} deg, left out: {} deg",
        total(&a.flight),
        total(&b.flight)
    );
}

#[test]
fn a_small_quadrotor_starts_within_three_frames_from_whatever_rays_there_are() {
    // small-6dof: a 250 mm constellation whose LEDs merge in one camera or the other; no
    // camera pair often triangulates three LEDs, and the start comes from three-ray poses.
    let (s, dir) = six_seconds("small-6dof", true);
    let poses = std::fs::read_to_string(dir.path().join("poses.csv")).unwrap();
    let first = poses
        .lines()
        .skip(1)
        .find(|l| l.contains(",raw,"))
        .and_then(|l| l.split(',').next())
        .and_then(|t| t.parse::<f64>().ok())
        .expect("a pose");
    assert!(first < 3.0 / 30.0, "first pose at {first} s");
    // Its LEDs 3 to 10 px apart: before merged blobs were split (`detect::split`), frames
    // whose rays and prediction fit two labellings alike sent no pose (17 of these 180, 196 of
    // the 40 s flight's 1200) and the rest were 0.47 / 0.64 / 0.74 deg off; with the split,
    // measured over the 40 s: a pose in every frame, 0.111 / 0.089 / 0.128 deg, 0.46 mm as
    // sent. The targets for a 250 mm class body: a pose in 99 % of the frames, each
    // angle within 0.2 deg RMS, the position within 1 mm.
    let sent = s
        .series
        .iter()
        .find(|c| c.name == "as sent (filtered)")
        .unwrap();
    let e = &sent.flight;
    eprintln!(
        "small-6dof: {} of {} frames without a pose, {:.3} mm, {:.3} / {:.3} / {:.3} deg, mean NEES {:.2}",
        sent.missing,
        s.frames,
        e.position.total.rms * 1e3,
        e.roll_deg.rms,
        e.pitch_deg.rms,
        e.yaw_deg.rms,
        e.mean_nees
    );
    assert!(
        sent.missing * 100 <= s.frames,
        "{} of {} frames without a pose",
        sent.missing,
        s.frames
    );
    assert!(
        e.position.total.rms < 1e-3,
        "position {} m",
        e.position.total.rms
    );
    for (axis, m) in [
        ("roll", &e.roll_deg),
        ("pitch", &e.pitch_deg),
        ("yaw", &e.yaw_deg),
    ] {
        assert!(m.rms < 0.2, "{axis} RMS {} deg", m.rms);
    }
}

#[test]
fn a_constellation_too_small_to_label_sends_no_pose_it_cannot_vouch_for() {
    // crazyflie-6dof's LEDs (0.05 to 0.10 m apart) at the lab's 800 px: 1 to 9 px apart, one
    // to three blobs per camera. Where the rays and the prediction fit two labellings alike,
    // no pose: before that test, at 1600 px, 463 of 600 frames had one, 69 / 16 / 40 deg RMS
    // off with a mean NEES of 139 156 (issue 27). (At 1600 px merged blobs are split now and
    // 239 of 240 frames get a pose, 0.21 / 0.15 / 0.19 deg.) Measured (8 s, true lenses): see
    // the eprintln below.
    let sc = scenario("crazyflie-6dof");
    let (s, _dir) = run_for(&sc, 8.0);
    let sent = s
        .series
        .iter()
        .find(|c| c.name == "as sent (filtered)")
        .unwrap();
    let e = &sent.flight;
    eprintln!(
        "crazyflie at 800 px: {} of {} frames with a pose, roll / pitch / yaw RMS {:.3} / {:.3} / {:.3} deg, yaw max {:.2}, mean NEES {:.2}, {} tracked frames refused as ambiguous",
        s.frames - sent.missing,
        s.frames,
        e.roll_deg.rms,
        e.pitch_deg.rms,
        e.yaw_deg.rms,
        e.yaw_max_abs_deg,
        e.mean_nees,
        s.ambiguous_tracked
    );
    assert!(sent.missing < s.frames, "no pose at all");
    assert!(s.ambiguous_tracked > 0, "nothing refused");
    for (axis, m) in [
        ("roll", &e.roll_deg),
        ("pitch", &e.pitch_deg),
        ("yaw", &e.yaw_deg),
    ] {
        assert!(m.rms < 1.0, "{axis} RMS {} deg", m.rms);
    }
    assert!(e.yaw_max_abs_deg < 5.0, "yaw max {} deg", e.yaw_max_abs_deg);
    assert!(e.mean_nees < 12.0, "mean NEES {}", e.mean_nees);
}

#[test]
fn one_camera_alone_holds_the_pose_for_two_seconds_and_the_track_comes_back() {
    // far-6dof-blackout: cam2 sees nothing from 10 to 12 s; cam1 alone, 4.6 m away.
    let (s, dir) = seconds_of("far-6dof-blackout", true, 13.0);
    let poses = std::fs::read_to_string(dir.path().join("poses.csv")).unwrap();
    let raw: Vec<(f64, f64)> = poses
        .lines()
        .skip(1)
        .filter(|l| l.contains(",raw,"))
        .filter_map(|l| {
            let f: Vec<&str> = l.split(',').collect();
            Some((f[0].parse().ok()?, f.last()?.parse().ok()?))
        })
        .collect();
    let during: Vec<f64> = raw
        .iter()
        .filter(|(t, _)| (10.0..12.0).contains(t))
        .map(|x| x.1)
        .collect();
    let after = raw.iter().filter(|(t, _)| *t >= 12.0).count();
    // Measured (calibrated lenses, 40 s): 45 of 60 frames with a pose while cam2 is dark,
    // 8.8 mm RMS, mean NEES 6.1; every frame after it.
    eprintln!("blackout: {} of 60 frames with a pose", during.len());
    assert!(
        during.len() >= 40,
        "{} of 60 frames with a pose",
        during.len()
    );
    let nees = during.iter().sum::<f64>() / during.len() as f64;
    eprintln!("blackout: mean NEES {nees}");
    assert!(nees < 12.0, "6-DoF NEES {nees} with one camera");
    assert_eq!(after, 30, "frames with a pose after cam2 is back");
    assert!(s.frames == 390);
}

//! A short measured run of the paper scenario, as CI can afford: calibration from rendered
//! pattern images, two seconds of flight, accuracy against the truth with loose bounds.

use fisheye_mocap_sitl::measure::{self, RunOptions};
use fisheye_mocap_sitl::scenario::Scenario;

#[test]
fn paper_scenario_two_seconds_meets_loose_bounds() {
    let path = concat!(env!("CARGO_MANIFEST_DIR"), "/scenarios/paper.toml");
    let sc = Scenario::load(std::path::Path::new(path)).unwrap();
    let dir = tempfile::tempdir().unwrap();
    let s = measure::run(
        &sc,
        &RunOptions {
            duration: Some(2.0),
            out: dir.path().to_owned(),
            progress: false,
        },
        &measure::true_lenses(&sc),
        &measure::prepare(&sc, &measure::true_lenses(&sc)).unwrap(),
        "Intrinsics: true (test).",
    )
    .unwrap();
    assert_eq!(s.frames, 60);
    for c in &s.calibration {
        assert!(
            c.ours.0 < 3e-3,
            "{}: camera position error {} m",
            c.camera,
            c.ours.0
        );
        assert!(
            c.ours.1 < 0.05,
            "{}: camera angle error {} deg",
            c.camera,
            c.ours.1
        );
    }
    let by = |name: &str| s.cases.iter().find(|c| c.name == name).unwrap();
    let ours = by("pose from P3P");
    assert_eq!(ours.missing, 0);
    assert!(
        ours.flight.total.rms < 3e-3,
        "total RMS {} m",
        ours.flight.total.rms
    );
    // The lever arm is corrected: no vertical bias beyond 1 mm.
    assert!(
        ours.flight.z.mean.abs() < 1e-3,
        "z bias {} m",
        ours.flight.z.mean
    );
    // The seed's pipeline keeps the light's 3 cm offset as a vertical bias.
    let seed = by("seed method reproduced");
    assert!(
        (seed.flight.z.mean - 0.03).abs() < 3e-3,
        "seed z bias {}",
        seed.flight.z.mean
    );
    for f in ["truth.csv", "estimates.csv", "summary.json", "summary.md"] {
        assert!(dir.path().join(f).exists(), "{f} missing");
    }
    let json: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(dir.path().join("summary.json")).unwrap())
            .unwrap();
    // The four pose cases, and ours filtered as the link sends it: as good as its fixes.
    assert_eq!(json["cases"].as_array().unwrap().len(), 5);
    let filtered = by("pose from P3P as sent (filtered)");
    assert_eq!(filtered.missing, 0);
    assert!(
        filtered.window.total.rms < 2.0 * ours.window.total.rms + 2e-4,
        "filtered {} vs fixes {}",
        filtered.window.total.rms,
        ours.window.total.rms
    );
}

#[test]
fn bad_scenarios_are_refused_naming_the_field() {
    let dir = tempfile::tempdir().unwrap();
    let good =
        std::fs::read_to_string(concat!(env!("CARGO_MANIFEST_DIR"), "/scenarios/paper.toml"))
            .unwrap();
    let p = dir.path().join("bad.toml");
    std::fs::write(&p, good.replace("rate_hz = 30.0", "rate_hz = -1.0")).unwrap();
    let e = Scenario::load(&p).unwrap_err().to_string();
    assert!(
        e.contains("bad.toml") && e.contains("cameras[0].rate_hz"),
        "{e}"
    );
    std::fs::write(
        &p,
        good.replace("seed = 20261213", "seed = 20261213\nsede = 1"),
    )
    .unwrap();
    let e = Scenario::load(&p).unwrap_err().to_string();
    assert!(e.contains("sede"), "unknown fields are errors: {e}");
}

#[test]
fn four_camera_scenario_one_second() {
    let path = concat!(env!("CARGO_MANIFEST_DIR"), "/scenarios/four-camera.toml");
    let sc = Scenario::load(std::path::Path::new(path)).unwrap();
    assert_eq!(sc.cameras.len(), 4);
    let dir = tempfile::tempdir().unwrap();
    let s = measure::run(
        &sc,
        &RunOptions {
            duration: Some(1.0),
            out: dir.path().to_owned(),
            progress: false,
        },
        &measure::true_lenses(&sc),
        &measure::prepare(&sc, &measure::true_lenses(&sc)).unwrap(),
        "Intrinsics: true (test).",
    )
    .unwrap();
    let ours = s.cases.iter().find(|c| c.name == "pose from P3P").unwrap();
    assert_eq!(ours.missing, 0, "every frame triangulated");
    assert!(
        ours.flight.total.rms < 2e-3,
        "total RMS {} m",
        ours.flight.total.rms
    );
    for c in &s.calibration {
        assert!(c.ours.0 < 3e-3, "{}: {} m", c.camera, c.ours.0);
    }
}

#[test]
fn stress_scenario_survives_a_blackout_reflections_and_a_near_miss_with_a_static_light() {
    let path = concat!(env!("CARGO_MANIFEST_DIR"), "/scenarios/stress.toml");
    let mut sc = Scenario::load(std::path::Path::new(path)).unwrap();
    // As CI can afford: the first 8.5 s, with the south-east camera blacked out from 6.5 s (the
    // drone passes 6 px from a pattern light in one camera's image at 7.8 s).
    sc.disturbances.blackouts[0].start_s = 6.5;
    sc.disturbances.blackouts[0].end_s = 8.5;
    let dir = tempfile::tempdir().unwrap();
    let lenses = measure::true_lenses(&sc);
    let s = measure::run(
        &sc,
        &RunOptions {
            duration: Some(8.5),
            out: dir.path().to_owned(),
            progress: false,
        },
        &lenses,
        &measure::prepare(&sc, &lenses).unwrap(),
        "Intrinsics: true (test).",
    )
    .unwrap();
    let ours = s.cases.iter().find(|c| c.name == "pose from P3P").unwrap();
    assert_eq!(ours.missing, 0, "a fix at every frame");
    assert!(
        ours.flight.total.rms < 1.5e-3,
        "total RMS {} m",
        ours.flight.total.rms
    );
    // No frame far off: the ray pulled by the nearby light is dropped, the reflection never
    // taken for the drone.
    let truth: std::collections::HashMap<String, [f64; 3]> =
        std::fs::read_to_string(dir.path().join("truth.csv"))
            .unwrap()
            .lines()
            .skip(1)
            .map(|l| {
                let f: Vec<&str> = l.split(',').collect();
                let v = |i: usize| f[i].parse::<f64>().unwrap();
                (f[0].to_string(), [v(1), v(2), v(3)])
            })
            .collect();
    let (mut worst, mut during) = (0.0f64, 0usize);
    for l in std::fs::read_to_string(dir.path().join("estimates.csv"))
        .unwrap()
        .lines()
        .skip(1)
        .filter(|l| l.contains(",pose from P3P,"))
    {
        let f: Vec<&str> = l.split(',').collect();
        let t = truth[f[0]];
        let e: f64 = (2..5)
            .map(|i| (f[i].parse::<f64>().unwrap() - t[i - 2]).powi(2))
            .sum::<f64>()
            .sqrt();
        worst = worst.max(e);
        let time: f64 = f[0].parse().unwrap();
        if (6.6..8.4).contains(&time) {
            assert!(
                f[8].parse::<u32>().unwrap() <= 3,
                "a blacked-out camera's ray at {time}"
            );
            during += 1;
        }
    }
    assert!(during > 50, "{during} estimates during the blackout");
    assert!(worst < 5e-3, "worst error {:.1} mm", worst * 1e3);
}

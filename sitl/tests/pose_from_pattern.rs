//! `pose = "from pattern"` end to end: a recording whose first frames show only the floor
//! pattern (the drone's light off), then the flight; the config gives no camera pose, the
//! pipeline solves each pose from the first frames and then tracks the drone.

use fisheye_mocap::config::{Config, PatternConfig, PoseSource};
use fisheye_mocap::detect::Frame;
use fisheye_mocap::source::sequence::{write_index, IndexEntry};
use fisheye_mocap_sitl::measure::{self, flight_pattern_lights, scene_lights};
use fisheye_mocap_sitl::render::Renderer;
use fisheye_mocap_sitl::scenario::Scenario;
use nalgebra::Vector3;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;

#[test]
fn poses_solved_from_the_pattern_at_start_then_the_drone_is_tracked() {
    let sc = Scenario::load(std::path::Path::new(concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/scenarios/paper.toml"
    )))
    .unwrap();
    let lenses = measure::true_lenses(&sc);
    let setup = measure::prepare(&sc, &lenses).unwrap();
    let mut cfg = fisheye_mocap_sitl::daemon_config::daemon_config(
        &sc,
        &lenses,
        &setup.calibrated.ours,
        &setup.statics,
        14550,
    );
    for c in cfg.cameras.iter_mut() {
        c.pose = PoseSource::FromPattern;
        c.static_lights.clear();
    }
    cfg.pattern = Some(PatternConfig {
        lights_m: sc.pattern.lights_m.clone(),
        frames: 10,
    });
    // The config says what it understood, and round-trips through TOML.
    let text = toml::to_string(&cfg).unwrap();
    assert!(text.contains("pose = \"from pattern\""), "{text}");
    let cfg = Config::parse(&text, std::path::Path::new("from-pattern.toml")).unwrap();
    assert!(cfg.describe().contains("pose from the pattern at start-up"));
    assert!(cfg.cameras().is_err(), "no pose before the pattern is seen");

    let dir = tempfile::tempdir().unwrap();
    let mut rng = ChaCha8Rng::seed_from_u64(5);
    let mut renderer = Renderer::new(sc.sensor, &mut rng);
    let cams: Vec<_> = sc.tracking_cameras();
    let fixed = flight_pattern_lights(&sc);
    let offset = Vector3::new(0.0, 0.0, 0.03);
    let mut index = Vec::new();
    let mut truth = Vec::new();
    let mut frame = Frame::new();
    for (i, _) in cams.iter().enumerate() {
        std::fs::create_dir_all(dir.path().join(format!("cam{i}"))).unwrap();
    }
    // 12 frames of the pattern alone, then 30 of the flight.
    for k in 0..42u64 {
        let t = k as f64 / 30.0;
        let st = sc.trajectory.state(t);
        let light = st.pos + st.att * offset;
        let lights = if k < 12 {
            fixed.clone()
        } else {
            scene_lights(&sc, &fixed, light, light)
        };
        for (i, cam) in cams.iter().enumerate() {
            renderer.render(cam, &lights, &mut rng, &mut frame);
            let file = dir.path().join(format!("cam{i}/{k:04}.png"));
            fisheye_mocap::source::save_frame(&file, &frame).unwrap();
            index.push(IndexEntry {
                camera: i as u32,
                seq: k,
                timestamp_us: (t * 1e6).round() as u64,
                file,
            });
        }
        truth.push(((t * 1e6).round() as u64, light));
    }
    write_index(dir.path(), &index).unwrap();
    let out = dir.path().join("estimates.csv");
    let s = fisheye_mocap::replay::replay(&cfg, dir.path(), &out).unwrap();
    assert_eq!(s.frames, 84);
    let text = std::fs::read_to_string(&out).unwrap();
    let rows: Vec<(u64, Vector3<f64>)> = text
        .lines()
        .skip(1)
        .map(|l| {
            let f: Vec<f64> = l.split(',').take(4).map(|v| v.parse().unwrap()).collect();
            (f[0] as u64, Vector3::new(f[1], f[2], f[3]))
        })
        .collect();
    // Nothing before the poses are known; then the flight, within 3 mm of the true light.
    assert!(rows.len() >= 25, "{} estimates", rows.len());
    for (t, p) in &rows {
        let (_, want) = truth.iter().find(|(tt, _)| tt == t).unwrap();
        assert!(
            *t >= truth[12].0,
            "an estimate at {t} us, before the flight"
        );
        let e = (p - want).norm();
        assert!(e < 3e-3, "at {t} us: {:.2} mm off", e * 1e3);
    }
}

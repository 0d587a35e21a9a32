//! Every shipped config works on rendered frames of the room it describes: `config/paper-lab.toml`
//! (the paper scenario) replayed over rendered frames of the paper room gives an estimate for
//! every frame pair, within millimetres of the true light; `config/four-camera.toml` (a room of
//! its own) the same over its cameras as it states them.

use fisheye_mocap::camera::Camera;
use fisheye_mocap::config::Config;
use fisheye_mocap::detect::Frame;
use fisheye_mocap::source::sequence::{write_index, IndexEntry};
use fisheye_mocap_sitl::measure::{flight_pattern_lights, scene_lights};
use fisheye_mocap_sitl::render::{LightInstance, Renderer};
use fisheye_mocap_sitl::scenario::{Scenario, Sensor};
use nalgebra::Vector3;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;

/// Renders `n` frame sets at 30 Hz into `dir` as a recording for `cfg` (`scene(k, t)` gives the
/// lights and the true light position of frame `k`); returns the truth by capture time.
fn record(
    dir: &std::path::Path,
    cfg: &Config,
    cams: &[Camera],
    sensor: Sensor,
    seed: u64,
    n: u64,
    scene: impl Fn(u64, f64) -> (Vec<LightInstance>, Vector3<f64>),
) -> Vec<(u64, Vector3<f64>)> {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let mut renderer = Renderer::new(sensor, &mut rng);
    let (mut index, mut truth) = (Vec::new(), Vec::new());
    let mut frame = Frame::new();
    for i in 0..cams.len() {
        std::fs::create_dir_all(dir.join(format!("cam{i}"))).unwrap();
    }
    for k in 0..n {
        let t = k as f64 / 30.0;
        let (lights, light) = scene(k, t);
        for (i, cam) in cams.iter().enumerate() {
            renderer.render(cam, &lights, &mut rng, &mut frame);
            let file = dir.join(format!("cam{i}/{k:04}.png"));
            fisheye_mocap::source::save_frame(&file, &frame).unwrap();
            index.push(IndexEntry {
                camera: cfg.cameras[i].id,
                seq: k,
                timestamp_us: (t * 1e6).round() as u64,
                file,
            });
        }
        truth.push(((t * 1e6).round() as u64, light));
    }
    write_index(dir, &index).unwrap();
    truth
}

/// The estimates written by a replay against the truth: their number and the worst error, m.
fn judge(out: &std::path::Path, truth: &[(u64, Vector3<f64>)]) -> (u64, f64) {
    let text = std::fs::read_to_string(out).unwrap();
    let (mut rows, mut worst) = (0u64, 0.0f64);
    for l in text.lines().skip(1) {
        let f: Vec<f64> = l.split(',').take(4).map(|v| v.parse().unwrap()).collect();
        let (_, want) = truth.iter().find(|(tt, _)| *tt == f[0] as u64).unwrap();
        worst = worst.max((Vector3::new(f[1], f[2], f[3]) - want).norm());
        rows += 1;
    }
    (rows, worst)
}

#[test]
fn paper_lab_config_tracks_every_frame_pair_of_the_paper_scenario() {
    let root = concat!(env!("CARGO_MANIFEST_DIR"), "/..");
    let sc = Scenario::load(&std::path::Path::new(root).join("sitl/scenarios/paper.toml")).unwrap();
    let cfg = Config::load(&std::path::Path::new(root).join("config/paper-lab.toml")).unwrap();
    let dir = tempfile::tempdir().unwrap();
    let cams: Vec<_> = sc.tracking_cameras();
    assert_eq!(cams.len(), cfg.cameras.len());
    let fixed = flight_pattern_lights(&sc);
    let offset = Vector3::new(0.0, 0.0, 0.03);
    // The start of the flight, from the floor next to the lit pattern, then up.
    let n = 60u64;
    let truth = record(dir.path(), &cfg, &cams, sc.sensor, 11, n, |_, t| {
        let st = sc.trajectory.state(t);
        let light = st.pos + st.att * offset;
        (scene_lights(&sc, &fixed, light, light), light)
    });
    let out = dir.path().join("estimates.csv");
    let s = fisheye_mocap::replay::replay(&cfg, dir.path(), &out).unwrap();
    assert_eq!(s.frames as u64, 2 * n);
    assert!(s.why.is_empty(), "{:?}", s.why);
    let (rows, worst) = judge(&out, &truth);
    assert_eq!(rows, n, "an estimate for every frame pair");
    assert!(worst < 5e-3, "worst error {:.2} mm", worst * 1e3);

    // Without cam2's static lights it takes the pattern for the drone: the replay must say why
    // nothing comes out, not just count 0 estimates.
    let mut bad = cfg.clone();
    bad.cameras[1].static_lights.clear();
    let s = fisheye_mocap::replay::replay(&bad, dir.path(), &out).unwrap();
    assert!(s.estimates < n as usize / 2, "{} estimates", s.estimates);
    let why = s.why.join("; ");
    assert!(
        why.starts_with("fusion: ") && why.contains("rays miss each other"),
        "{why}"
    );
}

/// `config/four-camera.toml` describes a room of its own (the one the latency bench renders),
/// not a SITL scenario: its cameras are rendered as it states them, with the paper scenario's
/// sensor, and a light flown through the room's middle must give an estimate for every frame
/// set.
#[test]
fn four_camera_config_tracks_every_frame_set_of_its_room() {
    let root = concat!(env!("CARGO_MANIFEST_DIR"), "/..");
    let sc = Scenario::load(&std::path::Path::new(root).join("sitl/scenarios/paper.toml")).unwrap();
    let cfg = Config::load(&std::path::Path::new(root).join("config/four-camera.toml")).unwrap();
    let cams: Vec<_> = (0..cfg.cameras.len())
        .map(|i| cfg.camera_at_start(i).unwrap().0)
        .collect();
    assert_eq!(cams.len(), 4);
    let dir = tempfile::tempdir().unwrap();
    // A circle of 1 m radius, 0.5 to 1.5 m high, around the room's centre.
    let n = 40u64;
    let truth = record(dir.path(), &cfg, &cams, sc.sensor, 12, n, |k, _| {
        let a = 0.15 * k as f64;
        let light = Vector3::new(a.cos(), a.sin(), 1.0 + 0.5 * (0.5 * a).sin());
        let l = LightInstance::still(
            light,
            sc.vehicle.light_radius_m,
            sc.vehicle.light_flux_e_at_1m,
        );
        (vec![l], light)
    });
    let out = dir.path().join("estimates.csv");
    let s = fisheye_mocap::replay::replay(&cfg, dir.path(), &out).unwrap();
    assert_eq!(s.frames as u64, 4 * n);
    assert!(s.why.is_empty(), "{:?}", s.why);
    let (rows, worst) = judge(&out, &truth);
    println!(
        "four-camera: {rows} estimates, worst error {:.2} mm",
        worst * 1e3
    );
    assert_eq!(rows, n, "an estimate for every frame set");
    assert!(worst < 5e-3, "worst error {:.2} mm", worst * 1e3);
}

//! The drone standing on the floor next to the lit pattern (where it takes off and lands):
//! every camera must track its light, not drop it as one of the pattern's static lights.
//! Before the fix, cam2 of the paper room lost the light at the origin, the daemon fused one
//! camera's ray alone and sent metres of doubt that both real autopilots fused.

use fisheye_mocap::detect::{DetectorParams, Frame, TrackOutcome, Tracker, TrackerParams};
use fisheye_mocap::geometry::RoomPoint;
use fisheye_mocap_sitl::measure::{flight_pattern_lights, learn_static_lights, scene_lights};
use fisheye_mocap_sitl::render::Renderer;
use fisheye_mocap_sitl::scenario::Scenario;
use nalgebra::Vector3;
use rand::SeedableRng;

#[test]
fn a_light_standing_beside_the_pattern_is_tracked_by_every_camera() {
    let path = concat!(env!("CARGO_MANIFEST_DIR"), "/scenarios/paper.toml");
    let sc = Scenario::load(std::path::Path::new(path)).expect("paper scenario");
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(11);
    let mut r = Renderer::new(sc.sensor, &mut rng);
    let cams = sc.tracking_cameras();
    let fixed = flight_pattern_lights(&sc);
    let statics = learn_static_lights(&cams, &fixed, &mut r, &mut rng);
    let mut frame = Frame::new();
    let mut checked = 0;
    // The light 3 cm above a vehicle standing on a 10 cm grid around the origin, inside the
    // pattern's lights (0.3-0.5 m away).
    for ix in -2..=2 {
        for iy in -2..=2 {
            let p = Vector3::new(0.1 * f64::from(ix), 0.1 * f64::from(iy), 0.03);
            let lights = scene_lights(&sc, &fixed, p, p);
            for (i, cam) in cams.iter().enumerate() {
                let want = cam.project_room(&RoomPoint(p)).expect("in view");
                // Merged into a pattern light's blob: separated by flux, less accurate, and
                // not this test's case.
                if statics[i]
                    .iter()
                    .any(|s| s.position().distance(&want) < s.radius)
                {
                    continue;
                }
                r.render(cam, &lights, &mut rng, &mut frame);
                let mut t = Tracker::new(
                    TrackerParams::default(),
                    DetectorParams::default(),
                    statics[i].clone(),
                );
                match t.update(&frame) {
                    TrackOutcome::Tracked { position, .. } => {
                        assert!(
                            position.distance(&want) < 0.5,
                            "camera {i}, light at {p:?}: tracked at {position:?}, truth {want:?}"
                        );
                    }
                    other => panic!("camera {i}, light at {p:?} ({want:?}): {other:?}"),
                }
                checked += 1;
            }
        }
    }
    assert!(checked >= 30, "only {checked} placements checked");
}

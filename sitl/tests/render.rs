//! Renderer checks: a light's noise-free rendered centroid sits on its true projection; the
//! centroid scatter with full sensor noise; speed is in the bench, not here.

use fisheye_mocap::detect::{BlobDetector, DetectorParams, Frame};
use fisheye_mocap_sitl::render::{LightInstance, Renderer};
use fisheye_mocap_sitl::scenario::Scenario;
use nalgebra::Vector3;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;

fn paper() -> Scenario {
    Scenario::load(std::path::Path::new(concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/scenarios/paper.toml"
    )))
    .unwrap()
}

/// Intensity centroid of the expected image above its background, in a window.
fn centroid(img: &[f64], w: usize, base: f64, c: (f64, f64), half: i64) -> (f64, f64) {
    let (mut s, mut sx, mut sy) = (0.0, 0.0, 0.0);
    for y in (c.1.round() as i64 - half)..=(c.1.round() as i64 + half) {
        for x in (c.0.round() as i64 - half)..=(c.0.round() as i64 + half) {
            let v = img[y as usize * w + x as usize] - base;
            s += v;
            sx += v * x as f64;
            sy += v * y as f64;
        }
    }
    (sx / s, sy / s)
}

#[test]
fn noise_free_centroid_matches_the_true_projection() {
    let sc = paper();
    let mut rng = ChaCha8Rng::seed_from_u64(1);
    let mut r = Renderer::new(sc.sensor, &mut rng);
    let base = sc.sensor.dark_dn + sc.sensor.background_dn;
    let mut worst = 0.0f64;
    for spec in &sc.cameras {
        for side in [spec.resolution, spec.pattern_resolution] {
            let cam = spec.camera_at(side);
            for p in [
                Vector3::new(0.0, 0.0, 0.8),
                Vector3::new(0.43, -0.21, 1.3),
                Vector3::new(-0.5, 0.4, 0.3),
                Vector3::new(0.05, -0.3, 0.0),
            ] {
                let light = LightInstance::still(p, 0.005, 60000.0);
                let img = r.render_expected(&cam, &[light]);
                let truth = cam
                    .project_room(&fisheye_mocap::geometry::RoomPoint(p))
                    .unwrap();
                let c = centroid(&img, side as usize, base, (truth.u, truth.v), 8);
                let err = (c.0 - truth.u).hypot(c.1 - truth.v);
                worst = worst.max(err);
            }
        }
    }
    println!("worst noise-free centroid error {worst:.4} px");
    assert!(worst <= 0.02, "worst {worst} px");
}

#[test]
fn detected_centroid_scatter_with_sensor_noise() {
    let sc = paper();
    let mut rng = ChaCha8Rng::seed_from_u64(2);
    let mut r = Renderer::new(sc.sensor, &mut rng);
    let spec = &sc.cameras[1];
    let cam = spec.camera_at(spec.resolution);
    let p = Vector3::new(0.3, 0.2, 0.9);
    let truth = cam
        .project_room(&fisheye_mocap::geometry::RoomPoint(p))
        .unwrap();
    let mut det = BlobDetector::new(DetectorParams::default());
    let mut fit = BlobDetector::new(DetectorParams {
        gaussian_fit: true,
        ..DetectorParams::default()
    });
    let mut frame = Frame::new();
    let (mut se, mut sef, mut peak) = (0.0, 0.0, 0u32);
    let n = 200;
    for _ in 0..n {
        r.render(
            &cam,
            &[LightInstance::still(p, 0.005, 60000.0)],
            &mut rng,
            &mut frame,
        );
        let b = det.detect(&frame, None);
        assert_eq!(b.len(), 1);
        se += (b[0].centroid.u - truth.u).powi(2) + (b[0].centroid.v - truth.v).powi(2);
        peak += u32::from(b[0].peak);
        let bf = fit.detect(&frame, None);
        sef += (bf[0].centroid.u - truth.u).powi(2) + (bf[0].centroid.v - truth.v).powi(2);
    }
    let rms = (se / n as f64).sqrt();
    let rmsf = (sef / n as f64).sqrt();
    println!(
        "800 px, cam2, 4.8 m: centroid RMS {rms:.3} px, fit {rmsf:.3} px, mean peak {}",
        peak / n
    );
    assert!(rms < 0.3);
}

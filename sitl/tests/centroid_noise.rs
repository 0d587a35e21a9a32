//! The detector's per-blob centroid sigma against Monte Carlo on rendered spots, from a light
//! barely above the threshold to a saturated one (issue 12: with one configured sigma for every
//! blob, dim lights gave a mean NEES of 15).
//!
//! Each spot is the paper scenario's vehicle light rendered by the harness's sensor model
//! (PSF, photon shot noise, read noise, 8-bit rounding, saturation) in cam1's 800 px tracking
//! frames, at random directions up to 60 degrees off the axis and random sub-pixel positions;
//! its error is the detected centroid minus the projection of the light's centre through the
//! true lens. The sigma judged is the blob's own, with no floor: the floor that the pipeline
//! adds (`centroid_sigma_px`) stands for what is not in these frames (lens calibration error),
//! and the table also shows it with the scenario's floor for comparison.

use fisheye_mocap::detect::{BlobDetector, DetectorParams, Frame};
use fisheye_mocap::geometry::RoomPoint;
use fisheye_mocap::pipeline::centroid_sigma;
use fisheye_mocap_sitl::render::{LightInstance, Renderer};
use fisheye_mocap_sitl::scenario::Scenario;
use nalgebra::Vector3;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

struct Level {
    electrons: f64,
    peak_dn: f64,
    rms_px: f64,
    sigma_px: f64,
    nees: f64,
    nees_with_floor: f64,
    found: usize,
}

fn level(sc: &Scenario, electrons: f64, n: usize, seed: u64) -> Level {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let mut renderer = Renderer::new(sc.sensor, &mut rng);
    let cam = sc.cameras[0].camera_at(sc.cameras[0].resolution);
    let mut det = BlobDetector::new(DetectorParams {
        gain_e_per_dn: sc.sensor.gain_e_per_dn,
        ..DetectorParams::default()
    });
    let floor = sc.evaluation.centroid_sigma_px;
    let mut frame = Frame::new();
    let (mut se, mut ss, mut nees, mut nees_floor, mut peak, mut found) =
        (0.0, 0.0, 0.0, 0.0, 0.0, 0);
    let d = 2.0;
    for _ in 0..n {
        // A direction within 60 degrees of the optical axis, in the camera frame.
        let theta = rng.random_range(0.0f64..60.0).to_radians();
        let phi = rng.random_range(0.0..std::f64::consts::TAU);
        let dir_cam = Vector3::new(
            theta.sin() * phi.cos(),
            theta.sin() * phi.sin(),
            theta.cos(),
        );
        let p = cam.pose.centre.0 + cam.pose.rot_cam_to_room * (dir_cam * d);
        let light = LightInstance::still(p, sc.vehicle.light_radius_m, electrons * d * d);
        renderer.render(&cam, &[light], &mut rng, &mut frame);
        let Some(truth) = cam.project_room(&RoomPoint(p)) else {
            continue;
        };
        let blobs = det.detect(&frame, None);
        let Some(b) = blobs
            .iter()
            .min_by(|a, b| {
                a.centroid
                    .distance(&truth)
                    .total_cmp(&b.centroid.distance(&truth))
            })
            .filter(|b| b.centroid.distance(&truth) < 3.0)
        else {
            continue;
        };
        found += 1;
        let e2 = (b.centroid.u - truth.u).powi(2) + (b.centroid.v - truth.v).powi(2);
        let s = centroid_sigma(b.sigma_px, floor);
        se += e2;
        ss += b.sigma_px * b.sigma_px;
        nees += e2 / (b.sigma_px * b.sigma_px);
        nees_floor += e2 / (s * s);
        peak += f64::from(b.peak) - f64::from(det.last_background().median);
    }
    let m = found.max(1) as f64;
    Level {
        electrons,
        peak_dn: peak / m,
        rms_px: (se / m).sqrt(),
        sigma_px: (ss / m).sqrt(),
        nees: nees / m,
        nees_with_floor: nees_floor / m,
        found,
    }
}

#[test]
fn the_centroid_sigma_follows_the_light_from_dim_to_saturated() {
    let sc = Scenario::load(std::path::Path::new(concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/scenarios/paper.toml"
    )))
    .unwrap();
    // Electrons per exposure reaching the sensor: from a light just above the automatic
    // threshold (its brightest pixel about 20 DN over the background) to saturation.
    let n = 300;
    let mut rows = Vec::new();
    for (i, e) in [
        650.0, 900.0, 1300.0, 2000.0, 4000.0, 8000.0, 20000.0, 60000.0, 150000.0, 400000.0,
    ]
    .into_iter()
    .enumerate()
    {
        rows.push(level(&sc, e, n, 7 + i as u64));
    }
    println!(
        "electrons  peak DN  found  RMS px  sigma px  NEES (2 dof)  with the {} px floor",
        sc.evaluation.centroid_sigma_px
    );
    for r in &rows {
        println!(
            "{:9.0}  {:7.1}  {:5}  {:6.4}  {:8.4}  {:12.2}  {:19.2}",
            r.electrons, r.peak_dn, r.found, r.rms_px, r.sigma_px, r.nees, r.nees_with_floor
        );
    }
    let dimmest = &rows[0];
    let brightest = &rows[rows.len() - 1];
    assert!(
        dimmest.sigma_px > 2.0 * brightest.sigma_px,
        "the sigma does not follow the light: {:.4} px dim, {:.4} px saturated",
        dimmest.sigma_px,
        brightest.sigma_px
    );
    for r in &rows {
        assert!(
            r.found * 10 >= n * 9,
            "{} e-: found in {} of {n} frames",
            r.electrons,
            r.found
        );
        // 2 degrees of freedom: NEES 2 when the sigma is right. The 3D bound of 2 to 4
        // (3 when right) is, per axis pair, 4/3 to 8/3.
        assert!(
            (4.0 / 3.0..=8.0 / 3.0).contains(&r.nees),
            "{} e- (peak {:.0} DN): NEES {:.2} (RMS {:.4} px, sigma {:.4} px)",
            r.electrons,
            r.peak_dn,
            r.nees,
            r.rms_px,
            r.sigma_px
        );
    }
}

//! Camera poses refined from a flight (bundle adjustment with the pattern as the room's
//! anchor), on synthetic sightings with known truth.

mod common;

use fisheye_mocap::calib::refine::{refine, Anchor, RefineError, RefineParams, Sighting};
use fisheye_mocap::camera::{Camera, Lens, LensModel};
use fisheye_mocap::geometry::rotation::exp_so3;
use fisheye_mocap::geometry::{CameraPose, Pixel, RoomPoint};
use nalgebra::{Matrix3, Rotation3, Vector3};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, StandardNormal};

/// A camera at `c` looking at `target`, image down along room -Z as far as it can.
fn looking_at(c: Vector3<f64>, target: Vector3<f64>) -> CameraPose {
    let z = (target - c).normalize();
    let down = Vector3::new(0.0, 0.0, -1.0);
    let y = (down - z * down.dot(&z)).normalize();
    let x = y.cross(&z);
    let r = Rotation3::from_matrix_unchecked(Matrix3::from_columns(&[x, y, z]));
    CameraPose::new(r, RoomPoint(c))
}

fn noisy(cam: &Camera, p: &Vector3<f64>, sigma: f64, rng: &mut ChaCha8Rng) -> Option<Pixel> {
    let px = cam.project_room(&RoomPoint(*p))?;
    let n: [f64; 2] = [StandardNormal.sample(rng), StandardNormal.sample(rng)];
    let q = Pixel::new(px.u + sigma * n[0], px.v + sigma * n[1]);
    cam.in_image(&q).then_some(q)
}

/// The pattern lights are averaged over many frames.
const ANCHOR_SIGMA: f64 = 0.003;

struct Setup {
    truth: Vec<Camera>,
    anchors: Vec<Anchor>,
    sightings: Vec<Vec<Sighting>>,
}

fn setup(n_cams: usize, n_points: usize, rng: &mut ChaCha8Rng) -> Setup {
    let lens: Lens = common::kb_lens().into();
    let centres = [
        Vector3::new(-3.0, 0.4, 1.0),
        Vector3::new(0.1, -4.8, 1.0),
        Vector3::new(3.0, 2.0, 2.8),
        Vector3::new(-3.0, 2.0, 2.8),
    ];
    let truth: Vec<Camera> = centres[..n_cams]
        .iter()
        .map(|c| {
            Camera::new(
                lens.clone(),
                800,
                800,
                looking_at(*c, Vector3::new(0.0, 0.0, 0.6)),
            )
            .unwrap()
        })
        .collect();
    // The pattern: 5 floor lights about 0.8 m across, seen at 0.05 px.
    let pattern = [
        Vector3::new(0.4, 0.0, 0.0),
        Vector3::new(0.0, 0.4, 0.0),
        Vector3::new(-0.4, 0.2, 0.0),
        Vector3::new(-0.4, -0.2, 0.0),
        Vector3::new(0.0, -0.4, 0.0),
    ];
    let mut anchors = Vec::new();
    for (j, cam) in truth.iter().enumerate() {
        for p in &pattern {
            if let Some(px) = noisy(cam, p, ANCHOR_SIGMA, rng) {
                anchors.push(Anchor {
                    camera: j,
                    pixel: px,
                    point: RoomPoint(*p),
                    sigma_px: ANCHOR_SIGMA.max(1e-4),
                });
            }
        }
    }
    // The flight: a spiral of 1 m diameter between 0.3 and 1.5 m.
    let sightings = (0..n_points)
        .map(|k| {
            let t = k as f64 / n_points as f64;
            let a = t * 12.0;
            let p = Vector3::new(0.5 * a.cos(), 0.5 * a.sin(), 0.3 + 1.2 * t);
            truth
                .iter()
                .enumerate()
                .filter_map(|(j, cam)| {
                    noisy(cam, &p, 0.05, rng).map(|pixel| Sighting { camera: j, pixel })
                })
                .collect()
        })
        .collect();
    Setup {
        truth,
        anchors,
        sightings,
    }
}

/// The truth moved by `deg` about a random axis and `m` in a random direction.
fn perturbed(truth: &[Camera], deg: f64, m: f64, rng: &mut ChaCha8Rng) -> Vec<Camera> {
    truth
        .iter()
        .map(|c| {
            let axis = Vector3::new(
                rng.random::<f64>() - 0.5,
                rng.random::<f64>() - 0.5,
                rng.random::<f64>() - 0.5,
            )
            .normalize();
            let dir = Vector3::new(
                rng.random::<f64>() - 0.5,
                rng.random::<f64>() - 0.5,
                rng.random::<f64>() - 0.5,
            )
            .normalize();
            let pose = CameraPose::new(
                exp_so3(&(axis * deg.to_radians())) * c.pose.rot_cam_to_room,
                RoomPoint(c.pose.centre.0 + dir * m),
            );
            Camera::new(c.lens.clone(), c.width, c.height, pose).unwrap()
        })
        .collect()
}

#[test]
fn poses_perturbed_by_a_degree_and_2_cm_come_back() {
    for n_cams in [2, 4] {
        let mut rng = ChaCha8Rng::seed_from_u64(11 + n_cams as u64);
        let s = setup(n_cams, 600, &mut rng);
        let start = perturbed(&s.truth, 1.0, 0.02, &mut rng);
        let r = refine(&start, &s.anchors, &s.sightings, &RefineParams::default()).unwrap();
        assert_eq!(r.points, 600);
        for (j, (got, want)) in r.poses.iter().zip(&s.truth).enumerate() {
            let (dp, da) = got.difference(&want.pose);
            assert!(
                dp < 3e-3 && da.to_degrees() < 0.02,
                "{n_cams} cameras, camera {j}: {:.2} mm, {:.4} deg from the truth",
                dp * 1e3,
                da.to_degrees()
            );
            // The change is reported, and the sigmas are honest to a factor of 4.
            let c = &r.cameras[j];
            assert!(c.turned_deg > 0.9 && c.turned_deg < 1.1, "{c:?}");
            let sig = Vector3::from(c.sigma_position_m).norm();
            assert!(dp < 4.0 * sig.max(1e-4), "{dp} m against sigma {sig} m");
        }
        // The flight rays agree again: about the noise (0.05 px at 254 px/rad is 0.2 mrad).
        assert!(
            r.flight_rms_before_rad > 10.0 * r.flight_rms_after_rad,
            "{r:?}"
        );
        assert!(r.flight_rms_after_rad < 4e-4, "{r:?}");
        assert_eq!(r.outliers, r.outliers.min(r.rays / 50));
    }
}

#[test]
fn outlier_sightings_do_not_pull_the_poses() {
    let mut rng = ChaCha8Rng::seed_from_u64(3);
    let mut s = setup(2, 400, &mut rng);
    // One sighting in ten is a reflection 15 px away.
    for (k, obs) in s.sightings.iter_mut().enumerate() {
        if k % 10 == 0 {
            if let Some(o) = obs.first_mut() {
                o.pixel = Pixel::new(o.pixel.u + 15.0, o.pixel.v - 9.0);
            }
        }
    }
    let start = perturbed(&s.truth, 0.5, 0.01, &mut rng);
    let r = refine(&start, &s.anchors, &s.sightings, &RefineParams::default()).unwrap();
    for (got, want) in r.poses.iter().zip(&s.truth) {
        let (dp, da) = got.difference(&want.pose);
        assert!(
            dp < 3e-3 && da.to_degrees() < 0.02,
            "{dp} m, {} deg",
            da.to_degrees()
        );
    }
    assert!(r.outliers >= 40, "{} outliers flagged", r.outliers);
}

#[test]
fn a_camera_without_the_pattern_is_refused() {
    let mut rng = ChaCha8Rng::seed_from_u64(5);
    let s = setup(2, 100, &mut rng);
    let anchors: Vec<Anchor> = s
        .anchors
        .iter()
        .filter(|a| a.camera == 0)
        .copied()
        .collect();
    let err = refine(&s.truth, &anchors, &s.sightings, &RefineParams::default()).unwrap_err();
    assert_eq!(
        err,
        RefineError::TooFewAnchors {
            camera: 1,
            found: 0
        }
    );
    let few: Vec<Vec<Sighting>> = s.sightings[..5].to_vec();
    let err = refine(&s.truth, &s.anchors, &few, &RefineParams::default()).unwrap_err();
    assert!(matches!(err, RefineError::TooFewSightings { found: 5, .. }));
    let _ = s.truth[0].lens.intrinsics();
}

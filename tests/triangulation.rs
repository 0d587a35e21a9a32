//! Triangulation: Monte Carlo check that the reported covariance matches the scatter, and
//! the weighted solution against the seed's unweighted one.

mod common;

use fisheye_mocap::fusion::{nearest_point_seed, triangulate, Ray, TriangulationParams};
use fisheye_mocap::geometry::{RoomDir, RoomPoint};
use nalgebra::{Matrix3, Vector3};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;

fn cameras() -> Vec<(Vector3<f64>, f64)> {
    // Centres and angular sigmas: two near walls, one far corner with a noisier camera.
    vec![
        (Vector3::new(-3.1468, 0.4497, 1.0), 4e-4),
        (Vector3::new(0.1286, -4.8495, 1.0), 4e-4),
        (Vector3::new(5.5, 4.0, 2.8), 8e-4),
    ]
}

fn noisy_rays(
    rng: &mut ChaCha8Rng,
    truth: &Vector3<f64>,
    cams: &[(Vector3<f64>, f64)],
) -> Vec<Ray> {
    cams.iter()
        .map(|(c, s)| {
            let d = (truth - c).normalize();
            Ray {
                origin: RoomPoint(*c),
                dir: RoomDir::new_normalize(common::perturb(rng, &d, *s)).unwrap(),
                sigma: *s,
            }
        })
        .collect()
}

fn check_covariance(cams: &[(Vector3<f64>, f64)], truth: Vector3<f64>, seed: u64) -> (f64, f64) {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let n = 20_000;
    let params = TriangulationParams::default();
    let mut errs = Vec::with_capacity(n);
    let mut reported = Matrix3::zeros();
    let mut seed_se = 0.0;
    for _ in 0..n {
        let rays = noisy_rays(&mut rng, &truth, cams);
        let fix = triangulate(&rays, &params).unwrap();
        errs.push(fix.position.0 - truth);
        reported += fix.covariance;
        seed_se += (nearest_point_seed(&rays).unwrap().0 - truth).norm_squared();
    }
    let reported = reported / n as f64;
    let mean = errs.iter().fold(Vector3::zeros(), |s, e| s + e) / n as f64;
    let emp = errs.iter().fold(Matrix3::zeros(), |s, e| {
        s + (e - mean) * (e - mean).transpose()
    }) / (n - 1) as f64;
    // Whiten the empirical covariance by the reported one: eigenvalues should be 1.
    let l = reported.cholesky().unwrap().l();
    let li = l.try_inverse().unwrap();
    let w = li * emp * li.transpose();
    let eig = w.symmetric_eigenvalues();
    for e in eig.iter() {
        assert!(
            (0.9..1.1).contains(e),
            "empirical/reported covariance eigenvalue {e} (all: {eig:?})"
        );
    }
    let ours = errs.iter().map(|e| e.norm_squared()).sum::<f64>() / n as f64;
    (ours.sqrt(), (seed_se / n as f64).sqrt())
}

#[test]
fn reported_covariance_matches_the_empirical_scatter_two_cameras() {
    let cams = &cameras()[..2];
    let (ours, seed) = check_covariance(cams, Vector3::new(0.2, -0.3, 1.2), 11);
    assert!(ours <= seed * 1.01, "ours {ours} seed {seed}");
}

#[test]
fn reported_covariance_matches_the_empirical_scatter_three_unequal_cameras() {
    let (ours, seed) = check_covariance(&cameras(), Vector3::new(-1.5, -2.0, 0.6), 12);
    println!(
        "RMS error: ours {:.3} mm, seed {:.3} mm",
        ours * 1e3,
        seed * 1e3
    );
    // With unequal ranges and noise the weighting pays.
    assert!(ours < seed * 0.97, "ours {ours} seed {seed}");
}

#[test]
fn covariance_grows_as_parallax_shrinks() {
    let p = Vector3::new(0.0, 0.0, 1.0);
    let sigma = 5e-4;
    let make = |half_angle_deg: f64| {
        let a = half_angle_deg.to_radians();
        let c1 = p + Vector3::new(-4.0 * a.cos(), -4.0 * a.sin(), 0.0);
        let c2 = p + Vector3::new(-4.0 * a.cos(), 4.0 * a.sin(), 0.0);
        let rays = [c1, c2].map(|c| Ray {
            origin: RoomPoint(c),
            dir: RoomDir::new_normalize(p - c).unwrap(),
            sigma,
        });
        triangulate(&rays, &TriangulationParams::default()).unwrap()
    };
    let wide = make(45.0);
    let narrow = make(5.0);
    // Along the baseline-normal axis (x here) the uncertainty is ~ 1/sin(parallax).
    assert!(narrow.covariance[(0, 0)] > 50.0 * wide.covariance[(0, 0)]);
    assert!((wide.parallax.to_degrees() - 90.0).abs() < 1e-9);
}

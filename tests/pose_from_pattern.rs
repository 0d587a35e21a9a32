//! Camera pose from the 5-light pattern: exact recovery without noise, the LM refinement
//! against the seed's P3P averaging with noise, identification through a fisheye lens.

mod common;

use fisheye_mocap::calib::pose::{
    self, p3p_average, refine, rotation_known_position, rotation_known_position_seed,
    AgreementTolerance,
};
use fisheye_mocap::calib::{IdentifyParams, LightPattern, PatternError};
use fisheye_mocap::camera::{Camera, LensModel};
use fisheye_mocap::geometry::rotation::rotation_angle;
use fisheye_mocap::geometry::{CamDir, CameraPose, RoomPoint};
use nalgebra::{Rotation3, Vector3};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

fn pattern() -> [RoomPoint; 5] {
    [
        RoomPoint::new(0.05, -0.30, 0.0),
        RoomPoint::new(0.40, -0.30, 0.0),
        RoomPoint::new(0.30, 0.35, 0.0),
        RoomPoint::new(-0.25, 0.30, 0.0),
        RoomPoint::new(-0.40, -0.30, 0.0),
    ]
}

/// A wall camera 2.5 to 4 m from the pattern, 0.8 to 2.5 m high, looking at a point near the
/// room centre with a random roll.
fn random_wall_pose<R: Rng>(rng: &mut R) -> CameraPose {
    let az: f64 = rng.random_range(-std::f64::consts::PI..std::f64::consts::PI);
    let dist: f64 = rng.random_range(2.5..4.0);
    let centre = Vector3::new(dist * az.cos(), dist * az.sin(), rng.random_range(0.8..2.5));
    let target = Vector3::new(
        rng.random_range(-0.5..0.5),
        rng.random_range(-0.5..0.5),
        1.0,
    );
    let z = (target - centre).normalize();
    let up = Vector3::z();
    let x = z.cross(&up).normalize();
    let y = z.cross(&x);
    let look = Rotation3::from_matrix_unchecked(nalgebra::Matrix3::from_columns(&[x, y, z]));
    let roll = Rotation3::from_axis_angle(&Vector3::z_axis(), rng.random_range(-0.3..0.3));
    CameraPose::new(look * roll, RoomPoint(centre))
}

fn bearings(pose: &CameraPose, pts: &[RoomPoint]) -> Vec<CamDir> {
    pts.iter()
        .map(|p| CamDir::new_normalize(pose.room_to_cam(p).0).unwrap())
        .collect()
}

#[test]
fn every_method_recovers_random_poses_exactly_without_noise() {
    let mut rng = ChaCha8Rng::seed_from_u64(1);
    let pts = pattern();
    for _ in 0..200 {
        let truth = random_wall_pose(&mut rng);
        let b = bearings(&truth, &pts);
        let avg = p3p_average(&b, &pts, &AgreementTolerance::default()).unwrap();
        let (dp, da) = avg.difference(&truth);
        assert!(
            dp < 1e-8 && da < 1e-8,
            "p3p average off by {dp:e} m {da:e} rad"
        );
        let r = rotation_known_position(&b, &pts, &truth.centre).unwrap();
        assert!(rotation_angle(&(r.inverse() * truth.rot_cam_to_room)) < 1e-10);
        let est = refine(&avg, &b, &pts, 2e-4).unwrap();
        let (dp, da) = est.pose.difference(&truth);
        assert!(dp < 1e-9 && da < 1e-9, "LM off by {dp:e} m {da:e} rad");
    }
}

#[test]
fn with_noise_lm_beats_the_seed_averaging_and_its_covariance_is_honest() {
    let mut rng = ChaCha8Rng::seed_from_u64(2);
    let pts = pattern();
    let sigma = 5e-4; // rad per axis: about 0.13 px at 255 px/rad
    let n = 1000;
    let (mut se_avg, mut se_lm, mut se_kabsch, mut seed_orth) = (0.0, 0.0, 0.0, 0.0f64);
    let mut nees = 0.0;
    let (mut rot_avg, mut rot_lm, mut wins) = (0.0f64, 0.0f64, 0usize);
    for _ in 0..n {
        let truth = random_wall_pose(&mut rng);
        let b: Vec<CamDir> = bearings(&truth, &pts)
            .iter()
            .map(|d| common::perturb_dir(&mut rng, d, sigma))
            .collect();
        let avg = match p3p_average(&b, &pts, &AgreementTolerance::default()) {
            Ok(a) => a,
            Err(e) => panic!("{e}"),
        };
        let est = refine(&avg, &b, &pts, sigma).unwrap();
        se_avg += avg.difference(&truth).0.powi(2);
        rot_avg += avg.difference(&truth).1.powi(2);
        rot_lm += est.pose.difference(&truth).1.powi(2);
        if est.pose.difference(&truth).0 < avg.difference(&truth).0 {
            wins += 1;
        }
        let d = est.pose.centre.0 - truth.centre.0;
        se_lm += d.norm_squared();
        let pos_cov = est.covariance.fixed_view::<3, 3>(3, 3).into_owned();
        nees += d.dot(&(pos_cov.try_inverse().unwrap() * d));
        let r = rotation_known_position(&b, &pts, &truth.centre).unwrap();
        se_kabsch += rotation_angle(&(r.inverse() * truth.rot_cam_to_room)).powi(2);
        let m = rotation_known_position_seed(&b, &pts, &truth.centre).unwrap();
        seed_orth = seed_orth.max((m.transpose() * m - nalgebra::Matrix3::identity()).norm());
    }
    let rms_avg = (se_avg / n as f64).sqrt();
    let rms_lm = (se_lm / n as f64).sqrt();
    let rms_kabsch = (se_kabsch / n as f64).sqrt();
    println!(
        "position RMS: seed P3P average {:.2} mm, LM {:.2} mm; Kabsch rotation RMS {:.4} deg; seed pseudo-inverse orthogonality error up to {seed_orth:.2e}",
        rms_avg * 1e3,
        rms_lm * 1e3,
        rms_kabsch.to_degrees()
    );
    let (rot_avg, rot_lm) = ((rot_avg / n as f64).sqrt(), (rot_lm / n as f64).sqrt());
    println!(
        "rotation RMS: seed P3P average {:.4} deg, LM {:.4} deg; LM closer in {wins}/{n} trials",
        rot_avg.to_degrees(),
        rot_lm.to_degrees()
    );
    // LM is the maximum-likelihood pose: lower error in position and rotation, more often
    // than not. On a 5-light pattern the seed's average is already close to it (a few %).
    assert!(rms_lm < rms_avg, "LM {rms_lm} vs seed {rms_avg}");
    assert!(rot_lm < rot_avg, "LM {rot_lm} vs seed {rot_avg}");
    assert!(wins * 2 > n, "LM closer in only {wins}/{n}");
    // The seed's least-squares matrix is not a rotation once there is noise.
    assert!(seed_orth > 1e-4);
    // Mean NEES of a 3-dof position should be near 3.
    let mean_nees = nees / n as f64;
    assert!((2.4..3.6).contains(&mean_nees), "mean NEES {mean_nees}");
}

#[test]
fn pattern_lights_are_identified_through_a_fisheye_lens_from_any_wall() {
    let mut rng = ChaCha8Rng::seed_from_u64(3);
    let pattern = LightPattern::new(pattern()).unwrap();
    let lens = common::kb_lens();
    for _ in 0..200 {
        let pose = random_wall_pose(&mut rng);
        let cam = Camera::new(lens.into(), 800, 800, pose).unwrap();
        // What a user has: pixels, unprojected through the calibrated lens.
        let pixels: Vec<_> = pattern
            .lights()
            .iter()
            .map(|l| cam.project_room(l).unwrap())
            .collect();
        let mut perm: Vec<usize> = (0..5).collect();
        for i in (1..5).rev() {
            perm.swap(i, rng.random_range(0..=i));
        }
        let shuffled: Vec<CamDir> = perm
            .iter()
            .map(|&i| cam.lens.unproject(&pixels[i]).unwrap())
            .collect();
        let ids = pattern
            .identify(&shuffled, &IdentifyParams::default())
            .unwrap();
        for (k, &det) in ids.iter().enumerate() {
            assert_eq!(perm[det], k);
        }
        let ordered: Vec<CamDir> = ids.iter().map(|&i| shuffled[i]).collect();
        let est = p3p_average(&ordered, pattern.lights(), &AgreementTolerance::default()).unwrap();
        pose::check_reprojection(&est, &ordered, pattern.lights(), 1e-6).unwrap();
    }
}

#[test]
fn wrong_light_counts_and_ambiguous_patterns_are_refused() {
    let pattern = LightPattern::new(pattern()).unwrap();
    let truth = CameraPose::new(
        Rotation3::from_matrix_unchecked(nalgebra::Matrix3::new(
            1.0, 0.0, 0.0, 0.0, -1.0, 0.0, 0.0, 0.0, -1.0,
        )),
        RoomPoint::new(0.0, 0.0, 2.5),
    );
    let b = bearings(&truth, pattern.lights());
    let p = IdentifyParams::default();
    assert!(matches!(
        pattern.identify(&b[..4], &p),
        Err(PatternError::WrongLightCount { found: 4, .. })
    ));
    let mut six = b.clone();
    six.push(b[0]);
    assert!(matches!(
        pattern.identify(&six, &p),
        Err(PatternError::WrongLightCount { found: 6, .. })
    ));
    // A regular-ish shape with two vertices near 180 degrees.
    let flat = [
        RoomPoint::new(0.0, -0.3, 0.0),
        RoomPoint::new(0.4, -0.3, 0.0),
        RoomPoint::new(0.4, 0.3, 0.0),
        RoomPoint::new(0.0, 0.3, 0.0),
        RoomPoint::new(-0.4, 0.0, 0.0),
    ];
    let fb = bearings(&truth, &flat);
    assert!(matches!(
        pattern.identify(&fb, &p),
        Err(PatternError::AmbiguousIndex { .. }) | Err(PatternError::NoIndexLight { .. })
    ));
    // Lights too far apart around the view are refused rather than mis-sorted.
    let behind: Vec<CamDir> = [
        Vector3::new(1.0, 0.0, 0.1),
        Vector3::new(-1.0, 0.0, 0.1),
        Vector3::new(0.0, 1.0, 0.1),
        Vector3::new(0.0, -1.0, 0.1),
        Vector3::new(0.0, 0.0, 1.0),
    ]
    .iter()
    .map(|v| CamDir::new_normalize(*v).unwrap())
    .collect();
    assert!(matches!(
        pattern.identify(&behind, &p),
        Err(PatternError::TooWide { .. })
    ));
}

//! Intrinsic calibration end to end on rendered chessboards: renderer, the calib-targets corner
//! detector, the library's calibration, compared with the true lens.

use fisheye_mocap_sitl::intrinsics::calibrate_camera;
use fisheye_mocap_sitl::scenario::Scenario;
use rand::SeedableRng;

#[test]
fn rendered_boards_calibrate_the_true_lens_at_800_px() {
    let sc = Scenario::load(std::path::Path::new(concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/scenarios/paper.toml"
    )))
    .unwrap();
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(3);
    let (cal, check) = calibrate_camera(&sc.cameras[0], 800, 10, &mut rng).unwrap();
    println!("{check:?}");
    assert!(
        check.views >= 8,
        "boards found in only {} of 10 images",
        check.views
    );
    assert!(cal.rms_px < 0.15, "rms {}", cal.rms_px);
    assert!(
        check.focal_error_rel < 2e-3,
        "focal {}",
        check.focal_error_rel
    );
    assert!(
        check.principal_point_error_px < 0.5,
        "pp {}",
        check.principal_point_error_px
    );
    assert!(
        check.max_ray_error_deg < 0.05,
        "rays {}",
        check.max_ray_error_deg
    );
}

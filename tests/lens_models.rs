//! One generic set of checks run against every lens model: round trip over the whole field
//! of view, analytic Jacobian against finite differences, resolution scaling.

mod common;

use fisheye_mocap::camera::{Camera, Lens, LensModel};
use fisheye_mocap::geometry::{CamDir, CamPoint, CameraPose, RoomPoint};
use nalgebra::{Rotation3, Vector3};

fn grid(max_deg: f64) -> impl Iterator<Item = Vector3<f64>> {
    // 0.25 degree steps off axis, 2 degree steps around it.
    let n_theta = (max_deg / 0.25).round() as usize;
    (0..=n_theta).flat_map(move |i| {
        let th = (i as f64 * 0.25).min(max_deg).to_radians();
        (0..180).map(move |j| {
            let ph = (j as f64 * 2.0).to_radians();
            Vector3::new(th.sin() * ph.cos(), th.sin() * ph.sin(), th.cos())
        })
    })
}

#[test]
fn round_trip_is_exact_over_the_field_of_view() {
    for (lens, max_deg) in common::all_lenses() {
        assert!(
            lens.max_angle().to_degrees() >= max_deg,
            "{} valid only to {} deg",
            lens.name(),
            lens.max_angle().to_degrees()
        );
        let mut worst = 0.0f64;
        let mut count = 0;
        for d in grid(max_deg) {
            // Ranges do not matter for the direction; use several.
            let p = CamPoint(d * (0.3 + 4.0 * d.x.abs()));
            let px = lens
                .project(&p)
                .unwrap_or_else(|| panic!("{} cannot project {d:?}", lens.name()));
            let back = lens
                .unproject(&px)
                .unwrap_or_else(|| panic!("{} cannot unproject {px:?}", lens.name()));
            let truth = CamDir::new_normalize(d).unwrap();
            worst = worst.max(back.angle_to(&truth));
            count += 1;
        }
        assert!(count as f64 > 180.0 * max_deg / 0.25);
        assert!(
            worst < 1e-9,
            "{}: worst round-trip error {worst:e} rad",
            lens.name()
        );
    }
}

#[test]
fn jacobian_matches_finite_differences() {
    for (lens, max_deg) in common::all_lenses() {
        let mut worst = 0.0f64;
        for d in grid(max_deg - 0.5).step_by(37) {
            let p = d * 1.7;
            let (_, j) = lens.project_with_jacobian(&CamPoint(p)).unwrap();
            let h = 1e-6;
            for k in 0..3 {
                let mut e = Vector3::zeros();
                e[k] = h;
                let a = lens.project(&CamPoint(p + e)).unwrap();
                let b = lens.project(&CamPoint(p - e)).unwrap();
                let du = (a.u - b.u) / (2.0 * h);
                let dv = (a.v - b.v) / (2.0 * h);
                let scale = j.abs().max().max(1.0);
                worst = worst.max((du - j[(0, k)]).abs() / scale);
                worst = worst.max((dv - j[(1, k)]).abs() / scale);
            }
        }
        assert!(worst < 1e-6, "{}: Jacobian error {worst:e}", lens.name());
    }
}

#[test]
fn jacobian_is_finite_and_right_on_the_optical_axis() {
    for (lens, _) in common::all_lenses() {
        let f = lens.intrinsics();
        let p = Vector3::new(0.0, 0.0, 2.0);
        let (px, j) = lens.project_with_jacobian(&CamPoint(p)).unwrap();
        assert!((px.u - f.cx).abs() < 1e-12 && (px.v - f.cy).abs() < 1e-12);
        assert!(j.iter().all(|v| v.is_finite()));
        let h = 1e-6;
        for k in 0..3 {
            let mut e = Vector3::zeros();
            e[k] = h;
            let a = lens.project(&CamPoint(p + e)).unwrap();
            let b = lens.project(&CamPoint(p - e)).unwrap();
            let du = (a.u - b.u) / (2.0 * h);
            let dv = (a.v - b.v) / (2.0 * h);
            assert!((du - j[(0, k)]).abs() < 1e-5, "{} du/d{k}", lens.name());
            assert!((dv - j[(1, k)]).abs() < 1e-5, "{} dv/d{k}", lens.name());
        }
    }
}

#[test]
fn scaling_keeps_rays_through_the_same_sensor_position() {
    for (lens, max_deg) in common::all_lenses() {
        let cam = Camera::new(
            lens.clone(),
            2400,
            2400,
            CameraPose::new(Rotation3::identity(), RoomPoint::new(0.0, 0.0, 0.0)),
        )
        .unwrap();
        let small = cam.at_resolution(800, 800).unwrap();
        let s = 800.0 / 2400.0;
        for d in grid(max_deg).step_by(101) {
            let p = CamPoint(d);
            let big = lens.project(&p).unwrap();
            let lit = small.lens.project(&p).unwrap();
            // Pixel edges scale: (u + 1/2) s - 1/2.
            assert!((lit.u - ((big.u + 0.5) * s - 0.5)).abs() < 1e-9);
            assert!((lit.v - ((big.v + 0.5) * s - 0.5)).abs() < 1e-9);
        }
        assert!(matches!(
            small.lens,
            Lens::KannalaBrandt(_) | Lens::DoubleSphere(_) | Lens::RadTan(_)
        ));
        assert!(cam.at_resolution(0, 800).is_err());
    }
}

#[test]
fn lens_parameters_round_trip_through_toml_like_serde() {
    for (lens, _) in common::all_lenses() {
        let json = serde_json::to_string(&lens).unwrap();
        let back: Lens = serde_json::from_str(&json).unwrap();
        assert_eq!(back, lens);
    }
    // Invalid values are refused at load time, naming the field.
    let err = serde_json::from_str::<Lens>(
        r#"{"model":"kannala_brandt","fx":-1,"fy":1,"cx":0,"cy":0,"k":[0,0,0,0]}"#,
    )
    .unwrap_err();
    assert!(err.to_string().contains("fx"), "{err}");
    let unknown = serde_json::from_str::<Lens>(
        r#"{"model":"double_sphere","fx":1,"fy":1,"cx":0,"cy":0,"xi":0,"alpha":0.5,"k":1}"#,
    );
    assert!(unknown.is_err());
}

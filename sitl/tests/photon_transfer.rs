//! `calibrate noise`'s photon transfer against the harness's sensor model: the paper
//! scenario's cam1 looking at a static scene of lights of many brightnesses (PSF, photon shot
//! noise, read noise, 8-bit rounding, saturation) must give back the scenario's gain.

use fisheye_mocap::calib::noise::photon_transfer;
use fisheye_mocap::detect::Frame;
use fisheye_mocap_sitl::render::{LightInstance, Renderer};
use fisheye_mocap_sitl::scenario::Scenario;
use nalgebra::Vector3;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;

fn frames_of_a_static_scene(sc: &Scenario, n: usize) -> Vec<Frame> {
    let mut rng = ChaCha8Rng::seed_from_u64(11);
    let mut renderer = Renderer::new(sc.sensor, &mut rng);
    let cam = sc.cameras[0].camera_at(sc.cameras[0].resolution);
    // 80 lights 1.5 m away on a grid of directions, their fluxes spread over two decades so
    // that their halos cover the grey levels from the background to saturation.
    let lights: Vec<LightInstance> = (0..80)
        .map(|k| {
            let (i, j) = (f64::from(k % 10), f64::from(k / 10));
            let dir = Vector3::new((i - 4.5) * 0.12, (j - 3.5) * 0.12, 1.0).normalize();
            let p = cam.pose.centre.0 + cam.pose.rot_cam_to_room * (dir * 1.5);
            let flux = 2.0e4 * 10f64.powf(2.0 * f64::from(k) / 79.0);
            LightInstance::still(p, 0.02, flux)
        })
        .collect();
    (0..n)
        .map(|_| {
            let mut f = Frame::new();
            renderer.render(&cam, &lights, &mut rng, &mut f);
            f
        })
        .collect()
}

#[test]
fn the_scenario_gain_comes_back_from_rendered_frames() {
    let path = concat!(env!("CARGO_MANIFEST_DIR"), "/scenarios/paper.toml");
    let mut sc = Scenario::load(std::path::Path::new(path)).unwrap();
    for gain in [4.0, 1.0] {
        sc.sensor.gain_e_per_dn = gain;
        let pt = photon_transfer(&frames_of_a_static_scene(&sc, 24)).unwrap();
        println!(
            "gain {gain}: measured {:.3} +- {:.3} over {} levels ({:.1}-{:.1} DN), {} pixels, chi2/dof {:.2}",
            pt.gain_e_per_dn,
            pt.gain_sigma,
            pt.levels,
            pt.mean_range_dn.0,
            pt.mean_range_dn.1,
            pt.pixels,
            pt.chi2_per_dof
        );
        assert!(
            ((pt.gain_e_per_dn - gain) / gain).abs() < 0.06,
            "gain {gain}: measured {pt:?}"
        );
        // The error it claims holds the truth.
        assert!(
            (pt.gain_e_per_dn - gain).abs() < 4.0 * pt.gain_sigma,
            "gain {gain}: measured {pt:?}"
        );
    }
}

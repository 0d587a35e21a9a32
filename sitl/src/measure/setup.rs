//! What a run does once before it flies: the camera poses calibrated from rendered pattern
//! images by each method (the seed's P3P averaging, Kabsch with the position known, ours), the
//! static lights learned with the drone's light off, and the scene's lights per exposure.

use anyhow::Context;
use fisheye_mocap::calib::LightPattern;
use fisheye_mocap::camera::{Camera, Lens, LensModel};
use fisheye_mocap::detect::{static_lights, BlobDetector, DetectorParams, Frame};
use fisheye_mocap::geometry::CameraPose;
use nalgebra::Vector3;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use serde::Serialize;

use crate::render::{LightInstance, Renderer};
use crate::scenario::Scenario;

/// Pose errors of one camera for each method.
#[derive(Debug, Clone, Serialize)]
pub struct CameraCalibration {
    pub camera: String,
    /// Seed's P3P averaging: position error (m), orientation error (deg).
    pub seed_p3p_average: (f64, f64),
    /// Seed's second method as specified (pseudo-inverse): orientation error (deg) of its
    /// matrix's nearest rotation, and how far the matrix is from orthogonal (Frobenius).
    pub seed_pseudo_inverse_deg: f64,
    pub seed_pseudo_inverse_orthogonality: f64,
    /// Kabsch with the position known: orientation error (deg).
    pub kabsch_deg: f64,
    /// Ours (P3P + LM over all frames): position error (m), orientation error (deg).
    pub ours: (f64, f64),
    /// Ours: predicted one-sigma position (m, largest axis) and rotation (deg).
    pub ours_sigma: (f64, f64),
    /// RMS angular residual of ours, degrees.
    pub ours_rms_residual_deg: f64,
}

/// Calibration errors and the three estimated pose sets: seed's P3P averaging, Kabsch with the
/// position known, ours.
#[derive(Debug, Clone)]
pub struct Calibrated {
    pub report: Vec<CameraCalibration>,
    pub seed: Vec<CameraPose>,
    pub kabsch: Vec<CameraPose>,
    pub ours: Vec<CameraPose>,
}

/// The pipeline's lens of camera `i` at a square resolution: the calibrated (or, when asked,
/// true) lens given at the camera's `lens_resolution`, scaled.
pub fn pipeline_lens(sc: &Scenario, lenses: &[Lens], i: usize, side: u32) -> Lens {
    let s = f64::from(side) / f64::from(sc.cameras[i].lens_resolution);
    lenses[i].scaled(s, s)
}

/// The true lenses at their `lens_resolution` (for `--true-intrinsics`).
pub fn true_lenses(sc: &Scenario) -> Vec<Lens> {
    sc.cameras.iter().map(|c| c.lens.clone()).collect()
}

pub fn calibrate(
    sc: &Scenario,
    renderer: &mut Renderer,
    rng: &mut ChaCha8Rng,
    lenses: &[Lens],
) -> anyhow::Result<Calibrated> {
    use fisheye_mocap::calib::extrinsics;
    let pattern = LightPattern::from_lights_m(&sc.pattern.lights_m).context("pattern.lights_m")?;
    let lights = pattern_lights(sc);
    let mut det = extrinsics::pattern_detector();
    let (mut out, mut seed_poses, mut kabsch_poses, mut ours_poses) =
        (vec![], vec![], vec![], vec![]);
    let mut frame = Frame::new();
    for (ci, spec) in sc.cameras.iter().enumerate() {
        let cam = spec.camera_at(spec.pattern_resolution);
        let lens = pipeline_lens(sc, lenses, ci, spec.pattern_resolution);
        let truth = cam.pose;
        let sigma = sc.evaluation.centroid_sigma_px / lens.intrinsics().fx;
        let mut obs = Vec::new();
        for k in 0..sc.pattern.frames {
            renderer.render(&cam, &lights, rng, &mut frame);
            obs.push(extrinsics::observe(
                &format!("camera {} pattern frame {k}", spec.name),
                &frame,
                &lens,
                &pattern,
                &mut det,
            )?);
        }
        // The measured centre stands in for the truth here (the seed's second method).
        let (r, ours) = extrinsics::solve(&obs, &pattern, Some(truth.centre), sigma)?;
        let kp = r
            .known_position
            .as_ref()
            .ok_or_else(|| anyhow::anyhow!("known-position result missing"))?;
        let seed = r.seed_p3p_average;
        let deg = |p: &CameraPose| p.difference(&truth).1.to_degrees();
        out.push(CameraCalibration {
            camera: spec.name.clone(),
            seed_p3p_average: (seed.difference(&truth).0, deg(&seed)),
            seed_pseudo_inverse_deg: deg(&kp.seed_pseudo_inverse),
            seed_pseudo_inverse_orthogonality: kp.seed_orthogonality_error,
            kabsch_deg: deg(&kp.kabsch),
            ours: (ours.pose.difference(&truth).0, deg(&ours.pose)),
            ours_sigma: (
                ours.position_sigma().max(),
                ours.rotation_sigma().to_degrees(),
            ),
            ours_rms_residual_deg: ours.rms.to_degrees(),
        });
        seed_poses.push(seed);
        kabsch_poses.push(kp.kabsch);
        ours_poses.push(ours.pose);
    }
    Ok(Calibrated {
        report: out,
        seed: seed_poses,
        kabsch: kabsch_poses,
        ours: ours_poses,
    })
}

/// The pattern's five lights, lit.
pub fn pattern_lights(sc: &Scenario) -> Vec<LightInstance> {
    sc.pattern_points()
        .iter()
        .map(|p| LightInstance::still(p.0, sc.pattern.radius_m, sc.pattern.flux_e_at_1m))
        .collect()
}

/// The fixed lights of the flight: the pattern when it stays lit, and the scenario's extra
/// static lights.
pub fn flight_pattern_lights(sc: &Scenario) -> Vec<LightInstance> {
    let mut v: Vec<LightInstance> = if sc.pattern.lit_during_flight {
        pattern_lights(sc)
    } else {
        Vec::new()
    };
    v.extend(
        sc.disturbances
            .static_lights
            .iter()
            .map(|l| LightInstance::still(Vector3::from(l.position_m), l.radius_m, l.flux_e_at_1m)),
    );
    v
}

/// Every light of one exposure: the fixed ones, the drone's, and the drone's reflection in
/// the floor when the scenario has one.
pub fn scene_lights(
    sc: &Scenario,
    fixed: &[LightInstance],
    drone_start: Vector3<f64>,
    drone_end: Vector3<f64>,
) -> Vec<LightInstance> {
    scene_lights_of(sc, fixed, &[(drone_start, drone_end)])
}

/// [`scene_lights`] with several lights on the drone (a constellation), each `(start, end)`
/// of the exposure.
pub fn scene_lights_of(
    sc: &Scenario,
    fixed: &[LightInstance],
    drone: &[(Vector3<f64>, Vector3<f64>)],
) -> Vec<LightInstance> {
    let mut v = fixed.to_vec();
    for (start, end) in drone {
        let light = LightInstance {
            start: *start,
            end: *end,
            radius: sc.vehicle.light_radius_m,
            flux_e_at_1m: sc.vehicle.light_flux_e_at_1m,
        };
        let r = sc.disturbances.floor_reflectance;
        if r > 0.0 {
            let mirror = |p: Vector3<f64>| Vector3::new(p.x, p.y, -p.z);
            v.push(LightInstance {
                start: mirror(light.start),
                end: mirror(light.end),
                radius: light.radius,
                flux_e_at_1m: light.flux_e_at_1m * r,
            });
        }
        v.push(light);
    }
    v
}

/// What camera `i` sees of `lights` at `t`: all of them, or nothing while it is blacked out.
pub fn seen_by<'a>(
    sc: &Scenario,
    i: usize,
    t: f64,
    lights: &'a [LightInstance],
) -> &'a [LightInstance] {
    if sc.blacked_out(i, t) {
        &[]
    } else {
        lights
    }
}

/// Static lights learned per camera from three frames with the drone's light off.
pub fn learn_static_lights(
    cams: &[Camera],
    lights: &[LightInstance],
    renderer: &mut Renderer,
    rng: &mut ChaCha8Rng,
) -> Vec<Vec<fisheye_mocap::detect::StaticLight>> {
    let mut frame = Frame::new();
    cams.iter()
        .map(|cam| {
            let mut frames = Vec::new();
            for k in 0..3u64 {
                renderer.render(cam, lights, rng, &mut frame);
                frame.timestamp_us = k;
                frames.push(frame.clone());
            }
            let mut det = BlobDetector::new(DetectorParams::default());
            static_lights::learn(&frames, &mut det, None, 2.0)
        })
        .collect()
}

/// What a run does once before it flies, as a user would, and what the open-loop pass, the
/// closed loop and `record` then share: the camera poses from rendered pattern images, and
/// each camera's static lights learned from frames with the drone's light off.
#[derive(Debug, Clone)]
pub struct Setup {
    pub calibrated: Calibrated,
    pub statics: Vec<Vec<fisheye_mocap::detect::StaticLight>>,
}

/// Calibrates the camera poses and learns the static lights (deterministic for the scenario's
/// seed).
pub fn prepare(sc: &Scenario, lenses: &[Lens]) -> anyhow::Result<Setup> {
    let mut rng = ChaCha8Rng::seed_from_u64(sc.seed ^ 0x005e_700b);
    let mut renderer = Renderer::new(sc.sensor, &mut rng);
    let calibrated = calibrate(sc, &mut renderer, &mut rng, lenses)?;
    let track_cams: Vec<Camera> = sc.tracking_cameras();
    let statics = learn_static_lights(
        &track_cams,
        &flight_pattern_lights(sc),
        &mut renderer,
        &mut rng,
    );
    Ok(Setup {
        calibrated,
        statics,
    })
}

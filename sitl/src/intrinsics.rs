//! Intrinsic calibration of the scenario's cameras from rendered chessboards, as a user would:
//! boards held at several places and tilts across the field of view, rendered through the true
//! lens, corners found by the library's detector, the lens calibrated; only the result reaches
//! the pipeline.

use anyhow::Context;
use fisheye_mocap::calib::intrinsics::{self, BoardSpec, Calibration, ModelKind, View};
use fisheye_mocap::camera::{Lens, LensModel};
use fisheye_mocap::detect::Frame;
use nalgebra::{Isometry3, Rotation3, Translation3, UnitQuaternion, Vector3};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use serde::Serialize;

use crate::render::chessboard::{render_board, Board, RayTable};
use crate::scenario::{CameraSpec, Scenario};

/// The board the harness holds up: 9 x 6 inner corners of 60 mm.
pub const BOARD: Board = Board {
    cols: 9,
    rows: 6,
    square: 0.06,
    margin: 0.04,
};

/// How the calibrated lens compares with the truth.
#[derive(Debug, Clone, Serialize)]
pub struct IntrinsicsCheck {
    pub camera: String,
    pub resolution: u32,
    pub views: usize,
    pub rms_px: f64,
    pub focal_error_rel: f64,
    pub principal_point_error_px: f64,
    /// Largest angle between true and calibrated rays over the image, degrees.
    pub max_ray_error_deg: f64,
    pub images_dropped: usize,
}

/// The frames of a board session: `n` poses from the axis to 70 degrees off it.
pub fn board_frames(
    spec: &CameraSpec,
    side: u32,
    n: usize,
    rng: &mut ChaCha8Rng,
) -> Vec<(String, Frame)> {
    let cam = spec.camera_at(side);
    let table = RayTable::new(&cam);
    let (bw, bh) = BOARD.size();
    let mut out = Vec::new();
    for k in 0..n {
        let a = k as f64 * 2.3;
        let off = (70.0 * k as f64 / (n.max(2) - 1) as f64).to_radians();
        let dir = Vector3::new(a.cos() * off.sin(), a.sin() * off.sin(), off.cos());
        let dist = 0.45 + 0.05 * (k % 4) as f64;
        // The board faces the camera, tilted a little, turned about its normal.
        let face =
            Rotation3::rotation_between(&Vector3::z(), &dir).unwrap_or_else(Rotation3::identity);
        let tilt =
            Rotation3::from_euler_angles(0.35 * (1.7 * a).sin(), 0.3 * (1.3 * a).cos(), 0.4 * a);
        let r_cam = face * tilt;
        let centre_cam = dir * dist;
        // Board origin so that its centre is at `centre_cam`.
        let origin_cam = centre_cam - r_cam * Vector3::new(bw / 2.0, bh / 2.0, 0.0);
        let r_room = cam.pose.rot_cam_to_room * r_cam;
        let t_room = cam
            .pose
            .cam_to_room(&fisheye_mocap::geometry::CamPoint(origin_cam))
            .0;
        let iso = Isometry3::from_parts(
            Translation3::from(t_room),
            UnitQuaternion::from_rotation_matrix(&r_room),
        );
        let mut f = Frame::new();
        render_board(
            &cam,
            &table,
            &BOARD,
            &iso,
            (210.0, 25.0),
            2.0,
            3,
            rng,
            &mut f,
        );
        out.push((format!("{}-board{k:02}", spec.name), f));
    }
    out
}

/// Calibrates every camera of `sc` as the main run does: the scenario's
/// `calibration.chessboards` rendered boards each, at its lens resolution, deterministic for
/// its seed.
pub fn calibrate_all(sc: &Scenario) -> anyhow::Result<(Vec<Lens>, Vec<IntrinsicsCheck>)> {
    // One thread per camera (each with its own seeded generator, so the result does not
    // depend on the scheduling): the boards are the slowest part of a run.
    let results: Vec<anyhow::Result<(Calibration, IntrinsicsCheck)>> = std::thread::scope(|s| {
        let handles: Vec<_> = sc
            .cameras
            .iter()
            .enumerate()
            .map(|(i, c)| {
                s.spawn(move || {
                    let mut rng = ChaCha8Rng::seed_from_u64(sc.seed ^ 0xb0a4d ^ ((i as u64) << 32));
                    calibrate_camera(c, c.lens_resolution, sc.calibration.chessboards, &mut rng)
                })
            })
            .collect();
        handles
            .into_iter()
            .map(|h| {
                h.join()
                    .unwrap_or_else(|_| Err(anyhow::anyhow!("a calibration thread panicked")))
            })
            .collect()
    });
    let (mut lenses, mut checks) = (Vec::new(), Vec::new());
    for r in results {
        let (cal, check) = r?;
        lenses.push(cal.lens);
        checks.push(check);
    }
    Ok((lenses, checks))
}

/// Calibrates one camera from `n` rendered boards at `side` pixels.
pub fn calibrate_camera(
    spec: &CameraSpec,
    side: u32,
    n: usize,
    rng: &mut ChaCha8Rng,
) -> anyhow::Result<(Calibration, IntrinsicsCheck)> {
    let board = BoardSpec {
        cols: BOARD.cols,
        rows: BOARD.rows,
        square_m: BOARD.square,
    };
    let mut views: Vec<View> = Vec::new();
    for (name, f) in board_frames(spec, side, n, rng) {
        let img = fisheye_mocap::source::to_gray_image(&f);
        match intrinsics::detect_view(&name, &img, &board) {
            Ok(v) => views.push(v),
            Err(e) => tracing::warn!("{e}"),
        }
    }
    let cal = intrinsics::calibrate(&views, side, side, ModelKind::KannalaBrandt)
        .with_context(|| format!("camera {}: intrinsic calibration", spec.name))?;
    let truth = spec.camera_at(side).lens;
    let check = compare(&spec.name, side, &cal, &truth, views.len());
    Ok((cal, check))
}

fn compare(
    name: &str,
    side: u32,
    cal: &Calibration,
    truth: &Lens,
    views: usize,
) -> IntrinsicsCheck {
    let (t, c) = (truth.intrinsics(), cal.lens.intrinsics());
    let mut worst = 0.0f64;
    let step = (side / 40).max(1);
    for y in (0..side).step_by(step as usize) {
        for x in (0..side).step_by(step as usize) {
            let px = fisheye_mocap::geometry::Pixel::new(f64::from(x), f64::from(y));
            if let (Some(a), Some(b)) = (truth.unproject(&px), cal.lens.unproject(&px)) {
                // Only where the true lens images something within 95 degrees of the axis.
                if a.as_vector().z > (95f64).to_radians().cos() {
                    worst = worst.max(a.angle_to(&b));
                }
            }
        }
    }
    IntrinsicsCheck {
        camera: name.into(),
        resolution: side,
        views,
        rms_px: cal.rms_px,
        focal_error_rel: ((c.fx / t.fx - 1.0).abs()).max((c.fy / t.fy - 1.0).abs()),
        principal_point_error_px: (c.cx - t.cx).hypot(c.cy - t.cy),
        max_ray_error_deg: worst.to_degrees(),
        images_dropped: cal.images.iter().filter(|i| !i.used).count(),
    }
}

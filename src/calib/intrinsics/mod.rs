//! Lens intrinsics from chessboard images.
//!
//! Corners come from `calib-targets` (ChESS corners with the saddle-point refiner, labelled on a
//! grid), each view's board points are `(u s, v s, 0)` from its grid labels (a planar board's
//! labelling may turn between views: each view's pose absorbs it). Initialisation needs no guess:
//! the principal point starts at the image centre with no distortion, and the focal length is
//! swept over the range a lens of this image size can have; for each value every view's pose is
//! solved (P3P, then Levenberg-Marquardt on the angles) and the value with the smallest
//! reprojection error wins. Then a Levenberg-Marquardt bundle over the intrinsics and all board
//! poses minimises the pixel reprojection error with a Huber loss (iteratively reweighted);
//! views whose error stands out are reported and dropped, and the parameters' standard
//! deviations come from the final normal equations (Zhang, "A flexible new technique for camera
//! calibration", TPAMI 2000, for the bundle; Kannala and Brandt 2006 for the fisheye model).

use nalgebra::{DMatrix, Isometry3, Rotation3, Translation3, UnitQuaternion, Vector3};
use serde::{Deserialize, Serialize};

mod board;
mod bundle;

pub use board::{detect_view, BoardSpec, View};
use bundle::{bundle, Problem};

use super::p3p::p3p;
use super::pose;
use crate::camera::{DoubleSphere, Intrinsics, KannalaBrandt, Lens, LensModel, RadTan};
use crate::geometry::{CamDir, CamPoint, CameraPose, Pixel, RoomPoint};

/// Views whose RMS error exceeds this many times the median (and 1 px) are dropped.
const OUTLIER_FACTOR: f64 = 3.0;
/// Huber threshold, pixels.
const HUBER_PX: f64 = 1.0;
const MAX_ITER: usize = 100;
/// Residual given to a corner the lens cannot project, pixels.
const UNPROJECTABLE_PX: f64 = 100.0;

/// Lens models that can be calibrated.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum ModelKind {
    KannalaBrandt,
    DoubleSphere,
    PinholeRadtan,
}

impl std::str::FromStr for ModelKind {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        match s {
            "kannala_brandt" | "kb4" | "fisheye" => Ok(Self::KannalaBrandt),
            "double_sphere" | "ds" => Ok(Self::DoubleSphere),
            "pinhole_radtan" | "radtan" | "pinhole" => Ok(Self::PinholeRadtan),
            _ => Err(format!(
                "unknown lens model `{s}` (kannala_brandt, double_sphere, pinhole_radtan)"
            )),
        }
    }
}

impl ModelKind {
    pub fn param_names(self) -> &'static [&'static str] {
        match self {
            Self::KannalaBrandt => &["fx", "fy", "cx", "cy", "k1", "k2", "k3", "k4"],
            Self::DoubleSphere => &["fx", "fy", "cx", "cy", "xi", "alpha"],
            Self::PinholeRadtan => &["fx", "fy", "cx", "cy", "k1", "k2", "p1", "p2", "k3"],
        }
    }

    /// The lens from a parameter vector (the order of [`Self::param_names`]).
    pub fn lens(self, p: &[f64]) -> Option<Lens> {
        let i = Intrinsics {
            fx: p[0],
            fy: p[1],
            cx: p[2],
            cy: p[3],
        };
        match self {
            Self::KannalaBrandt => KannalaBrandt::new(i, [p[4], p[5], p[6], p[7]])
                .ok()
                .map(Lens::from),
            Self::DoubleSphere => DoubleSphere::new(i, p[4], p[5]).ok().map(Lens::from),
            Self::PinholeRadtan => RadTan::new(i, [p[4], p[5], p[6], p[7], p[8]])
                .ok()
                .map(Lens::from),
        }
    }

    fn initial(self, f: f64, cx: f64, cy: f64) -> Vec<f64> {
        match self {
            Self::KannalaBrandt => vec![f, f, cx, cy, 0.0, 0.0, 0.0, 0.0],
            Self::DoubleSphere => vec![f, f, cx, cy, 0.0, 0.5],
            Self::PinholeRadtan => vec![f, f, cx, cy, 0.0, 0.0, 0.0, 0.0, 0.0],
        }
    }
}

/// Why a calibration failed.
#[derive(Debug, thiserror::Error)]
pub enum IntrinsicsError {
    #[error("{image}: no chessboard found ({reason})")]
    NoBoard { image: String, reason: String },
    #[error(
        "{image}: {found} corners labelled, more than the {cols}x{rows} board has: wrong --board?"
    )]
    TooManyCorners {
        image: String,
        found: usize,
        cols: u32,
        rows: u32,
    },
    #[error("too few usable views: {usable} (at least {required})")]
    TooFewViews { usable: usize, required: usize },
    #[error("the initialisation found no focal length that fits the views")]
    NoInitialisation,
    #[error("the optimisation diverged")]
    Diverged,
}

/// A calibrated lens with its diagnostics.
#[derive(Debug, Clone, Serialize)]
pub struct Calibration {
    pub lens: Lens,
    pub width: u32,
    pub height: u32,
    pub rms_px: f64,
    /// Per image: name, corners, RMS error (px), used.
    pub images: Vec<ImageResult>,
    /// Parameter name, value, standard deviation.
    pub parameters: Vec<ParamStd>,
    /// Every corner used: pixel and residual (px), for the coverage and residual figures.
    #[serde(skip)]
    pub residuals: Vec<(Pixel, [f64; 2])>,
}

#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
pub struct ImageResult {
    pub image: String,
    pub corners: usize,
    pub rms_px: f64,
    pub used: bool,
}

#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
pub struct ParamStd {
    pub name: String,
    pub value: f64,
    pub std: f64,
}

fn pose_params(p: &CameraPose) -> [f64; 6] {
    let (r, t) = p.to_world_to_cam();
    let w = r.scaled_axis();
    [w.x, w.y, w.z, t.x, t.y, t.z]
}

fn iso(p: &[f64]) -> Isometry3<f64> {
    Isometry3::from_parts(
        Translation3::new(p[3], p[4], p[5]),
        UnitQuaternion::from_scaled_axis(Vector3::new(p[0], p[1], p[2])),
    )
}

/// Pose of one view for a lens, from P3P on three spread corners then LM on all the angles.
fn solve_view(lens: &Lens, v: &View) -> Option<(CameraPose, f64)> {
    let bearings: Vec<CamDir> = v
        .pixels
        .iter()
        .map(|p| lens.unproject(p))
        .collect::<Option<_>>()?;
    let pts: Vec<RoomPoint> = v.points.iter().map(|p| RoomPoint(*p)).collect();
    // Three spread corners: the first, the farthest from it, and the farthest from their line.
    let a = 0;
    let b = (0..pts.len()).max_by(|&i, &j| {
        (pts[i].0 - pts[a].0)
            .norm()
            .total_cmp(&(pts[j].0 - pts[a].0).norm())
    })?;
    let ab = pts[b].0 - pts[a].0;
    let c = (0..pts.len()).max_by(|&i, &j| {
        ab.cross(&(pts[i].0 - pts[a].0))
            .norm()
            .total_cmp(&ab.cross(&(pts[j].0 - pts[a].0)).norm())
    })?;
    let sols = p3p(
        &[bearings[a], bearings[b], bearings[c]],
        &[pts[a], pts[b], pts[c]],
    );
    let best = sols.into_iter().min_by(|x, y| {
        let e = |p: &CameraPose| {
            pose::angular_residuals(p, &bearings, &pts)
                .map(|r| r.iter().map(|v| v * v).sum::<f64>())
                .unwrap_or(f64::INFINITY)
        };
        e(x).total_cmp(&e(y))
    })?;
    let est = pose::refine(&best, &bearings, &pts, 1e-3).ok()?;
    let err = pixel_rms(lens, &est.pose, v);
    Some((est.pose, err))
}

fn pixel_rms(lens: &Lens, pose: &CameraPose, v: &View) -> f64 {
    let mut r = vec![0.0; 2 * v.pixels.len()];
    view_residuals(lens, &pose_params(pose), v, &mut r);
    (r.iter().map(|e| e * e).sum::<f64>() / v.pixels.len().max(1) as f64).sqrt()
}

/// Residuals (pixels) of one view for a lens and a pose `p` (world -> camera rotation vector
/// and translation), into `out`; a corner the lens cannot project gets [`UNPROJECTABLE_PX`].
fn view_residuals(lens: &Lens, p: &[f64], v: &View, out: &mut [f64]) {
    let t = iso(p);
    for (i, (px, pt)) in v.pixels.iter().zip(&v.points).enumerate() {
        let pc = t * nalgebra::Point3::from(*pt);
        let (du, dv) = match lens.project(&CamPoint(pc.coords)) {
            Some(q) => (q.u - px.u, q.v - px.v),
            None => (UNPROJECTABLE_PX, UNPROJECTABLE_PX),
        };
        out[2 * i] = du;
        out[2 * i + 1] = dv;
    }
}

/// Calibrates `kind` from the views of an image of `width x height`.
pub fn calibrate(
    views: &[View],
    width: u32,
    height: u32,
    kind: ModelKind,
) -> Result<Calibration, IntrinsicsError> {
    const MIN_VIEWS: usize = 3;
    if views.len() < MIN_VIEWS {
        return Err(IntrinsicsError::TooFewViews {
            usable: views.len(),
            required: MIN_VIEWS,
        });
    }
    let (cx, cy) = (
        (f64::from(width) - 1.0) / 2.0,
        (f64::from(height) - 1.0) / 2.0,
    );
    // Sweep the focal length: a fisheye maps 90 degrees to about the half-side; a pinhole has
    // a larger focal length.
    let half = f64::from(width.min(height)) / 2.0;
    let (lo, hi) = match kind {
        ModelKind::PinholeRadtan => (0.3 * half, 8.0 * half),
        _ => (0.2 * half, 2.0 * half),
    };
    let mut best: Option<(f64, f64)> = None;
    const STEPS: usize = 24;
    for s in 0..=STEPS {
        let f = lo * (hi / lo).powf(s as f64 / STEPS as f64);
        let Some(lens) = kind.lens(&kind.initial(f, cx, cy)) else {
            continue;
        };
        let errs: Vec<f64> = views
            .iter()
            .filter_map(|v| solve_view(&lens, v).map(|(_, e)| e))
            .collect();
        if errs.len() < MIN_VIEWS {
            continue;
        }
        let mut e = errs.clone();
        e.sort_by(|a, b| a.total_cmp(b));
        let med = e[e.len() / 2];
        if best.is_none_or(|(_, b)| med < b) {
            best = Some((f, med));
        }
    }
    let (f0, _) = best.ok_or(IntrinsicsError::NoInitialisation)?;
    let k0 = kind.initial(f0, cx, cy);
    let mut used: Vec<bool> = vec![true; views.len()];
    loop {
        let sel: Vec<&View> = views
            .iter()
            .zip(&used)
            .filter(|(_, u)| **u)
            .map(|(v, _)| v)
            .collect();
        if sel.len() < MIN_VIEWS {
            return Err(IntrinsicsError::TooFewViews {
                usable: sel.len(),
                required: MIN_VIEWS,
            });
        }
        let lens0 = kind.lens(&k0).ok_or(IntrinsicsError::NoInitialisation)?;
        let mut x = k0.clone();
        let mut offsets = Vec::new();
        let mut n_res = 0;
        for v in &sel {
            let (p, _) = solve_view(&lens0, v).ok_or(IntrinsicsError::NoInitialisation)?;
            x.extend_from_slice(&pose_params(&p));
            offsets.push(n_res);
            n_res += 2 * v.pixels.len();
        }
        let prob = Problem {
            kind,
            views: &sel,
            nk: k0.len(),
            offsets,
            n_res,
        };
        let (x, jtj) = bundle(&prob, x)?;
        let lens = kind.lens(&x[..prob.nk]).ok_or(IntrinsicsError::Diverged)?;
        let view_rms: Vec<f64> = sel
            .iter()
            .enumerate()
            .map(|(vi, v)| {
                let p = &x[prob.nk + 6 * vi..prob.nk + 6 * vi + 6];
                let t = iso(p);
                let pose = CameraPose::from_world_to_cam(
                    Rotation3::from(t.rotation),
                    t.translation.vector,
                );
                pixel_rms(&lens, &pose, v)
            })
            .collect();
        let mut sorted = view_rms.clone();
        sorted.sort_by(|a, b| a.total_cmp(b));
        let median = sorted[sorted.len() / 2];
        let limit = (OUTLIER_FACTOR * median).max(1.0);
        // Drop the worst outlier view, if any, and solve again.
        let worst = view_rms
            .iter()
            .enumerate()
            .max_by(|a, b| a.1.total_cmp(b.1))
            .map(|(i, e)| (i, *e));
        if let Some((i, e)) = worst {
            if e > limit && sel.len() > MIN_VIEWS {
                let global = views
                    .iter()
                    .enumerate()
                    .filter(|(k, _)| used[*k])
                    .nth(i)
                    .map(|(k, _)| k)
                    .unwrap_or(0);
                used[global] = false;
                continue;
            }
        }
        // Statistics.
        let r = prob.residuals(&x).ok_or(IntrinsicsError::Diverged)?;
        let dof = (r.len() as f64 - x.len() as f64).max(1.0);
        let sigma2 = r.norm_squared() / dof;
        let cov = jtj
            .try_inverse()
            .unwrap_or_else(|| DMatrix::from_element(x.len(), x.len(), f64::NAN));
        let parameters = kind
            .param_names()
            .iter()
            .enumerate()
            .map(|(i, n)| ParamStd {
                name: (*n).into(),
                value: x[i],
                std: (cov[(i, i)] * sigma2).max(0.0).sqrt(),
            })
            .collect();
        let mut residuals = Vec::new();
        for (vi, v) in sel.iter().enumerate() {
            let o = prob.offsets[vi];
            for (i, px) in v.pixels.iter().enumerate() {
                residuals.push((*px, [r[o + 2 * i], r[o + 2 * i + 1]]));
            }
        }
        let mut k = 0;
        let images = views
            .iter()
            .zip(&used)
            .map(|(v, u)| {
                let rms = if *u {
                    k += 1;
                    view_rms[k - 1]
                } else {
                    solve_view(&lens, v).map(|(_, e)| e).unwrap_or(f64::NAN)
                };
                ImageResult {
                    image: v.name.clone(),
                    corners: v.pixels.len(),
                    rms_px: rms,
                    used: *u,
                }
            })
            .collect();
        return Ok(Calibration {
            lens,
            width,
            height,
            rms_px: (r.norm_squared() / (r.len() as f64 / 2.0)).sqrt(),
            images,
            parameters,
            residuals,
        });
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Synthetic views of a 9x6 board through a known fisheye, with 0.05 px noise.
    #[test]
    fn recovers_a_known_fisheye_from_synthetic_corners() {
        use rand::SeedableRng;
        use rand_distr::{Distribution, Normal};
        let truth = KannalaBrandt::new(
            Intrinsics {
                fx: 743.0,
                fy: 742.6,
                cx: 1199.8,
                cy: 1200.6,
            },
            [0.012, -0.003, 0.0006, -0.00005],
        )
        .unwrap();
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(1);
        let noise = Normal::new(0.0, 0.05).unwrap();
        let mut views = Vec::new();
        for k in 0..10 {
            let a = k as f64 * 0.6;
            // 48 x 30 cm boards 0.35 to 0.6 m away, tilted, from the centre to 70 degrees off axis.
            let off = (k as f64 * 7.0).to_radians();
            let dir = Vector3::new(a.cos() * off.sin(), a.sin() * off.sin(), off.cos());
            let centre = dir * (0.35 + 0.03 * k as f64);
            let rot = Rotation3::from_euler_angles(0.5 * a.sin(), 0.4 * a.cos(), a)
                * Rotation3::rotation_between(&Vector3::z(), &dir)
                    .unwrap_or_else(Rotation3::identity);
            let mut pixels = Vec::new();
            let mut points = Vec::new();
            for j in 0..6 {
                for i in 0..9 {
                    let p =
                        Vector3::new(f64::from(i) * 0.06 - 0.24, f64::from(j) * 0.06 - 0.15, 0.0);
                    let c = centre + rot * p;
                    if let Some(px) = truth.project(&CamPoint(c)) {
                        pixels.push(Pixel::new(
                            px.u + noise.sample(&mut rng),
                            px.v + noise.sample(&mut rng),
                        ));
                        points.push(Vector3::new(f64::from(i) * 0.06, f64::from(j) * 0.06, 0.0));
                    }
                }
            }
            views.push(View {
                name: format!("v{k}"),
                pixels,
                points,
            });
        }
        let cal = calibrate(&views, 2400, 2400, ModelKind::KannalaBrandt).unwrap();
        let got = cal.lens.intrinsics();
        assert!(cal.rms_px < 0.08, "rms {}", cal.rms_px);
        assert!((got.fx / 743.0 - 1.0).abs() < 5e-4, "fx {}", got.fx);
        assert!(
            (got.cx - 1199.8).abs() < 0.3 && (got.cy - 1200.6).abs() < 0.3,
            "{got:?}"
        );
        assert!(cal.images.iter().all(|i| i.used));
        assert!(cal
            .parameters
            .iter()
            .all(|p| p.std.is_finite() && p.std > 0.0));
        // Too few views is refused.
        assert!(matches!(
            calibrate(&views[..2], 2400, 2400, ModelKind::KannalaBrandt),
            Err(IntrinsicsError::TooFewViews { .. })
        ));
    }
}

//! Camera poses refined from a flight: bundle adjustment over every camera pose and every
//! sighted light position, with the floor pattern fixing the room frame and its scale.
//!
//! The way commercial motion-capture systems refine with a wand: the drone's light, seen by
//! several cameras at once, is a point each of them must agree on. Unknowns: six per camera
//! (a rotation-vector correction applied in the room frame, and the centre) and three per
//! sighting. Residuals are angular, on the tangent plane of each measured ray (as the pattern
//! pose's), whitened by the ray's angular sigma (centroid sigma over the lens' local pixels per
//! radian), with Huber weights against outliers. The pattern lights, fixed at their surveyed
//! room positions, are observations of every camera that sees them; without them the problem
//! has a 7-dof gauge freedom (a similarity) and no answer.
//!
//! The solver is Levenberg-Marquardt on the normal equations reduced to the cameras by the
//! Schur complement of the point blocks (Triggs, McLauchlan, Hartley and Fitzgibbon, "Bundle
//! Adjustment: A Modern Synthesis", 2000, section 6.1), so its cost grows linearly with the
//! number of sightings. Jacobians are central differences of the residual, which is cheap.
//! The reported pose sigmas come from the inverse of the reduced system at the optimum.

use nalgebra::{Matrix3, Rotation3, SMatrix, Vector2, Vector3};
use serde::Serialize;

mod normal_equations;

use crate::camera::{Camera, LensModel};
use crate::geometry::math::tangent_basis;
use crate::geometry::rotation::exp_so3;
use crate::geometry::{CameraPose, Pixel, RoomPoint};

/// A pattern light of known room position, seen by a camera.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Anchor {
    pub camera: usize,
    pub pixel: Pixel,
    pub point: RoomPoint,
    /// Its centroid noise, pixels.
    pub sigma_px: f64,
}

/// One camera's sighting of the flying light.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Sighting {
    pub camera: usize,
    pub pixel: Pixel,
}

/// Settings of [`refine`].
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RefineParams {
    /// Centroid noise of the flight sightings, pixels.
    pub sigma_px: f64,
    /// Huber threshold, in sigmas.
    pub huber: f64,
    pub max_iterations: usize,
}

impl Default for RefineParams {
    fn default() -> Self {
        Self {
            sigma_px: 0.05,
            huber: 3.0,
            max_iterations: 60,
        }
    }
}

/// Why a refinement could not be made.
#[derive(Debug, thiserror::Error, PartialEq)]
pub enum RefineError {
    #[error("camera {camera} sees fewer than 3 pattern lights ({found}): the room frame is not fixed for it")]
    TooFewAnchors { camera: usize, found: usize },
    #[error(
        "only {found} sightings are seen by two cameras or more (at least {needed} are needed)"
    )]
    TooFewSightings { found: usize, needed: usize },
    #[error("the normal equations are singular: the cameras and sightings do not fix the poses")]
    Singular,
}

/// One camera's result.
#[derive(Debug, Clone, Copy, Serialize)]
pub struct CameraRefinement {
    /// How far the centre moved, metres, and how much the camera turned, degrees.
    pub moved_m: f64,
    pub turned_deg: f64,
    /// One-sigma position (metres, per axis) and rotation (degrees, largest axis) from the
    /// reduced system.
    pub sigma_position_m: [f64; 3],
    pub sigma_rotation_deg: f64,
}

/// The refinement.
#[derive(Debug, Clone)]
pub struct Refined {
    pub poses: Vec<CameraPose>,
    pub cameras: Vec<CameraRefinement>,
    /// Sightings of two cameras or more that went in, and the rays among them.
    pub points: usize,
    pub rays: usize,
    /// RMS angular residual of the flight rays, radians: with the starting poses (each point
    /// triangulated from them) and after.
    pub flight_rms_before_rad: f64,
    pub flight_rms_after_rad: f64,
    /// The same for the pattern lights.
    pub anchor_rms_before_rad: f64,
    pub anchor_rms_after_rad: f64,
    pub iterations: usize,
    /// Rays whose final residual is beyond the Huber threshold.
    pub outliers: usize,
}

/// One measured ray: unit direction in the camera frame, its tangent basis and its sigma.
#[derive(Debug, Clone, Copy)]
struct Meas {
    camera: usize,
    e1: Vector3<f64>,
    e2: Vector3<f64>,
    sigma: f64,
}

fn measure(cam: &Camera, camera: usize, px: &Pixel, sigma_px: f64) -> Option<Meas> {
    let d = cam.lens.unproject(px)?;
    let s = crate::camera::pixels_per_radian(&cam.lens, &d)?;
    let (e1, e2) = tangent_basis(d.as_vector());
    Some(Meas {
        camera,
        e1,
        e2,
        sigma: sigma_px / s,
    })
}

/// Pose state: the starting rotation, a correction, and the centre.
#[derive(Debug, Clone, Copy)]
struct PoseState {
    rot: Rotation3<f64>,
    centre: Vector3<f64>,
}

impl PoseState {
    fn moved(&self, d: &[f64]) -> PoseState {
        PoseState {
            rot: exp_so3(&Vector3::new(d[0], d[1], d[2])) * self.rot,
            centre: self.centre + Vector3::new(d[3], d[4], d[5]),
        }
    }
}

/// The whitened residual of a ray to a point.
fn residual(m: &Meas, pose: &PoseState, x: &Vector3<f64>) -> Vector2<f64> {
    let v = pose.rot.inverse_transform_vector(&(x - pose.centre));
    let n = v.norm();
    if n.is_nan() || n <= 0.0 {
        return Vector2::new(1e6, 1e6);
    }
    let d = v / n;
    Vector2::new(m.e1.dot(&d), m.e2.dot(&d)) / m.sigma
}

/// Its Jacobians by central differences: 2x6 in the pose, 2x3 in the point.
fn jacobians(
    m: &Meas,
    pose: &PoseState,
    x: &Vector3<f64>,
) -> (SMatrix<f64, 2, 6>, SMatrix<f64, 2, 3>) {
    const H: f64 = 1e-6;
    let mut a = SMatrix::<f64, 2, 6>::zeros();
    for k in 0..6 {
        let mut d = [0.0; 6];
        d[k] = H;
        let rp = residual(m, &pose.moved(&d), x);
        d[k] = -H;
        let rm = residual(m, &pose.moved(&d), x);
        a.set_column(k, &((rp - rm) / (2.0 * H)));
    }
    let mut b = SMatrix::<f64, 2, 3>::zeros();
    for k in 0..3 {
        let mut dx = Vector3::zeros();
        dx[k] = H;
        let rp = residual(m, pose, &(x + dx));
        let rm = residual(m, pose, &(x - dx));
        b.set_column(k, &((rp - rm) / (2.0 * H)));
    }
    (a, b)
}

fn huber_weight(r: &Vector2<f64>, k: f64) -> f64 {
    let n = r.norm();
    if n <= k {
        1.0
    } else {
        k / n
    }
}

fn huber_cost(r: &Vector2<f64>, k: f64) -> f64 {
    let n2 = r.norm_squared();
    let n = n2.sqrt();
    if n <= k {
        n2
    } else {
        2.0 * k * n - k * k
    }
}

/// Least-squares point nearest to rays (the starting points).
fn nearest_point(rays: &[(Vector3<f64>, Vector3<f64>)]) -> Option<Vector3<f64>> {
    let mut a = Matrix3::zeros();
    let mut b = Vector3::zeros();
    for (o, d) in rays {
        let p = Matrix3::identity() - d * d.transpose();
        a += p;
        b += p * o;
    }
    a.try_inverse().map(|ai| ai * b)
}

struct Problem {
    anchors: Vec<(Meas, Vector3<f64>)>,
    points: Vec<Vec<Meas>>,
    huber: f64,
}

impl Problem {
    fn cost(&self, poses: &[PoseState], xs: &[Vector3<f64>]) -> f64 {
        let mut c = 0.0;
        for (m, p) in &self.anchors {
            c += huber_cost(&residual(m, &poses[m.camera], p), self.huber);
        }
        for (ms, x) in self.points.iter().zip(xs) {
            for m in ms {
                c += huber_cost(&residual(m, &poses[m.camera], x), self.huber);
            }
        }
        c
    }

    fn rms(&self, poses: &[PoseState], xs: &[Vector3<f64>]) -> (f64, f64, usize) {
        let angle = |m: &Meas, r: Vector2<f64>| (r * m.sigma).norm_squared();
        let (mut a, mut na) = (0.0, 0usize);
        for (m, p) in &self.anchors {
            a += angle(m, residual(m, &poses[m.camera], p));
            na += 1;
        }
        let (mut f, mut nf, mut outliers) = (0.0, 0usize, 0usize);
        for (ms, x) in self.points.iter().zip(xs) {
            for m in ms {
                let r = residual(m, &poses[m.camera], x);
                outliers += usize::from(r.norm() > self.huber);
                f += angle(m, r);
                nf += 1;
            }
        }
        (
            (a / na.max(1) as f64).sqrt(),
            (f / nf.max(1) as f64).sqrt(),
            outliers,
        )
    }

    /// Each point moved to its best place for fixed poses (a few Gauss-Newton steps).
    fn settle_points(&self, poses: &[PoseState], xs: &mut [Vector3<f64>]) {
        for (ms, x) in self.points.iter().zip(xs.iter_mut()) {
            for _ in 0..5 {
                let mut v = Matrix3::zeros();
                let mut g = Vector3::zeros();
                for m in ms {
                    let r = residual(m, &poses[m.camera], x);
                    let (_, b) = jacobians(m, &poses[m.camera], x);
                    let w = huber_weight(&r, self.huber);
                    v += w * b.transpose() * b;
                    g += w * b.transpose() * r;
                }
                let Some(vi) = v.try_inverse() else { break };
                let step = vi * g;
                *x -= step;
                if step.norm() < 1e-9 {
                    break;
                }
            }
        }
    }
}

/// Refines `cameras`' poses from `sightings` (one list per instant: the cameras that saw the
/// light then) and the pattern `anchors`.
pub fn refine(
    cameras: &[Camera],
    anchors: &[Anchor],
    sightings: &[Vec<Sighting>],
    params: &RefineParams,
) -> Result<Refined, RefineError> {
    let n_cam = cameras.len();
    let mut anchor_meas = Vec::new();
    for a in anchors {
        if let Some(m) = cameras
            .get(a.camera)
            .and_then(|c| measure(c, a.camera, &a.pixel, a.sigma_px))
        {
            anchor_meas.push((m, a.point.0));
        }
    }
    for camera in 0..n_cam {
        let found = anchor_meas
            .iter()
            .filter(|(m, _)| m.camera == camera)
            .count();
        if found < 3 {
            return Err(RefineError::TooFewAnchors { camera, found });
        }
    }
    let mut poses: Vec<PoseState> = cameras
        .iter()
        .map(|c| PoseState {
            rot: c.pose.rot_cam_to_room,
            centre: c.pose.centre.0,
        })
        .collect();
    let mut points = Vec::new();
    let mut xs = Vec::new();
    for s in sightings {
        let mut ms = Vec::new();
        let mut rays = Vec::new();
        for o in s {
            let Some(cam) = cameras.get(o.camera) else {
                continue;
            };
            if ms.iter().any(|m: &Meas| m.camera == o.camera) {
                continue;
            }
            if let (Some(m), Some(d)) = (
                measure(cam, o.camera, &o.pixel, params.sigma_px),
                cam.lens.unproject(&o.pixel),
            ) {
                ms.push(m);
                rays.push((cam.pose.centre.0, cam.pose.rot_cam_to_room * d.as_vector()));
            }
        }
        if ms.len() < 2 {
            continue;
        }
        if let Some(x) = nearest_point(&rays) {
            points.push(ms);
            xs.push(x);
        }
    }
    let needed = 10;
    if points.len() < needed {
        return Err(RefineError::TooFewSightings {
            found: points.len(),
            needed,
        });
    }
    let problem = Problem {
        anchors: anchor_meas,
        points,
        huber: params.huber,
    };
    // The "before" residuals: each point at its best place for the starting poses.
    problem.settle_points(&poses, &mut xs);
    let (anchor_before, flight_before, _) = problem.rms(&poses, &xs);
    let start_poses = poses.clone();

    let dim = 6 * n_cam;
    let mut lambda = 1e-3;
    let mut cost = problem.cost(&poses, &xs);
    let mut iterations = 0;
    while iterations < params.max_iterations {
        iterations += 1;
        let ne = problem.normal_equations(&poses, &xs, dim);
        // Try steps with growing damping until one lowers the cost.
        let mut step = None;
        for _ in 0..16 {
            if let Some(st) = ne.solve(lambda) {
                let new_poses: Vec<PoseState> = poses
                    .iter()
                    .enumerate()
                    .map(|(j, p)| p.moved(&st.0[6 * j..6 * j + 6]))
                    .collect();
                let new_xs: Vec<Vector3<f64>> = xs.iter().zip(&st.1).map(|(x, d)| x + d).collect();
                let new_cost = problem.cost(&new_poses, &new_xs);
                if new_cost.is_finite() && new_cost <= cost {
                    step = Some((new_poses, new_xs, new_cost, st.0));
                    break;
                }
            }
            lambda *= 4.0;
        }
        let Some((new_poses, new_xs, new_cost, da)) = step else {
            break;
        };
        let gain = cost - new_cost;
        poses = new_poses;
        xs = new_xs;
        cost = new_cost;
        lambda = (lambda / 3.0).max(1e-12);
        let da_norm = da.iter().map(|v| v * v).sum::<f64>().sqrt();
        if gain <= 1e-12 * cost.max(1.0) || da_norm < 1e-12 {
            break;
        }
    }
    // The information of the poses at the optimum: the undamped reduced system.
    let info = problem
        .normal_equations(&poses, &xs, dim)
        .reduced(0.0)
        .ok_or(RefineError::Singular)?
        .0;
    let cov = info.try_inverse().ok_or(RefineError::Singular)?;
    let (anchor_after, flight_after, outliers) = problem.rms(&poses, &xs);
    let out_poses: Vec<CameraPose> = poses
        .iter()
        .map(|p| CameraPose::new(p.rot, RoomPoint(p.centre)))
        .collect();
    let cams = (0..n_cam)
        .map(|j| {
            let before = CameraPose::new(start_poses[j].rot, RoomPoint(start_poses[j].centre));
            let (moved_m, turned) = before.difference(&out_poses[j]);
            let o = 6 * j;
            let sig = |k: usize| cov[(o + k, o + k)].max(0.0).sqrt();
            CameraRefinement {
                moved_m,
                turned_deg: turned.to_degrees(),
                sigma_position_m: [sig(3), sig(4), sig(5)],
                sigma_rotation_deg: sig(0).max(sig(1)).max(sig(2)).to_degrees(),
            }
        })
        .collect();
    Ok(Refined {
        poses: out_poses,
        cameras: cams,
        points: problem.points.len(),
        rays: problem.points.iter().map(Vec::len).sum(),
        flight_rms_before_rad: flight_before,
        flight_rms_after_rad: flight_after,
        anchor_rms_before_rad: anchor_before,
        anchor_rms_after_rad: anchor_after,
        iterations,
        outliers,
    })
}

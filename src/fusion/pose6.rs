//! The pose of a rigid body of LEDs from the cameras' rays: position of the centre of gravity
//! and attitude, with the 6x6 covariance.
//!
//! * Start: weighted point-set registration of the body's LEDs onto their triangulated room
//!   positions, the closed form of Horn ("Closed-form solution of absolute orientation using
//!   orthonormal matrices", JOSA A 5(7), 1988) as Umeyama gives it with the reflection guard
//!   ("Least-squares estimation of transformation parameters between two point patterns",
//!   IEEE PAMI 13(4), 1991), without scale ([`register`]).
//! * Refinement: Levenberg-Marquardt (Marquardt, SIAM J. Appl. Math. 11(2), 1963) on the
//!   angular residuals of every ray against the LED it sees, each divided by the ray's own
//!   sigma ([`refine`]). The parameters are the centre of gravity in the room frame and a
//!   small rotation `theta` applied on the left (room frame): `R <- exp([theta]x) R`. With the
//!   residuals normalised the covariance of `(p, theta)` is `(J^T J)^-1`, inflated by the
//!   variance factor when the residuals exceed what their noise explains (as
//!   [`super::triangulate`] does). A single camera that sees four LEDs or more gives a pose
//!   alone (perspective-n-point refined the same way), weak along its line of sight, which its
//!   covariance says.
//!
//! Frames: the LEDs are in the body frame FRD from the centre of gravity; the rotation takes
//! body FRD vectors into the room frame (Z up). See docs/conventions.md.

use levenberg_marquardt::{LeastSquaresProblem, LevenbergMarquardt};
use nalgebra::{
    storage::Owned, DVector, Dyn, Matrix3, Matrix6, OMatrix, Rotation3, SVector, Vector3, Vector6,
    U6,
};

use super::triangulate::{variance_factor_inflation, Ray};
use crate::geometry::math::tangent_basis;
use crate::geometry::rotation::{exp_so3, skew};
use crate::geometry::RoomPoint;

/// One ray matched to the LED it sees.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LightRay {
    pub camera: usize,
    pub ray: Ray,
    /// Index of the LED in the constellation.
    pub light: usize,
}

/// A solved pose.
#[derive(Debug, Clone, PartialEq)]
pub struct Pose6 {
    /// The centre of gravity, room frame.
    pub position: RoomPoint,
    /// Body FRD -> room.
    pub body_to_room: Rotation3<f64>,
    /// Covariance of `(position, theta)`, `theta` the small rotation on the left in the room
    /// frame; m^2, m rad, rad^2.
    pub covariance: Matrix6<f64>,
    /// Chi-square of the normalised residuals, and its degrees of freedom.
    pub chi2: f64,
    pub dof: usize,
    /// Angular residual of each ray, radians, in the order given.
    pub residuals: Vec<f64>,
    /// Distinct LEDs and cameras in the solution.
    pub lights: usize,
    pub cameras: usize,
}

impl Pose6 {
    pub fn position_covariance(&self) -> Matrix3<f64> {
        self.covariance.fixed_view::<3, 3>(0, 0).into_owned()
    }

    pub fn attitude_covariance(&self) -> Matrix3<f64> {
        self.covariance.fixed_view::<3, 3>(3, 3).into_owned()
    }

    /// RMS angular residual, radians.
    pub fn rms_residual(&self) -> f64 {
        let s: f64 = self.residuals.iter().map(|r| r * r).sum();
        (s / self.residuals.len().max(1) as f64).sqrt()
    }
}

/// Why no pose was produced.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum PoseError {
    #[error("too few LEDs seen: {required} required, {actual} given")]
    TooFewLights { required: usize, actual: usize },
    #[error("too few rays: {required} required, {actual} given")]
    TooFewRays { required: usize, actual: usize },
    #[error("ray {ray} has invalid noise sigma {sigma}")]
    InvalidSigma { ray: usize, sigma: f64 },
    #[error("the LED of ray {ray} is behind its camera")]
    BehindCamera { ray: usize },
    #[error("ray {ray} misses its LED by {residual_deg:.4} deg (gate {gate_deg} deg)")]
    RaysMiss {
        ray: usize,
        residual_deg: f64,
        gate_deg: f64,
    },
    #[error("another labelling of the rays fits them and the prediction as well")]
    Ambiguous,
    #[error("the pose is not observable from these rays (singular normal equations)")]
    Singular,
    #[error("ray {ray} misses its LED by {sigmas:.1} of its sigmas (limit {limit}) and no other ray can be spared")]
    Inconsistent { ray: usize, sigmas: f64, limit: f64 },
}

/// LEDs needed for an attitude.
pub const MIN_LIGHTS: usize = 3;
/// Rays needed: 6 unknowns, 2 constraints per ray, and some redundancy to check them.
pub const MIN_RAYS: usize = 4;

/// The rotation `R` (body -> room) and translation `t` that best map the body points onto the
/// room points, `room_i ~ R body_i + t`, weighted (Horn / Umeyama without scale). `None` with
/// fewer than three points or all weight on a line.
pub fn register(
    body: &[Vector3<f64>],
    room: &[Vector3<f64>],
    weights: &[f64],
) -> Option<(Rotation3<f64>, Vector3<f64>)> {
    if body.len() < 3 || body.len() != room.len() || body.len() != weights.len() {
        return None;
    }
    let wsum: f64 = weights.iter().sum();
    if !(wsum.is_finite() && wsum > 0.0) {
        return None;
    }
    let mean = |pts: &[Vector3<f64>]| {
        pts.iter()
            .zip(weights)
            .fold(Vector3::zeros(), |a, (p, w)| a + p * *w)
            / wsum
    };
    let (mb, mr) = (mean(body), mean(room));
    let mut h = Matrix3::zeros();
    for ((b, r), w) in body.iter().zip(room).zip(weights) {
        h += (r - mr) * (b - mb).transpose() * *w;
    }
    let svd = h.svd(true, true);
    let (u, v_t) = (svd.u?, svd.v_t?);
    // Rank at least 2 (not all on a line).
    let mut sv: Vec<f64> = svd.singular_values.iter().copied().collect();
    sv.sort_by(|a, b| b.total_cmp(a));
    if sv[1].is_nan() || sv[1] <= 1e-12 * sv[0].max(1e-300) {
        return None;
    }
    let d = (u * v_t).determinant().signum();
    let r = u * Matrix3::from_diagonal(&Vector3::new(1.0, 1.0, d)) * v_t;
    let rot = Rotation3::from_matrix_unchecked(r);
    let t = mr - rot * mb;
    (t.iter().all(|x| x.is_finite())).then_some((rot, t))
}

/// The two normalised residuals of one ray and their Jacobian with respect to
/// `(p, theta)` at `theta = 0`, and its angle; `None` when the LED is behind the camera.
fn residual(
    lr: &LightRay,
    led: &Vector3<f64>,
    p: &Vector3<f64>,
    r: &Rotation3<f64>,
) -> Option<([f64; 2], [SVector<f64, 6>; 2], f64)> {
    let rb = r * led;
    let v = p + rb - lr.ray.origin.0;
    let d = lr.ray.dir.as_vector();
    let n = v.norm();
    if v.dot(d) <= 0.0 || n < 1e-9 {
        return None;
    }
    let u = v / n;
    let (e1, e2) = tangent_basis(d);
    let s = lr.ray.sigma;
    // du/dv = (I - u u^T) / |v|; dv/dp = I; dv/dtheta = -[R b]x.
    let du = (Matrix3::identity() - u * u.transpose()) / n;
    let dtheta = -skew(&rb);
    let mut jac = [SVector::<f64, 6>::zeros(); 2];
    let mut res = [0.0; 2];
    for (k, e) in [e1, e2].iter().enumerate() {
        res[k] = e.dot(&u) / s;
        let g = du.transpose() * e / s;
        let gt = dtheta.transpose() * g;
        jac[k] = SVector::<f64, 6>::new(g.x, g.y, g.z, gt.x, gt.y, gt.z);
    }
    let ang = v.cross(d).norm().atan2(v.dot(d));
    Some((res, jac, ang))
}

/// The least-squares problem of [`refine`]: parameters `(p, theta)` with the rotation
/// `exp([theta]x) R0`, linearised at `R0`.
struct BodyProblem<'a> {
    rays: &'a [LightRay],
    leds: &'a [Vector3<f64>],
    r0: Rotation3<f64>,
    params: Vector6<f64>,
}

impl BodyProblem<'_> {
    fn pose(&self) -> (Rotation3<f64>, Vector3<f64>) {
        let theta = self.params.fixed_rows::<3>(3).into_owned();
        (
            exp_so3(&theta) * self.r0,
            self.params.fixed_rows::<3>(0).into_owned(),
        )
    }
}

impl LeastSquaresProblem<f64, Dyn, U6> for BodyProblem<'_> {
    type ResidualStorage = Owned<f64, Dyn>;
    type JacobianStorage = Owned<f64, Dyn, U6>;
    type ParameterStorage = Owned<f64, U6>;

    fn set_params(&mut self, x: &Vector6<f64>) {
        self.params = *x;
    }

    fn params(&self) -> Vector6<f64> {
        self.params
    }

    fn residuals(&self) -> Option<DVector<f64>> {
        let (r, p) = self.pose();
        let mut out = DVector::zeros(2 * self.rays.len());
        for (i, lr) in self.rays.iter().enumerate() {
            let (res, _, _) = residual(lr, self.leds.get(lr.light)?, &p, &r)?;
            out[2 * i] = res[0];
            out[2 * i + 1] = res[1];
        }
        Some(out)
    }

    /// The left-perturbation Jacobian at the current rotation (exact at `theta = 0`, where
    /// [`refine`]'s last pass ends; close to it elsewhere).
    fn jacobian(&self) -> Option<OMatrix<f64, Dyn, U6>> {
        let (r, p) = self.pose();
        let mut j = OMatrix::<f64, Dyn, U6>::zeros(2 * self.rays.len());
        for (i, lr) in self.rays.iter().enumerate() {
            let (_, jac, _) = residual(lr, self.leds.get(lr.light)?, &p, &r)?;
            for (k, row) in jac.iter().enumerate() {
                j.row_mut(2 * i + k).copy_from(&row.transpose());
            }
        }
        Some(j)
    }
}

/// How many different LEDs the rays see.
fn distinct_lights(rays: &[LightRay]) -> usize {
    let mut lights: Vec<usize> = rays.iter().map(|r| r.light).collect();
    lights.sort_unstable();
    lights.dedup();
    lights.len()
}

/// Refines a pose from rays matched to the LEDs `leds` (body FRD, metres), starting at
/// `(rotation, position)`; refuses rays that miss their LED by more than `max_residual_deg`.
pub fn refine(
    rays: &[LightRay],
    leds: &[Vector3<f64>],
    start: (Rotation3<f64>, Vector3<f64>),
    max_residual_deg: f64,
) -> Result<Pose6, PoseError> {
    let lights = distinct_lights(rays);
    if lights < MIN_LIGHTS {
        return Err(PoseError::TooFewLights {
            required: MIN_LIGHTS,
            actual: lights,
        });
    }
    if rays.len() < MIN_RAYS {
        return Err(PoseError::TooFewRays {
            required: MIN_RAYS,
            actual: rays.len(),
        });
    }
    for (i, r) in rays.iter().enumerate() {
        if !(r.ray.sigma.is_finite() && r.ray.sigma > 0.0) {
            return Err(PoseError::InvalidSigma {
                ray: i,
                sigma: r.ray.sigma,
            });
        }
        if r.light >= leds.len() {
            return Err(PoseError::Singular);
        }
    }
    let (mut rot, mut p) = start;
    // Two passes: the second re-linearised at the first's result, where theta = 0.
    for _ in 0..2 {
        let problem = BodyProblem {
            rays,
            leds,
            r0: rot,
            params: Vector6::new(p.x, p.y, p.z, 0.0, 0.0, 0.0),
        };
        let (solved, report) = LevenbergMarquardt::new()
            .with_ftol(1e-14)
            .with_xtol(1e-14)
            .with_gtol(1e-14)
            .minimize(problem);
        if !report.objective_function.is_finite() {
            return Err(PoseError::Singular);
        }
        (rot, p) = solved.pose();
    }
    rot = Rotation3::from_matrix(rot.matrix());
    let mut a = Matrix6::zeros();
    let mut cost = 0.0;
    let mut residuals = Vec::with_capacity(rays.len());
    for (i, lr) in rays.iter().enumerate() {
        let (res, jac, ang) =
            residual(lr, &leds[lr.light], &p, &rot).ok_or(PoseError::BehindCamera { ray: i })?;
        for k in 0..2 {
            a += jac[k] * jac[k].transpose();
            cost += res[k] * res[k];
        }
        residuals.push(ang);
    }
    let info_inv = a.try_inverse().ok_or(PoseError::Singular)?;
    if !info_inv.iter().all(|v| v.is_finite()) || info_inv.diagonal().min() <= 0.0 {
        return Err(PoseError::Singular);
    }
    let gate = max_residual_deg.to_radians();
    if let Some((ray, r)) = residuals
        .iter()
        .enumerate()
        .max_by(|a, b| a.1.total_cmp(b.1))
    {
        if *r > gate {
            return Err(PoseError::RaysMiss {
                ray,
                residual_deg: r.to_degrees(),
                gate_deg: max_residual_deg,
            });
        }
    }
    let dof = 2 * rays.len() - 6;
    let inflation = variance_factor_inflation(cost / dof as f64, dof);
    let covariance = (info_inv + info_inv.transpose()) * (0.5 * inflation);
    let mut cams: Vec<usize> = rays.iter().map(|r| r.camera).collect();
    cams.sort_unstable();
    cams.dedup();
    Ok(Pose6 {
        position: RoomPoint(p),
        body_to_room: rot,
        covariance,
        chi2: cost,
        dof,
        residuals,
        lights,
        cameras: cams.len(),
    })
}

/// [`refine`], dropping the ray that fits worst while any misses its LED by more than
/// `outlier_sigma` of its own sigmas (two LEDs merged into one blob, a reflection, a stray
/// light labelled by mistake) or beyond `max_residual_deg`, as long as three LEDs and
/// [`MIN_RAYS`] rays remain; when none can be spared the pose is refused
/// ([`PoseError::Inconsistent`]): a wrong labelling fits three LEDs only this way, and a
/// filter fed it would follow it. Returns the pose and the number of rays dropped.
pub fn refine_rejecting(
    rays: &[LightRay],
    leds: &[Vector3<f64>],
    start: (Rotation3<f64>, Vector3<f64>),
    max_residual_deg: f64,
    outlier_sigma: f64,
) -> Result<(Pose6, usize), PoseError> {
    let mut kept = rays.to_vec();
    let mut start = start;
    let mut dropped = 0;
    loop {
        // The ray that fits worst, and by how many of its sigmas.
        let (worst, sigmas) = match refine(&kept, leds, start, max_residual_deg) {
            Ok(pose) => {
                let worst = pose
                    .residuals
                    .iter()
                    .zip(&kept)
                    .map(|(r, lr)| r / lr.ray.sigma)
                    .enumerate()
                    .max_by(|a, b| a.1.total_cmp(&b.1));
                match worst {
                    Some((i, z)) if z > outlier_sigma => {
                        start = (pose.body_to_room, pose.position.0);
                        (i, z)
                    }
                    _ => return Ok((pose, dropped)),
                }
            }
            Err(PoseError::RaysMiss {
                ray, residual_deg, ..
            }) => (ray, residual_deg.to_radians() / kept[ray].ray.sigma),
            Err(e) => return Err(e),
        };
        let mut rest = kept.clone();
        rest.remove(worst);
        if rest.len() < MIN_RAYS || distinct_lights(&rest) < MIN_LIGHTS {
            // Nothing left to drop and still a ray far beyond its noise: these labels are
            // wrong (or two LEDs merged with too few others to tell); no pose.
            return Err(PoseError::Inconsistent {
                ray: worst,
                sigmas,
                limit: outlier_sigma,
            });
        }
        kept = rest;
        dropped += 1;
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::geometry::rotation::rotation_angle;
    use crate::geometry::RoomDir;

    fn leds() -> Vec<Vector3<f64>> {
        vec![
            Vector3::new(0.12, 0.0, -0.02),
            Vector3::new(-0.05, 0.10, -0.02),
            Vector3::new(-0.07, -0.08, -0.03),
            Vector3::new(0.03, 0.02, -0.09),
        ]
    }

    fn cams() -> Vec<Vector3<f64>> {
        vec![
            Vector3::new(-3.0, 0.2, 1.0),
            Vector3::new(0.1, -4.0, 1.2),
            Vector3::new(2.5, 2.5, 2.0),
        ]
    }

    fn rays_of(rot: &Rotation3<f64>, p: &Vector3<f64>, sigma: f64) -> Vec<LightRay> {
        let mut out = Vec::new();
        for (c, o) in cams().iter().enumerate() {
            for (i, b) in leds().iter().enumerate() {
                let x = p + rot * b;
                out.push(LightRay {
                    camera: c,
                    ray: Ray {
                        origin: RoomPoint(*o),
                        dir: RoomDir::new_normalize(x - o).unwrap(),
                        sigma,
                    },
                    light: i,
                });
            }
        }
        out
    }

    #[test]
    fn registration_recovers_a_rigid_motion_and_refuses_a_mirror() {
        let rot = Rotation3::from_euler_angles(0.3, -0.2, 2.5);
        let t = Vector3::new(0.4, -0.3, 1.1);
        let body = leds();
        let room: Vec<_> = body.iter().map(|b| rot * b + t).collect();
        let (r, tt) = register(&body, &room, &[1.0; 4]).unwrap();
        assert!(
            rotation_angle(&(r * rot.inverse())) < 1e-12,
            "{}",
            rotation_angle(&(r * rot.inverse()))
        );
        assert!((tt - t).norm() < 1e-12);
        assert!((r.matrix().determinant() - 1.0).abs() < 1e-12);
        // Collinear points give no attitude.
        let line: Vec<_> = (0..3).map(|k| Vector3::x() * k as f64).collect();
        assert!(register(&line, &line, &[1.0; 3]).is_none());
    }

    #[test]
    fn refinement_converges_from_a_rough_start_with_an_honest_covariance() {
        let rot = Rotation3::from_euler_angles(0.1, 0.05, -1.2);
        let p = Vector3::new(0.2, 0.1, 1.0);
        let sigma = 2e-4;
        let clean = rays_of(&rot, &p, sigma);
        let start = (
            Rotation3::new(Vector3::new(0.05, -0.04, 0.1)) * rot,
            p + Vector3::repeat(0.02),
        );
        let pose = refine(&clean, &leds(), start, 0.5).unwrap();
        assert!((pose.position.0 - p).norm() < 1e-9);
        let angle = rotation_angle(&(pose.body_to_room * rot.inverse()));
        assert!(angle < 1e-9, "{angle}");
        assert_eq!((pose.lights, pose.cameras, pose.dof), (4, 3, 18));
        // Monte Carlo: the spread of the solutions matches the covariance (NEES about 6).
        use rand::SeedableRng;
        use rand_distr::{Distribution, StandardNormal};
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(5);
        let mut nees = 0.0;
        let n = 300;
        for _ in 0..n {
            let noisy: Vec<LightRay> = clean
                .iter()
                .map(|lr| {
                    let (e1, e2) = crate::geometry::math::tangent_basis(lr.ray.dir.as_vector());
                    let g =
                        |rng: &mut rand_chacha::ChaCha8Rng| -> f64 { StandardNormal.sample(rng) };
                    let d = lr.ray.dir.as_vector() + (e1 * g(&mut rng) + e2 * g(&mut rng)) * sigma;
                    LightRay {
                        ray: Ray {
                            dir: RoomDir::new_normalize(d).unwrap(),
                            ..lr.ray
                        },
                        ..*lr
                    }
                })
                .collect();
            let s = refine(&noisy, &leds(), (rot, p), 0.5).unwrap();
            let dp = s.position.0 - p;
            let dr = (s.body_to_room * rot.inverse()).scaled_axis();
            let e = Vector6::new(dp.x, dp.y, dp.z, dr.x, dr.y, dr.z);
            nees += e.dot(&(s.covariance.try_inverse().unwrap() * e));
        }
        let mean = nees / n as f64;
        assert!((4.8..7.2).contains(&mean), "mean NEES {mean}");
    }

    #[test]
    fn a_ray_through_two_merged_leds_is_dropped() {
        let rot = Rotation3::from_euler_angles(0.0, 0.0, 0.4);
        let p = Vector3::new(0.1, 0.0, 1.0);
        let mut rays = rays_of(&rot, &p, 1e-4);
        // Camera 0's ray of LED 0 passes between LEDs 0 and 1 (a merged blob).
        let mid = p + rot * ((leds()[0] + leds()[1]) * 0.5);
        rays[0].ray.dir = RoomDir::new_normalize(mid - rays[0].ray.origin.0).unwrap();
        let (pose, dropped) = refine_rejecting(&rays, &leds(), (rot, p), 5.0, 8.0).unwrap();
        assert_eq!(dropped, 1);
        assert!((pose.position.0 - p).norm() < 1e-9);
        // Without the rejection the pose is pulled off.
        let pulled = refine(&rays, &leds(), (rot, p), 5.0).unwrap();
        assert!((pulled.position.0 - p).norm() > 1e-3);
    }

    #[test]
    fn refusals_say_why() {
        let rot = Rotation3::identity();
        let p = Vector3::new(0.0, 0.0, 1.0);
        let rays = rays_of(&rot, &p, 1e-4);
        // Two LEDs only.
        let two: Vec<_> = rays.iter().filter(|r| r.light < 2).copied().collect();
        assert!(matches!(
            refine(&two, &leds(), (rot, p), 0.5),
            Err(PoseError::TooFewLights { actual: 2, .. })
        ));
        // A ray swapped to the wrong LED misses by far more than the gate.
        let mut wrong = rays.clone();
        wrong[0].light = 1;
        assert!(matches!(
            refine(&wrong, &leds(), (rot, p), 0.5),
            Err(PoseError::RaysMiss { .. })
        ));
    }
}

//! Camera pose from bearings of known room points: the seed method's two ways and ours.
//!
//! 1. [`p3p_average`]: the seed's way, P3P on three triplets of the five lights, keep the
//!    solution all triplets agree on, average them.
//! 2. [`rotation_known_position`] (Kabsch / Wahba through the SVD) and
//!    [`rotation_known_position_seed`] (the seed's pseudo-inverse, which is a least-squares
//!    matrix but not a rotation, kept for comparison): the camera centre is measured, only the
//!    rotation is estimated.
//! 3. [`refine`]: ours, Levenberg-Marquardt over all points minimising angular residuals,
//!    started from P3P, with the 6x6 pose covariance.

use levenberg_marquardt::{LeastSquaresProblem, LevenbergMarquardt};
use nalgebra::{
    storage::Owned, DMatrix, DVector, Dyn, Matrix3, Matrix6, OMatrix, Rotation3, Vector3, Vector6,
    U6,
};

use super::p3p::p3p;
use crate::geometry::math::tangent_basis;
use crate::geometry::rotation::{exp_so3, mean_rotation, nearest_rotation, skew};
use crate::geometry::{CamDir, CameraPose, RoomPoint};

/// Triplets of pattern lights used by the seed's averaging. The index light (0) and its
/// neighbours (4 and 1) are collinear, so that triplet is never used.
pub const SEED_TRIPLETS: [[usize; 3]; 3] = [[0, 2, 3], [1, 2, 4], [1, 3, 4]];

/// Why a pose could not be estimated.
#[derive(Debug, thiserror::Error, PartialEq)]
pub enum PoseError {
    #[error("insufficient correspondences: {required} required, {actual} given")]
    InsufficientCorrespondences { required: usize, actual: usize },
    #[error("{bearings} bearings but {points} points")]
    LengthMismatch { bearings: usize, points: usize },
    #[error("P3P found no solution for lights {triplet:?}")]
    NoP3pSolution { triplet: [usize; 3] },
    #[error("the P3P triplets disagree: their closest solutions are {position_m:.3} m and {angle_deg:.2} deg apart")]
    TripletsDisagree { position_m: f64, angle_deg: f64 },
    #[error(
        "reprojection residual {residual_deg:.4} deg of point {point} exceeds {tol_deg:.4} deg"
    )]
    ReprojectionTooLarge {
        point: usize,
        residual_deg: f64,
        tol_deg: f64,
    },
    #[error("the optimisation failed: {0}")]
    Optimisation(String),
}

/// Triplets must agree within these to be averaged. Single-triplet P3P is noisy (a few cm at
/// 0.5 mrad bearing noise on a 0.8 m pattern 3 m away), so the defaults are loose: they are
/// there to catch wrong correspondences, whose solutions are metres apart.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct AgreementTolerance {
    pub position_m: f64,
    pub angle_deg: f64,
}

impl Default for AgreementTolerance {
    fn default() -> Self {
        Self {
            position_m: 0.30,
            angle_deg: 5.0,
        }
    }
}

fn check_lengths(
    bearings: &[CamDir],
    points: &[RoomPoint],
    required: usize,
) -> Result<(), PoseError> {
    if bearings.len() != points.len() {
        return Err(PoseError::LengthMismatch {
            bearings: bearings.len(),
            points: points.len(),
        });
    }
    if bearings.len() < required {
        return Err(PoseError::InsufficientCorrespondences {
            required,
            actual: bearings.len(),
        });
    }
    Ok(())
}

/// Distance used to compare poses: metres plus radians (one radian weighs as one metre).
fn pose_distance(a: &CameraPose, b: &CameraPose) -> f64 {
    let (dp, da) = a.difference(b);
    dp + da
}

/// The seed's way: P3P on the three [`SEED_TRIPLETS`] of five pattern lights; the solution
/// of each triplet closest to the others' is kept and the three are averaged.
pub fn p3p_average(
    bearings: &[CamDir],
    points: &[RoomPoint],
    tol: &AgreementTolerance,
) -> Result<CameraPose, PoseError> {
    check_lengths(bearings, points, 5)?;
    let mut sets: Vec<Vec<CameraPose>> = Vec::with_capacity(3);
    for t in SEED_TRIPLETS {
        let s = p3p(
            &[bearings[t[0]], bearings[t[1]], bearings[t[2]]],
            &[points[t[0]], points[t[1]], points[t[2]]],
        );
        if s.is_empty() {
            return Err(PoseError::NoP3pSolution { triplet: t });
        }
        sets.push(s);
    }
    // The combination with the smallest total pairwise distance.
    let mut best: Option<(f64, [CameraPose; 3])> = None;
    for a in &sets[0] {
        for b in &sets[1] {
            for c in &sets[2] {
                let d = pose_distance(a, b) + pose_distance(a, c) + pose_distance(b, c);
                if best.as_ref().is_none_or(|(bd, _)| d < *bd) {
                    best = Some((d, [*a, *b, *c]));
                }
            }
        }
    }
    let Some((_, trio)) = best else {
        return Err(PoseError::NoP3pSolution {
            triplet: SEED_TRIPLETS[0],
        });
    };
    let (mut max_p, mut max_a) = (0.0f64, 0.0f64);
    for i in 0..3 {
        for j in (i + 1)..3 {
            let (dp, da) = trio[i].difference(&trio[j]);
            max_p = max_p.max(dp);
            max_a = max_a.max(da);
        }
    }
    if max_p > tol.position_m || max_a.to_degrees() > tol.angle_deg {
        return Err(PoseError::TripletsDisagree {
            position_m: max_p,
            angle_deg: max_a.to_degrees(),
        });
    }
    let centre = trio.iter().fold(Vector3::zeros(), |s, p| s + p.centre.0) / 3.0;
    let rots: Vec<Rotation3<f64>> = trio.iter().map(|p| p.rot_cam_to_room).collect();
    let rot = mean_rotation(&rots).unwrap_or(trio[0].rot_cam_to_room);
    Ok(CameraPose::new(rot, RoomPoint(centre)))
}

/// Unit directions from a known camera centre to the points, in the room frame.
fn room_directions(points: &[RoomPoint], centre: &RoomPoint) -> Vec<Vector3<f64>> {
    points
        .iter()
        .map(|p| {
            (p.0 - centre.0)
                .try_normalize(0.0)
                .unwrap_or_else(Vector3::zeros)
        })
        .collect()
}

/// Rotation camera -> room with the camera centre known: Wahba's problem, solved by the SVD of
/// `sum_i d_i b_i^T` (Kabsch), which always gives a proper rotation.
pub fn rotation_known_position(
    bearings: &[CamDir],
    points: &[RoomPoint],
    centre: &RoomPoint,
) -> Result<Rotation3<f64>, PoseError> {
    check_lengths(bearings, points, 2)?;
    let dirs = room_directions(points, centre);
    let h = bearings
        .iter()
        .zip(&dirs)
        .fold(Matrix3::zeros(), |s, (b, d)| {
            s + d * b.as_vector().transpose()
        });
    Ok(nearest_rotation(&h))
}

/// The seed's second method: `R = D B^+`, the unconstrained least-squares 3x3 matrix mapping
/// bearings `B` to room directions `D`. It is generally not a rotation; kept to compare.
pub fn rotation_known_position_seed(
    bearings: &[CamDir],
    points: &[RoomPoint],
    centre: &RoomPoint,
) -> Result<Matrix3<f64>, PoseError> {
    check_lengths(bearings, points, 3)?;
    let dirs = room_directions(points, centre);
    let n = bearings.len();
    let b = DMatrix::from_fn(3, n, |r, c| bearings[c].as_vector()[r]);
    let d = DMatrix::from_fn(3, n, |r, c| dirs[c][r]);
    let bbt = &b * b.transpose();
    let inv = bbt
        .try_inverse()
        .ok_or(PoseError::InsufficientCorrespondences {
            required: 3,
            actual: n,
        })?;
    let r = d * b.transpose() * inv;
    Ok(Matrix3::from_fn(|i, j| r[(i, j)]))
}

/// A refined pose with its uncertainty.
#[derive(Debug, Clone, PartialEq)]
pub struct PoseEstimate {
    pub pose: CameraPose,
    /// Covariance of `(rotation vector in the camera frame [rad], centre [m])`, 6x6: the
    /// rotation perturbation is `R = R_est * exp(w)`.
    pub covariance: Matrix6<f64>,
    /// Angular residual of each point, radians.
    pub residuals: Vec<f64>,
    /// RMS angular residual, radians.
    pub rms: f64,
}

impl PoseEstimate {
    /// One-sigma position uncertainty (metres) along room X, Y, Z.
    pub fn position_sigma(&self) -> Vector3<f64> {
        Vector3::new(
            self.covariance[(3, 3)].sqrt(),
            self.covariance[(4, 4)].sqrt(),
            self.covariance[(5, 5)].sqrt(),
        )
    }

    /// One-sigma rotation uncertainty (radians, largest axis).
    pub fn rotation_sigma(&self) -> f64 {
        let rot = self.covariance.fixed_view::<3, 3>(0, 0).into_owned();
        rot.symmetric_eigenvalues().max().max(0.0).sqrt()
    }
}

/// Angular residuals of a pose; `None` if a point coincides with the camera centre.
pub fn angular_residuals(
    pose: &CameraPose,
    bearings: &[CamDir],
    points: &[RoomPoint],
) -> Option<Vec<f64>> {
    bearings
        .iter()
        .zip(points)
        .map(|(b, p)| CamDir::new_normalize(pose.room_to_cam(p).0).map(|d| d.angle_to(b)))
        .collect()
}

/// The least-squares problem of [`refine`]: parameters `(w, C)` with `R = R0 exp(w)`.
struct PoseProblem<'a> {
    base: Rotation3<f64>,
    params: Vector6<f64>,
    bearings: &'a [CamDir],
    points: &'a [RoomPoint],
    /// Orthonormal basis of the plane perpendicular to each observed bearing.
    tangents: Vec<(Vector3<f64>, Vector3<f64>)>,
}

impl<'a> PoseProblem<'a> {
    /// The problem linearised at `pose` (`w = 0`).
    fn at(
        pose: &CameraPose,
        bearings: &'a [CamDir],
        points: &'a [RoomPoint],
        tangents: Vec<(Vector3<f64>, Vector3<f64>)>,
    ) -> Self {
        let c = pose.centre.0;
        Self {
            base: pose.rot_cam_to_room,
            params: Vector6::new(0.0, 0.0, 0.0, c.x, c.y, c.z),
            bearings,
            points,
            tangents,
        }
    }

    fn rotation(&self) -> Rotation3<f64> {
        self.base * exp_so3(&self.params.fixed_rows::<3>(0).into_owned())
    }
    fn centre(&self) -> Vector3<f64> {
        self.params.fixed_rows::<3>(3).into_owned()
    }
}

impl LeastSquaresProblem<f64, Dyn, U6> for PoseProblem<'_> {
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
        let r = self.rotation();
        let c = self.centre();
        let mut out = DVector::zeros(2 * self.points.len());
        for (i, p) in self.points.iter().enumerate() {
            let q = r.inverse_transform_vector(&(p.0 - c));
            let d = q.try_normalize(0.0)?;
            let (e1, e2) = self.tangents[i];
            out[2 * i] = e1.dot(&d);
            out[2 * i + 1] = e2.dot(&d);
        }
        Some(out)
    }

    fn jacobian(&self) -> Option<OMatrix<f64, Dyn, U6>> {
        let r = self.rotation();
        let c = self.centre();
        let rt = r.inverse().into_inner();
        let mut j = OMatrix::<f64, Dyn, U6>::zeros(2 * self.points.len());
        for (i, p) in self.points.iter().enumerate() {
            let q = rt * (p.0 - c);
            let n = q.norm();
            if n == 0.0 {
                return None;
            }
            let d = q / n;
            let dn = (Matrix3::identity() - d * d.transpose()) / n;
            // dq/dw = [q]x (right perturbation), dq/dC = -R^T.
            let dw = dn * skew(&q);
            let dc = dn * (-rt);
            let (e1, e2) = self.tangents[i];
            for (row, e) in [(2 * i, e1), (2 * i + 1, e2)] {
                let a = e.transpose() * dw;
                let b = e.transpose() * dc;
                for k in 0..3 {
                    j[(row, k)] = a[k];
                    j[(row, 3 + k)] = b[k];
                }
            }
        }
        let _ = self.bearings;
        Some(j)
    }
}

/// Ours: Levenberg-Marquardt over the pose minimising the angular residuals of all points,
/// started from `initial`. `sigma` is the angular noise of one bearing (radians, per axis);
/// the covariance is `sigma^2 (J^T J)^-1`, inflated by the residuals' variance factor when
/// they are larger than `sigma` predicts.
pub fn refine(
    initial: &CameraPose,
    bearings: &[CamDir],
    points: &[RoomPoint],
    sigma: f64,
) -> Result<PoseEstimate, PoseError> {
    check_lengths(bearings, points, 3)?;
    let tangents: Vec<_> = bearings
        .iter()
        .map(|b| tangent_basis(b.as_vector()))
        .collect();
    let mut pose = *initial;
    // Two passes: the second is re-linearised at the first's result, where w = 0.
    for _ in 0..2 {
        let problem = PoseProblem::at(&pose, bearings, points, tangents.clone());
        let (solved, report) = LevenbergMarquardt::new()
            .with_ftol(1e-15)
            .with_xtol(1e-15)
            .with_gtol(1e-15)
            .minimize(problem);
        if !report.objective_function.is_finite() {
            return Err(PoseError::Optimisation(format!("{:?}", report.termination)));
        }
        pose = CameraPose::new(solved.rotation(), RoomPoint(solved.centre()));
    }
    let problem = PoseProblem::at(&pose, bearings, points, tangents);
    let j = problem
        .jacobian()
        .ok_or_else(|| PoseError::Optimisation("a point is at the camera centre".into()))?;
    let jtj: Matrix6<f64> = j.transpose() * &j;
    let info_inv = jtj.try_inverse().ok_or_else(|| {
        PoseError::Optimisation("the pose is not observable from these points".into())
    })?;
    let residuals = angular_residuals(&pose, bearings, points)
        .ok_or_else(|| PoseError::Optimisation("a point is at the camera centre".into()))?;
    let sum_sq: f64 = residuals.iter().map(|r| r * r).sum();
    let rms = (sum_sq / residuals.len() as f64).sqrt();
    let dof = (2 * residuals.len()).saturating_sub(6);
    let variance_factor = if dof > 0 && sigma > 0.0 {
        (sum_sq / dof as f64) / (sigma * sigma)
    } else {
        1.0
    };
    let covariance = info_inv * (sigma * sigma * variance_factor.max(1.0));
    Ok(PoseEstimate {
        pose,
        covariance,
        residuals,
        rms,
    })
}

/// Checks that every angular residual is within `tol` radians.
pub fn check_reprojection(
    pose: &CameraPose,
    bearings: &[CamDir],
    points: &[RoomPoint],
    tol: f64,
) -> Result<(), PoseError> {
    let res = angular_residuals(pose, bearings, points)
        .ok_or_else(|| PoseError::Optimisation("a point is at the camera centre".into()))?;
    for (point, r) in res.iter().enumerate() {
        if *r > tol {
            return Err(PoseError::ReprojectionTooLarge {
                point,
                residual_deg: r.to_degrees(),
                tol_deg: tol.to_degrees(),
            });
        }
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn setup() -> (CameraPose, Vec<RoomPoint>, Vec<CamDir>) {
        let pose = CameraPose::new(
            Rotation3::from_euler_angles(-1.7, 0.05, 1.5),
            RoomPoint::new(-3.1, 0.4, 1.0),
        );
        let pts = vec![
            RoomPoint::new(0.05, -0.30, 0.0),
            RoomPoint::new(0.40, -0.30, 0.0),
            RoomPoint::new(0.30, 0.35, 0.0),
            RoomPoint::new(-0.25, 0.30, 0.0),
            RoomPoint::new(-0.40, -0.30, 0.0),
        ];
        let b = pts
            .iter()
            .map(|p| CamDir::new_normalize(pose.room_to_cam(p).0).unwrap())
            .collect();
        (pose, pts, b)
    }

    #[test]
    fn all_methods_are_exact_without_noise() {
        let (truth, pts, b) = setup();
        let avg = p3p_average(&b, &pts, &AgreementTolerance::default()).unwrap();
        let (dp, da) = avg.difference(&truth);
        assert!(dp < 1e-9 && da < 1e-9, "{dp} {da}");
        let r = rotation_known_position(&b, &pts, &truth.centre).unwrap();
        assert!(
            crate::geometry::rotation::rotation_angle(&(r.inverse() * truth.rot_cam_to_room))
                < 1e-12
        );
        let seed = rotation_known_position_seed(&b, &pts, &truth.centre).unwrap();
        assert!((seed - truth.rot_cam_to_room.matrix()).norm() < 1e-9);
        let start = CameraPose::new(
            truth.rot_cam_to_room * Rotation3::new(Vector3::new(0.01, -0.02, 0.01)),
            RoomPoint(truth.centre.0 + Vector3::new(0.03, -0.02, 0.05)),
        );
        let est = refine(&start, &b, &pts, 1e-4).unwrap();
        let (dp, da) = est.pose.difference(&truth);
        assert!(dp < 1e-9 && da < 1e-10, "{dp} {da}");
        assert!(est.rms < 1e-12);
        check_reprojection(&est.pose, &b, &pts, 1e-9).unwrap();
    }

    #[test]
    fn reprojection_check_and_input_errors() {
        let (truth, pts, b) = setup();
        let off = CameraPose::new(truth.rot_cam_to_room, RoomPoint::new(-3.0, 0.4, 1.0));
        assert!(matches!(
            check_reprojection(&off, &b, &pts, 1e-4),
            Err(PoseError::ReprojectionTooLarge { .. })
        ));
        assert_eq!(
            p3p_average(&b[..4], &pts[..4], &AgreementTolerance::default()),
            Err(PoseError::InsufficientCorrespondences {
                required: 5,
                actual: 4
            })
        );
        assert!(matches!(
            refine(&truth, &b[..3], &pts, 1e-3),
            Err(PoseError::LengthMismatch { .. })
        ));
    }
}

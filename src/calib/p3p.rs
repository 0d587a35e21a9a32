//! Perspective-three-point from bearing vectors.
//!
//! Ported from the description in Ding, Yang, Larsson, Olsson and Åström, "Revisiting the P3P
//! Problem", CVPR 2023. The unknown depths `lambda` along the three unit bearings `y_i` satisfy
//! `lambda_i^2 + lambda_j^2 - 2 lambda_i lambda_j (y_i . y_j) = |X_i - X_j|^2`; eliminating the
//! scale gives two homogeneous conics in `lambda`. Their four intersections lie on every
//! degenerate member of the conic pencil, found from the cubic `det(Q1 + s Q2) = 0` (always one
//! real root). The degenerate conic is split into its two lines through its adjugate (the
//! adjoint variant of the paper: `adj(C) = -p p^T` with `p` the lines' intersection), each line
//! is intersected with a conic (a quadratic), the depths are scaled, polished by Gauss-Newton,
//! and the pose follows from aligning the two triangles.
//!
//! Bearings may point anywhere (including behind a pinhole's image plane): only their
//! directions enter. All real solutions with positive depths are returned.

use nalgebra::{Matrix3, Vector3};

use crate::geometry::rotation::skew;
use crate::geometry::{CamDir, CameraPose, RoomPoint};

/// Gauss-Newton steps used to polish the depths.
const POLISH_STEPS: usize = 3;

/// All poses (camera -> room) consistent with three bearings of three room points; empty when
/// the points are collinear or no real solution exists.
pub fn p3p(bearings: &[CamDir; 3], points: &[RoomPoint; 3]) -> Vec<CameraPose> {
    let y = bearings.map(|b| *b.as_vector());
    let x = points.map(|p| p.0);
    let a12 = (x[0] - x[1]).norm_squared();
    let a13 = (x[0] - x[2]).norm_squared();
    let a23 = (x[1] - x[2]).norm_squared();
    let scale = a12.max(a13).max(a23);
    if !(scale.is_finite() && scale > 0.0) {
        return Vec::new();
    }
    // Collinear points have no unique pose.
    let area = (x[1] - x[0]).cross(&(x[2] - x[0])).norm();
    if area <= 1e-12 * scale {
        return Vec::new();
    }
    let b12 = y[0].dot(&y[1]);
    let b13 = y[0].dot(&y[2]);
    let b23 = y[1].dot(&y[2]);
    let m12 = Matrix3::new(1.0, -b12, 0.0, -b12, 1.0, 0.0, 0.0, 0.0, 0.0);
    let m13 = Matrix3::new(1.0, 0.0, -b13, 0.0, 0.0, 0.0, -b13, 0.0, 1.0);
    let m23 = Matrix3::new(0.0, 0.0, 0.0, 0.0, 1.0, -b23, 0.0, -b23, 1.0);
    // lambda^T Q lambda = 0 for both conics.
    let q1 = m12 * a13 - m13 * a12;
    let q2 = m12 * a23 - m23 * a12;

    let mut lambdas: Vec<Vector3<f64>> = Vec::with_capacity(4);
    for c in degenerate_members(&q1, &q2) {
        let Some((l, m)) = split_line_pair(&c) else {
            continue;
        };
        lambdas.clear();
        // Intersect each line with whichever conic is better conditioned on it.
        for line in [l, m] {
            for q in [&q1, &q2] {
                let pts = intersect_line_conic(&line, q);
                if !pts.is_empty() {
                    lambdas.extend(pts);
                    break;
                }
            }
        }
        if !lambdas.is_empty() {
            break;
        }
    }

    let mut poses: Vec<CameraPose> = Vec::with_capacity(4);
    for lam in lambdas {
        let Some(lam) = scale_depths(&lam, &m12, a12) else {
            continue;
        };
        let lam = polish(lam, &[m12, m13, m23], &[a12, a13, a23]);
        if lam.iter().any(|v| !(v.is_finite() && *v > 0.0)) {
            continue;
        }
        let cam = [y[0] * lam[0], y[1] * lam[1], y[2] * lam[2]];
        let Some(pose) = align_triangles(&x, &cam) else {
            continue;
        };
        let duplicate = poses.iter().any(|p| {
            let (dp, da) = p.difference(&pose);
            dp < 1e-9 * scale.sqrt() && da < 1e-9
        });
        if !duplicate {
            poses.push(pose);
        }
    }
    poses
}

/// Degenerate members of the pencil `Q1 + s Q2` (and `Q2` itself when it is degenerate),
/// best-conditioned first.
fn degenerate_members(q1: &Matrix3<f64>, q2: &Matrix3<f64>) -> Vec<Matrix3<f64>> {
    // det(A + sB) = det A + s tr(adj(A) B) + s^2 tr(A adj(B)) + s^3 det B.
    let adj1 = adjugate(q1);
    let adj2 = adjugate(q2);
    let c0 = q1.determinant();
    let c1 = (adj1 * q2).trace();
    let c2 = (q1 * adj2).trace();
    let c3 = q2.determinant();
    let mut members: Vec<Matrix3<f64>> = solve_cubic(c3, c2, c1, c0)
        .into_iter()
        .map(|s| q1 + q2 * s)
        .collect();
    let norm = q1.norm().max(q2.norm());
    if c3.abs() <= 1e-10 * norm * norm * norm {
        members.push(*q2);
    }
    // Real line pairs have a negative semi-definite adjugate: rank them by it.
    members.sort_by(|a, b| {
        line_pair_score(b)
            .partial_cmp(&line_pair_score(a))
            .unwrap_or(std::cmp::Ordering::Equal)
    });
    members
}

fn line_pair_score(c: &Matrix3<f64>) -> f64 {
    let adj = adjugate(c);
    let n = c.norm_squared();
    if n == 0.0 {
        return f64::NEG_INFINITY;
    }
    -adj.diagonal().min() / n
}

fn adjugate(m: &Matrix3<f64>) -> Matrix3<f64> {
    let c = |r0: usize, r1: usize, c0: usize, c1: usize| {
        m[(r0, c0)] * m[(r1, c1)] - m[(r0, c1)] * m[(r1, c0)]
    };
    // adj(M) = cofactor(M)^T.
    Matrix3::new(
        c(1, 2, 1, 2),
        -c(0, 2, 1, 2),
        c(0, 1, 1, 2),
        -c(1, 2, 0, 2),
        c(0, 2, 0, 2),
        -c(0, 1, 0, 2),
        c(1, 2, 0, 1),
        -c(0, 2, 0, 1),
        c(0, 1, 0, 1),
    )
}

/// Splits a rank-2 symmetric conic `C = l m^T + m l^T` into its two real lines.
fn split_line_pair(c: &Matrix3<f64>) -> Option<(Vector3<f64>, Vector3<f64>)> {
    let b = adjugate(c);
    let i = (0..3).min_by(|&a, &b2| {
        b[(a, a)]
            .partial_cmp(&b[(b2, b2)])
            .unwrap_or(std::cmp::Ordering::Equal)
    })?;
    let bii = b[(i, i)];
    if bii.is_nan() || bii >= 0.0 {
        // Complex lines (or a double line): no real split here.
        return None;
    }
    let p = b.column(i) / (-bii).sqrt();
    let d = c + skew(&p);
    // d is rank one: d = 2 m l^T (or its transpose); take the largest entry.
    let (mut r, mut k, mut best) = (0, 0, 0.0);
    for row in 0..3 {
        for col in 0..3 {
            let v = d[(row, col)].abs();
            if v > best {
                best = v;
                r = row;
                k = col;
            }
        }
    }
    if best == 0.0 {
        return None;
    }
    let l = d.row(r).transpose();
    let m = d.column(k).into_owned();
    Some((l, m))
}

/// Real intersections of the line `l . x = 0` with the conic `x^T Q x = 0`.
fn intersect_line_conic(l: &Vector3<f64>, q: &Matrix3<f64>) -> Vec<Vector3<f64>> {
    // Two points spanning the line: cross with the axis least aligned with it.
    let axis = {
        let a = l.abs();
        if a.x <= a.y && a.x <= a.z {
            Vector3::x()
        } else if a.y <= a.z {
            Vector3::y()
        } else {
            Vector3::z()
        }
    };
    let u = l.cross(&axis);
    let w = l.cross(&u);
    let (un, wn) = (u.norm(), w.norm());
    if un == 0.0 || wn == 0.0 {
        return Vec::new();
    }
    let (u, w) = (u / un, w / wn);
    let a = u.dot(&(q * u));
    let b = u.dot(&(q * w));
    let c = w.dot(&(q * w));
    let disc = b * b - a * c;
    let scale = a.abs().max(b.abs()).max(c.abs());
    if scale == 0.0 || disc < -1e-12 * scale * scale {
        return Vec::new();
    }
    let sq = disc.max(0.0).sqrt();
    // Solve a t^2 + 2 b t + c = 0 in the better-conditioned variable.
    if a.abs() >= c.abs() {
        // x = t u + w.
        let r1 = -(b + b.signum() * sq) / a;
        let r2 = if r1 != 0.0 { c / (a * r1) } else { -b / a };
        vec![u * r1 + w, u * r2 + w]
    } else {
        // x = u + t w with c t^2 + 2 b t + a = 0.
        let r1 = -(b + b.signum() * sq) / c;
        let r2 = if r1 != 0.0 { a / (c * r1) } else { -b / c };
        vec![u + w * r1, u + w * r2]
    }
}

/// Fixes the scale of projective depths from `lambda^T M12 lambda = a12` and their sign.
fn scale_depths(lam: &Vector3<f64>, m12: &Matrix3<f64>, a12: f64) -> Option<Vector3<f64>> {
    let q = lam.dot(&(m12 * lam));
    if q.is_nan() || q <= 0.0 {
        return None;
    }
    let mut l = lam * (a12 / q).sqrt();
    if l.iter().all(|v| *v <= 0.0) {
        l = -l;
    }
    l.iter().all(|v| *v > 0.0).then_some(l)
}

/// Gauss-Newton on the three distance equations; keeps a step only if it helps.
fn polish(mut lam: Vector3<f64>, m: &[Matrix3<f64>; 3], a: &[f64; 3]) -> Vector3<f64> {
    let residual = |l: &Vector3<f64>| {
        Vector3::new(
            l.dot(&(m[0] * l)) - a[0],
            l.dot(&(m[1] * l)) - a[1],
            l.dot(&(m[2] * l)) - a[2],
        )
    };
    let mut r = residual(&lam);
    for _ in 0..POLISH_STEPS {
        let j = Matrix3::from_rows(&[
            (m[0] * lam).transpose() * 2.0,
            (m[1] * lam).transpose() * 2.0,
            (m[2] * lam).transpose() * 2.0,
        ]);
        let Some(step) = j.lu().solve(&r) else {
            break;
        };
        let next = lam - step;
        let rn = residual(&next);
        if rn.norm() < r.norm() {
            lam = next;
            r = rn;
        } else {
            break;
        }
    }
    lam
}

/// The pose mapping the room triangle `x` onto the camera-frame triangle `cam`.
fn align_triangles(x: &[Vector3<f64>; 3], cam: &[Vector3<f64>; 3]) -> Option<CameraPose> {
    let frame = |p: &[Vector3<f64>; 3]| -> Option<Matrix3<f64>> {
        let e1 = (p[1] - p[0]).try_normalize(0.0)?;
        let e3 = (p[1] - p[0]).cross(&(p[2] - p[0])).try_normalize(0.0)?;
        let e2 = e3.cross(&e1);
        Some(Matrix3::from_columns(&[e1, e2, e3]))
    };
    let fw = frame(x)?;
    let fc = frame(cam)?;
    // world -> camera rotation.
    let r = nalgebra::Rotation3::from_matrix_unchecked(fc * fw.transpose());
    let cw = (x[0] + x[1] + x[2]) / 3.0;
    let cc = (cam[0] + cam[1] + cam[2]) / 3.0;
    let t = cc - r * cw;
    Some(CameraPose::from_world_to_cam(r, t))
}

/// Real roots of `c3 s^3 + c2 s^2 + c1 s + c0`, polished by Newton.
pub(crate) fn solve_cubic(c3: f64, c2: f64, c1: f64, c0: f64) -> Vec<f64> {
    let scale = c3.abs().max(c2.abs()).max(c1.abs()).max(c0.abs());
    if scale == 0.0 || !scale.is_finite() {
        return Vec::new();
    }
    let mut roots = if c3.abs() <= 1e-12 * scale {
        solve_quadratic(c2, c1, c0)
    } else {
        let (a, b, c) = (c2 / c3, c1 / c3, c0 / c3);
        // Depressed cubic t^3 + p t + q with s = t - a/3.
        let p = b - a * a / 3.0;
        let q = 2.0 * a * a * a / 27.0 - a * b / 3.0 + c;
        let shift = -a / 3.0;
        let disc = q * q / 4.0 + p * p * p / 27.0;
        if disc > 0.0 {
            let sq = disc.sqrt();
            let u = (-q / 2.0 + sq).cbrt();
            let v = (-q / 2.0 - sq).cbrt();
            vec![u + v + shift]
        } else if p == 0.0 {
            vec![shift]
        } else {
            let m = 2.0 * (-p / 3.0).sqrt();
            let arg = (3.0 * q / (p * m)).clamp(-1.0, 1.0);
            let th = arg.acos() / 3.0;
            (0..3)
                .map(|k| m * (th - 2.0 * std::f64::consts::PI * k as f64 / 3.0).cos() + shift)
                .collect()
        }
    };
    for r in roots.iter_mut() {
        for _ in 0..4 {
            let f = ((c3 * *r + c2) * *r + c1) * *r + c0;
            let d = (3.0 * c3 * *r + 2.0 * c2) * *r + c1;
            if d == 0.0 {
                break;
            }
            let next = *r - f / d;
            if next.is_finite() {
                *r = next;
            }
        }
    }
    roots
}

fn solve_quadratic(a: f64, b: f64, c: f64) -> Vec<f64> {
    if a == 0.0 {
        return if b != 0.0 { vec![-c / b] } else { Vec::new() };
    }
    let disc = b * b - 4.0 * a * c;
    if disc < 0.0 {
        return Vec::new();
    }
    let q = -0.5 * (b + b.signum() * disc.sqrt());
    if q == 0.0 {
        return vec![0.0];
    }
    vec![q / a, c / q]
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::Rotation3;

    #[test]
    fn cubic_roots_are_found() {
        // (s - 1)(s + 2)(s - 3) = s^3 - 2 s^2 - 5 s + 6.
        let mut r = solve_cubic(1.0, -2.0, -5.0, 6.0);
        r.sort_by(|a, b| a.partial_cmp(b).unwrap());
        assert_eq!(r.len(), 3);
        for (got, want) in r.iter().zip([-2.0, 1.0, 3.0]) {
            assert!((got - want).abs() < 1e-12);
        }
        let one = solve_cubic(1.0, 0.0, 1.0, -2.0);
        assert_eq!(one.len(), 1);
        assert!((one[0] - 1.0).abs() < 1e-12);
    }

    #[test]
    fn recovers_a_pose_exactly_including_rays_behind_the_camera() {
        let truth = CameraPose::new(
            Rotation3::from_euler_angles(0.2, 1.9, -0.4),
            RoomPoint::new(0.5, -1.0, 1.2),
        );
        // Points all around the camera: some have camera z < 0.
        let pts = [
            RoomPoint::new(2.0, 0.3, 0.0),
            RoomPoint::new(-1.0, -2.0, 0.4),
            RoomPoint::new(0.1, 1.5, 2.5),
        ];
        assert!(pts.iter().any(|p| truth.room_to_cam(p).0.z < 0.0));
        let b = pts.map(|p| CamDir::new_normalize(truth.room_to_cam(&p).0).unwrap());
        let sols = p3p(&b, &pts);
        assert!(!sols.is_empty() && sols.len() <= 4);
        let best = sols
            .iter()
            .map(|s| s.difference(&truth))
            .fold((f64::MAX, f64::MAX), |a, d| if d.0 < a.0 { d } else { a });
        assert!(best.0 < 1e-9 && best.1 < 1e-9, "{best:?}");
    }

    #[test]
    fn collinear_points_give_no_solution() {
        let pts = [
            RoomPoint::new(0.0, 0.0, 0.0),
            RoomPoint::new(1.0, 0.0, 0.0),
            RoomPoint::new(2.0, 0.0, 0.0),
        ];
        let b = [
            CamDir::new_normalize(Vector3::new(0.0, 0.0, 1.0)).unwrap(),
            CamDir::new_normalize(Vector3::new(0.1, 0.0, 1.0)).unwrap(),
            CamDir::new_normalize(Vector3::new(0.2, 0.0, 1.0)).unwrap(),
        ];
        assert!(p3p(&b, &pts).is_empty());
    }
}

//! Sharing each camera's blobs out among several single-light vehicles (issue 28;
//! `pipeline::fleet` keeps the vehicles' state).
//!
//! Every camera reports the ray of every blob that is not a static light (the whole frame is
//! searched: 36 us for 800x800, `benches/detect.rs`), with its flux. For one camera's frame,
//! each blob's ray is scored against each vehicle's predicted light: the
//! offset of the predicted point from the ray, across the ray, with its covariance `S` (the
//! prediction's, projected across the ray, plus the ray's own angular sigma at that range). A
//! blob is eligible for a vehicle when its Mahalanobis distance is inside the chi-square gate of
//! 2 degrees of freedom at 99.9 % ([`GATE_CHI2`]). The assignment is the classic one of
//! multi-target tracking (Bar-Shalom, Willett and Tian, *Tracking and Data Fusion*, 2011,
//! chapter 7, the global nearest neighbour): the most vehicles given a blob, and among those the
//! smallest sum of `m^2 + ln det S`, the negative log-likelihood (so that a vehicle with a
//! sharp prediction keeps its blob against one that is lost and broad), solved exactly by the
//! Hungarian method (`pathfinding`'s Kuhn-Munkres, one dummy column per vehicle for "no blob").
//!
//! Never swapped silently: for each vehicle given a blob, the best assignment that does not
//! give it that blob is solved too; when it is within [`SWAP_MARGIN`] of the best (a likelihood
//! ratio under 1000 to 1), every vehicle whose blob differs between the two is withheld in
//! that camera: its ray does not go to its fuser. Two tracked lights with the same doubt `s`
//! across the ray (one sigma, the prediction's and the ray's together) are withheld in a camera
//! while they are within `sqrt(SWAP_MARGIN / 2) s`, 2.6 s, of each other across its rays, or
//! merged into one blob there; the cameras that still tell them apart keep them tracked, and a
//! vehicle no camera tells apart gets no estimate until they separate.
//!
//! Across cameras ([`share_group`]): a camera that told two lights apart tells the others where
//! to look, each vehicle's prediction conditioned on its rays there ([`condition`], its
//! epipolar line); a vehicle whose rays miss each other keeps those nearest its prediction.

use nalgebra::{Matrix2, Matrix2x3, Matrix3, Vector2, Vector3};
use pathfinding::kuhn_munkres::kuhn_munkres_min;
use pathfinding::matrix::Matrix;

use super::{triangulate, Ray, TriangulationError, TriangulationParams};
use crate::geometry::math::tangent_basis;

/// Chi-square of 2 degrees of freedom at 99.9 %: a blob farther than this from a vehicle's
/// prediction (in its own sigmas) is not that vehicle's.
pub const GATE_CHI2: f64 = 13.82;

/// A rival assignment within this of the best, in `-2 ln` likelihood (2 ln 1000), withholds
/// the vehicles it would change.
pub const SWAP_MARGIN: f64 = 13.82;

/// Scale of the costs handed to the integer Hungarian solver (1e-6 in `-2 ln` likelihood).
const COST_SCALE: f64 = 1e6;
/// Subtracted from every eligible pairing, so that the most vehicles with a blob win first.
const ASSIGNED_BONUS: i64 = 1_000_000_000_000;
/// A pairing that may not be made.
const FORBIDDEN: i64 = 1_000_000_000_000_000;

/// What one camera frame's sharing out gave each vehicle: `Some(blob index)` or `None`, and
/// which vehicles were withheld.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Sharing {
    pub blob: Vec<Option<usize>>,
    pub withheld: Vec<bool>,
}

/// A vehicle's predicted light: position and covariance, room frame.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Predicted {
    pub position: Vector3<f64>,
    pub covariance: Matrix3<f64>,
}

/// The prediction seen across `ray`: the projection `H` onto an orthonormal basis across the
/// ray, the predicted point's offset from the ray there (`H (p - origin)`), and its covariance
/// `H P H^T + ray_var I` (what [`score`] and [`condition`] both measure against).
fn across_ray(
    ray: &Ray,
    p: &Predicted,
    ray_var: f64,
) -> (Matrix2x3<f64>, Vector2<f64>, Matrix2<f64>) {
    let (u1, u2) = tangent_basis(ray.dir.as_vector());
    let h = Matrix2x3::from_rows(&[u1.transpose(), u2.transpose()]);
    let e = h * (p.position - ray.origin.0);
    let s = h * p.covariance * h.transpose() + Matrix2::identity() * ray_var;
    (h, e, s)
}

/// The predicted point's range along `ray` (negative behind the camera).
fn range_along(ray: &Ray, p: &Predicted) -> f64 {
    (p.position - ray.origin.0).dot(ray.dir.as_vector())
}

/// The score of a ray against a prediction: `(m^2, m^2 + ln det S)`, or `None` when the point
/// is behind the camera or the covariance is singular.
pub fn score(ray: &Ray, p: &Predicted) -> Option<(f64, f64)> {
    let range = range_along(ray, p);
    if !range.is_finite() || range <= 0.0 {
        return None;
    }
    let (_, e, s) = across_ray(ray, p, (ray.sigma * range).powi(2));
    let det = s.determinant();
    let inv = s.try_inverse()?;
    let m2 = e.dot(&(inv * e));
    (m2.is_finite() && det > 0.0).then(|| (m2, m2 + det.ln()))
}

/// A blob this many times brighter than a vehicle's light has lately been in that camera is
/// taken for several lights merged: it is no vehicle's (two equal lights make 2).
pub const MERGED_FLUX_RATIO: f64 = 1.6;

/// Shares one camera's blobs out among the predictions (see the module doc). `flux` is each
/// blob's flux and `expected[v]` vehicle `v`'s recent flux in this camera, where known: a blob
/// [`MERGED_FLUX_RATIO`] times brighter is not `v`'s.
pub fn share(
    rays: &[Ray],
    flux: &[f64],
    predicted: &[Predicted],
    expected: &[Option<f64>],
) -> Sharing {
    share_pruned(rays, flux, predicted, expected, true)
}

/// [`share`]; with `prune` false every rival assignment is solved (what the pruning must
/// equal: the tests compare the two).
fn share_pruned(
    rays: &[Ray],
    flux: &[f64],
    predicted: &[Predicted],
    expected: &[Option<f64>],
    prune: bool,
) -> Sharing {
    let n = predicted.len();
    let b = rays.len();
    let mut out = Sharing {
        blob: vec![None; n],
        withheld: vec![false; n],
    };
    if n == 0 || b == 0 {
        return out;
    }
    // Rows: vehicles; columns: the blobs, then one "no blob" column per vehicle.
    let mut w = Matrix::new(n, b + n, FORBIDDEN);
    for (v, p) in predicted.iter().enumerate() {
        for (j, r) in rays.iter().enumerate() {
            let merged = match (flux.get(j), expected.get(v).copied().flatten()) {
                (Some(f), Some(e)) => *f > MERGED_FLUX_RATIO * e,
                _ => false,
            };
            if merged {
                continue;
            }
            if let Some((m2, nll)) = score(r, p) {
                if m2 <= GATE_CHI2 {
                    let c = (nll * COST_SCALE).round().clamp(-1e15, 1e15) as i64;
                    w[(v, j)] = c - ASSIGNED_BONUS;
                }
            }
        }
        w[(v, b + v)] = 0;
    }
    let eligible = |v: usize, j: usize| w[(v, j)] < FORBIDDEN;
    // No blob in two vehicles' gates and no vehicle with two blobs in its gate (the common
    // case of vehicles apart): the assignment is each vehicle's one blob, and every rival is
    // one that leaves a vehicle without it (pruned below). Nothing to solve.
    if prune
        && (0..n).all(|v| (0..b).filter(|j| eligible(v, *j)).count() <= 1)
        && (0..b).all(|j| (0..n).filter(|v| eligible(*v, j)).count() <= 1)
    {
        for v in 0..n {
            out.blob[v] = (0..b).find(|j| eligible(v, *j));
        }
        return out;
    }
    let (best, cols) = kuhn_munkres_min(&w);
    for (v, c) in cols.iter().enumerate() {
        if *c < b {
            out.blob[v] = Some(*c);
        }
    }
    // For each vehicle given a blob: the best assignment without that pairing.
    let margin = (SWAP_MARGIN * COST_SCALE) as i64;
    for v in 0..n {
        let Some(j) = out.blob[v] else { continue };
        // The blob in no other vehicle's gate and the only one in this vehicle's: without
        // the pairing this vehicle has no blob and nobody else gains one, the others' best
        // unchanged, so the rival costs the assigned bonus more, far over the margin. Not
        // solved (the common case of vehicles apart: one Kuhn-Munkres per camera, not five).
        let alone =
            (0..n).all(|u| u == v || !eligible(u, j)) && (0..b).all(|k| k == j || !eligible(v, k));
        if prune && alone {
            continue;
        }
        let mut alt = w.clone();
        alt[(v, j)] = FORBIDDEN;
        let (cost, alt_cols) = kuhn_munkres_min(&alt);
        if cost - best < margin {
            for (u, (a, c)) in cols.iter().zip(&alt_cols).enumerate() {
                if a != c {
                    out.withheld[u] = true;
                }
            }
        }
    }
    for v in 0..n {
        if out.withheld[v] {
            out.blob[v] = None;
        }
    }
    out
}

/// Chi-square of 3 degrees of freedom at 99.9 %: two predictions closer than this in their
/// summed covariance are within each other's gate.
pub const CROWDED_CHI2: f64 = 16.27;

/// Which predictions have another within their gate (their difference's Mahalanobis distance
/// in the sum of their covariances under [`CROWDED_CHI2`]).
pub fn crowded(predicted: &[Predicted]) -> Vec<bool> {
    (0..predicted.len())
        .map(|v| {
            predicted.iter().enumerate().any(|(w, q)| {
                let p = &predicted[v];
                w != v
                    && (p.covariance + q.covariance)
                        .try_inverse()
                        .is_some_and(|inv| {
                            let d = p.position - q.position;
                            d.dot(&(inv * d)) < CROWDED_CHI2
                        })
            })
        })
        .collect()
}

/// A prediction conditioned on the light lying on `ray` (a Kalman update with the offset
/// across the ray as a two-dimensional measurement of zero, the ray's angular sigma at the
/// predicted range as its noise): how one camera's ray of a vehicle sharpens where another
/// camera looks for it (along that camera's epipolar line).
pub fn condition(p: &Predicted, ray: &Ray) -> Predicted {
    let range = range_along(ray, p).max(0.0);
    let (h, e, s) = across_ray(ray, p, (ray.sigma * range).powi(2).max(1e-12));
    let Some(s_inv) = s.try_inverse() else {
        return *p;
    };
    let k = p.covariance * h.transpose() * s_inv;
    let y = -e;
    let position = p.position + k * y;
    let covariance = (Matrix3::identity() - k * h) * p.covariance;
    let covariance = (covariance + covariance.transpose()) / 2.0;
    if position
        .iter()
        .chain(covariance.iter())
        .all(|v| v.is_finite())
    {
        Predicted {
            position,
            covariance,
        }
    } else {
        *p
    }
}

/// Shares the blobs of every camera of one group (one capture time) out among the
/// predictions. Each camera alone first ([`share`]); then, for the vehicles that camera left
/// without a blob (withheld, or nothing in their gate), again with each vehicle's prediction
/// conditioned on the rays it was given in the other cameras ([`condition`]: a camera that
/// told two lights apart tells the other where to look), until nothing changes (at most
/// [`SHARING_ROUNDS`]); a blob a camera gave alone is never taken back. Last, a vehicle whose
/// rays miss each other (a merged blob, or another light on its epipolar line, taken for its
/// own) keeps only those that agree with its prediction best ([`triangulate`]'s gate).
/// `cameras[c]` are camera `c`'s rays, `flux[c]` their blobs' fluxes and `expected[c][v]`
/// vehicle `v`'s recent flux there ([`share`]); the answer is one [`Sharing`] per camera.
pub fn share_group(
    cameras: &[&[Ray]],
    flux: &[&[f64]],
    predicted: &[Predicted],
    expected: &[Vec<Option<f64>>],
    params: &TriangulationParams,
) -> Vec<Sharing> {
    let flux_of = |c: usize| flux.get(c).copied().unwrap_or(&[]);
    let expected_of = |c: usize| expected.get(c).map_or(&[][..], |e| e.as_slice());
    let first: Vec<Sharing> = cameras
        .iter()
        .enumerate()
        .map(|(c, rays)| share(rays, flux_of(c), predicted, expected_of(c)))
        .collect();
    let mut sharing = first.clone();
    if cameras.len() >= 2 {
        for _ in 0..SHARING_ROUNDS {
            let next: Vec<Sharing> = (0..cameras.len())
                .map(|c| {
                    // A camera that gave every vehicle a blob alone keeps exactly that.
                    if first[c].blob.iter().all(|b| b.is_some()) {
                        return first[c].clone();
                    }
                    let conditioned: Vec<Predicted> = predicted
                        .iter()
                        .enumerate()
                        .map(|(v, p)| {
                            let mut p = *p;
                            for (o, other) in sharing.iter().enumerate() {
                                if o == c {
                                    continue;
                                }
                                if let Some(ray) = other.blob[v].and_then(|j| cameras[o].get(j)) {
                                    p = condition(&p, ray);
                                }
                            }
                            p
                        })
                        .collect();
                    let again = share(cameras[c], flux_of(c), &conditioned, expected_of(c));
                    // What this camera gave alone stays; the rest from the conditioned pass,
                    // where it takes no blob already given.
                    let mut merged = first[c].clone();
                    for v in 0..predicted.len() {
                        if merged.blob[v].is_some() {
                            continue;
                        }
                        match again.blob[v] {
                            Some(j) if !merged.blob.contains(&Some(j)) => {
                                merged.blob[v] = Some(j);
                                merged.withheld[v] = false;
                            }
                            Some(_) => {}
                            None => merged.withheld[v] = again.withheld[v] || first[c].withheld[v],
                        }
                    }
                    merged
                })
                .collect();
            if next == sharing {
                break;
            }
            sharing = next;
        }
    }
    // Each vehicle's rays must meet: while they miss each other, the one farthest from its
    // prediction goes.
    for (v, p) in predicted.iter().enumerate() {
        loop {
            let mine: Vec<(usize, Ray)> = sharing
                .iter()
                .enumerate()
                .filter_map(|(c, s)| s.blob[v].and_then(|j| cameras[c].get(j)).map(|r| (c, *r)))
                .collect();
            if mine.len() < 2 {
                break;
            }
            let rays: Vec<Ray> = mine.iter().map(|(_, r)| *r).collect();
            if !matches!(
                triangulate(&rays, params),
                Err(TriangulationError::RaysMiss { .. })
            ) {
                break;
            }
            let worst = mine
                .iter()
                .map(|(c, r)| (*c, score(r, p).map_or(f64::INFINITY, |s| s.0)))
                .max_by(|a, b| a.1.total_cmp(&b.1));
            match worst {
                Some((c, _)) => sharing[c].blob[v] = None,
                None => break,
            }
        }
    }
    sharing
}

/// Rounds of [`share_group`] after the first, at most.
pub const SHARING_ROUNDS: usize = 3;

#[cfg(test)]
mod tests {
    use super::*;
    use crate::geometry::{RoomDir, RoomPoint};

    fn ray_to(origin: Vector3<f64>, target: Vector3<f64>, sigma: f64) -> Ray {
        Ray {
            origin: RoomPoint(origin),
            dir: RoomDir::new_normalize(target - origin).expect("a direction"),
            sigma,
        }
    }

    fn sharp(p: Vector3<f64>, sigma: f64) -> Predicted {
        Predicted {
            position: p,
            covariance: Matrix3::identity() * sigma * sigma,
        }
    }

    const CAM: Vector3<f64> = Vector3::new(-3.0, 0.0, 1.0);

    #[test]
    fn the_mahalanobis_distance_is_across_the_ray_only() {
        let target = Vector3::new(1.0, 0.0, 1.0);
        let r = ray_to(CAM, target, 1e-9);
        // 4 mm across the ray with 2 mm of doubt: m^2 = 4; along the ray: nothing.
        let (m2, _) = score(&r, &sharp(target + Vector3::new(0.0, 0.004, 0.0), 0.002)).unwrap();
        assert!((m2 - 4.0).abs() < 1e-6, "{m2}");
        let (m2, _) = score(&r, &sharp(target + Vector3::new(0.3, 0.0, 0.0), 0.002)).unwrap();
        assert!(m2 < 1e-9, "{m2}");
        // Behind the camera: no score.
        assert!(score(&r, &sharp(CAM - Vector3::new(1.0, 0.0, 0.0), 0.002)).is_none());
    }

    #[test]
    fn each_vehicle_gets_its_own_blob_whatever_the_blob_order() {
        let a = Vector3::new(0.0, -0.25, 1.0);
        let b = Vector3::new(0.0, 0.25, 1.0);
        let rays = [ray_to(CAM, b, 1e-4), ray_to(CAM, a, 1e-4)];
        let s = share(&rays, &[], &[sharp(a, 0.01), sharp(b, 0.01)], &[]);
        assert_eq!(s.blob, vec![Some(1), Some(0)]);
        assert_eq!(s.withheld, vec![false, false]);
    }

    #[test]
    fn two_lights_closer_than_the_doubt_are_withheld_never_swapped() {
        // 2 mm apart across the ray with 5 mm of doubt each: the swap is as likely.
        let a = Vector3::new(0.0, 0.0, 1.0);
        let b = Vector3::new(0.0, 0.002, 1.0);
        let rays = [ray_to(CAM, a, 1e-5), ray_to(CAM, b, 1e-5)];
        let s = share(&rays, &[], &[sharp(a, 0.005), sharp(b, 0.005)], &[]);
        assert_eq!(s.blob, vec![None, None]);
        assert_eq!(s.withheld, vec![true, true]);
        // Merged into one blob half way: withheld too.
        let mid = ray_to(CAM, (a + b) / 2.0, 1e-5);
        let s = share(&[mid], &[], &[sharp(a, 0.005), sharp(b, 0.005)], &[]);
        assert_eq!(s.withheld, vec![true, true]);
        // 40 mm apart with 5 mm of doubt: told apart (2 * 8^2 = 128 over the margin).
        let b = Vector3::new(0.0, 0.04, 1.0);
        let rays = [ray_to(CAM, b, 1e-5), ray_to(CAM, a, 1e-5)];
        let s = share(&rays, &[], &[sharp(a, 0.005), sharp(b, 0.005)], &[]);
        assert_eq!(s.blob, vec![Some(1), Some(0)]);
    }

    #[test]
    fn the_stated_distance_is_where_the_guard_turns() {
        // Two lights `k` sigmas apart across the ray, each seen where predicted: withheld
        // below sqrt(SWAP_MARGIN / 2) = 2.63 sigmas, kept above.
        let s = 0.005;
        let turn = (SWAP_MARGIN / 2.0).sqrt();
        for (k, withheld) in [(turn - 0.05, true), (turn + 0.05, false)] {
            let a = Vector3::new(0.0, 0.0, 1.0);
            let b = Vector3::new(0.0, k * s, 1.0);
            let rays = [ray_to(CAM, a, 1e-7), ray_to(CAM, b, 1e-7)];
            let got = share(&rays, &[], &[sharp(a, s), sharp(b, s)], &[]);
            assert_eq!(got.withheld, vec![withheld, withheld], "{k} sigmas");
        }
    }

    #[test]
    fn a_sharp_track_keeps_its_blob_against_a_lost_broad_vehicle() {
        let a = Vector3::new(0.0, 0.0, 1.0);
        // b lost: its doubt 0.5 m around a point 0.3 m away, its own light unseen.
        let rays = [ray_to(CAM, a, 1e-4)];
        let s = share(
            &rays,
            &[],
            &[sharp(a, 0.003), sharp(Vector3::new(0.0, 0.3, 1.0), 0.5)],
            &[],
        );
        assert_eq!(s.blob, vec![Some(0), None]);
        assert_eq!(s.withheld, vec![false, false]);
    }

    #[test]
    fn leaving_out_the_rivals_that_cannot_win_changes_nothing() {
        use rand::{Rng, SeedableRng};
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(28);
        let (mut pruned_some, mut withheld_some) = (false, false);
        for _ in 0..2000 {
            // 1 to 5 vehicles within 0.1 m, sharp or broad; their blobs where they are,
            // some missing, some merged, some strays.
            let n = rng.random_range(1..=5);
            let predicted: Vec<Predicted> = (0..n)
                .map(|_| {
                    let p = Vector3::new(
                        0.0,
                        rng.random_range(-0.1..0.1),
                        1.0 + rng.random_range(-0.1..0.1),
                    );
                    sharp(p, [0.002, 0.01, 0.05][rng.random_range(0..3)])
                })
                .collect();
            let mut rays = Vec::new();
            for p in &predicted {
                if rng.random_bool(0.8) {
                    let jitter = Vector3::new(
                        0.0,
                        rng.random_range(-0.01..0.01),
                        rng.random_range(-0.01..0.01),
                    );
                    rays.push(ray_to(CAM, p.position + jitter, 1e-4));
                }
            }
            for _ in 0..rng.random_range(0..3) {
                let stray =
                    Vector3::new(0.0, rng.random_range(-0.3..0.3), rng.random_range(0.7..1.3));
                rays.push(ray_to(CAM, stray, 1e-4));
            }
            let a = share_pruned(&rays, &[], &predicted, &[], true);
            let b = share_pruned(&rays, &[], &predicted, &[], false);
            assert_eq!(a, b, "{predicted:?} {rays:?}");
            withheld_some |= a.withheld.iter().any(|w| *w);
            pruned_some |= a.blob.iter().any(|b| b.is_some());
        }
        assert!(pruned_some && withheld_some, "the cases did not cover both");
    }

    #[test]
    fn a_blob_outside_every_gate_is_nobodys() {
        let a = Vector3::new(0.0, 0.0, 1.0);
        let rays = [ray_to(CAM, Vector3::new(0.0, 0.2, 1.0), 1e-4)];
        let s = share(&rays, &[], &[sharp(a, 0.01)], &[]);
        assert_eq!(s.blob, vec![None]);
        assert_eq!(s.withheld, vec![false]);
    }
}

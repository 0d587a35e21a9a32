//! The vehicle's LED constellation (`[vehicle] lights_frd_m`), and which ray sees which LED.
//!
//! Checked at load ([`Constellation::new`]): 3 to 5 LEDs, at least [`MIN_SEPARATION_M`] apart,
//! not on one line, and every pairwise distance differing from every other by at least
//! [`MIN_DISTANCE_GAP_M`]: such a constellation has no rotational or mirror symmetry, so
//! the distances alone say which triangulated point is which LED.
//!
//! Association of the cameras' rays to the LEDs, three ways:
//! * [`associate_predicted`]: with the filter's predicted pose, each LED is projected into
//!   each camera as a direction and takes the nearest ray within a gate narrower than half the
//!   angle to its nearest neighbour in that camera; two LEDs predicted closer than
//!   `resolve_deg` may have merged into one blob, which is then labelled with their mean
//!   point and a sigma that covers where between them its centroid lies ([`Labelled`]). This
//!   is what runs while tracking, and it works with one camera alone (a pose from one
//!   camera's PnP, held by the filter).
//! * [`associate_cold`]: without a pose (start, after a loss): every pair of rays from two
//!   cameras that meet is a candidate point (with the rays of other cameras that pass through
//!   it); the largest set of candidates whose pairwise distances match the LEDs' (within
//!   `match_tolerance_m`), at least three, gives the labels (the classic interpretation-tree
//!   search of Grimson and Lozano-Perez, "Localizing overlapping parts by searching the
//!   interpretation tree", IEEE PAMI 9(4), 1987, with the pairwise-distance constraint).
//! * When no three LEDs triangulate: [`super::hypotheses`], three-ray poses from any cameras
//!   verified on every ray by [`associate_predicted`].

use nalgebra::{Rotation3, Vector3};
use serde::{Deserialize, Serialize};

use super::pose6::LightRay;
use super::triangulate::{triangulate, Ray, TriangulationParams};

/// LEDs closer than this cannot be told apart at range, metres.
pub const MIN_SEPARATION_M: f64 = 0.02;
/// Two pairwise distances closer than this make the constellation ambiguous, metres.
pub const MIN_DISTANCE_GAP_M: f64 = 0.005;
/// Candidate points considered at most in a cold association.
const MAX_CANDIDATES: usize = 24;

/// Why a constellation is refused.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum ConstellationError {
    #[error("{actual} LEDs given; a constellation has 3 to 5")]
    Count { actual: usize },
    #[error("LED {index} is not finite metres within 2 m of the centre of gravity")]
    NotFinite { index: usize },
    #[error("LEDs {a} and {b} are {distance_m:.4} m apart (at least {MIN_SEPARATION_M} m needed)")]
    TooClose { a: usize, b: usize, distance_m: f64 },
    #[error(
        "the distances {a:?} and {b:?} are {difference_m:.4} m apart: every pair of LEDs needs \
         its own distance (by {MIN_DISTANCE_GAP_M} m or more) so that the constellation has no symmetry"
    )]
    Symmetric {
        a: (usize, usize),
        b: (usize, usize),
        difference_m: f64,
    },
    #[error("the LEDs lie on one line: no attitude about it")]
    Collinear,
}

/// Association settings (`[fusion.constellation]`).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct AssociationParams {
    /// Largest difference between a measured and a known LED distance, metres.
    pub match_tolerance_m: f64,
    /// Largest angle between a predicted LED and its ray while tracking, degrees.
    pub predicted_gate_deg: f64,
    /// Two LEDs predicted closer than this in a camera are not labelled there: their blobs
    /// merge or pull on each other (about 6 pixels of an 800 px fisheye), degrees.
    pub resolve_deg: f64,
    /// Use blobs of two merged LEDs as rays to their mean point (with the sigma that covers
    /// where between them the centroid lies); `false` leaves out every LED predicted within
    /// `resolve_deg` of another in a camera, as before issue 27, and turns off the cold start
    /// from three-ray poses (which needs every blob explained to verify a pose).
    pub merged_blobs: bool,
    /// The cold start's bound on work per frame: minimal pose solves at most
    /// ([`super::hypotheses`]).
    pub max_minimal_solves: usize,
    /// The depths a cold start looks for the vehicle at along a camera's rays, metres.
    pub min_range_m: f64,
    pub max_range_m: f64,
    /// When no pose can be solved but two cameras see LEDs, a position-only fix: the centre
    /// of gravity from the rays and the predicted attitude (`pipeline::body`). Off by default:
    /// it is only as good as the attitude it is made with, and where poses fail the
    /// attitude is often wrong already (`small-6dof`: 5 fixes 25 mm RMS off with a NEES of 11,
    /// and the track after them degrees worse; it never fires on `paper-6dof` or `far-6dof`).
    pub position_only: bool,
    /// When no pose can be solved, a position-only fix from the autopilot's own attitude (its
    /// ATTITUDE, [`super::external_attitude`]) when the link has one at the capture time: the
    /// gyros hold it for seconds where ours holds it for tens of milliseconds. On by default;
    /// without ATTITUDE (a dry run, a replay) it never fires.
    pub autopilot_attitude: bool,
    /// The autopilot attitude's one-sigma error per axis, degrees (roll, pitch and yaw alike;
    /// the interpolation's doubt is added to it).
    pub autopilot_attitude_sigma_deg: f64,
}

impl Default for AssociationParams {
    fn default() -> Self {
        Self {
            match_tolerance_m: 0.004,
            predicted_gate_deg: 1.0,
            resolve_deg: 1.5,
            merged_blobs: true,
            max_minimal_solves: 1000,
            min_range_m: 0.2,
            max_range_m: 30.0,
            position_only: false,
            autopilot_attitude: true,
            autopilot_attitude_sigma_deg: 1.0,
        }
    }
}

/// The LEDs in the body frame (FRD, from the centre of gravity).
#[derive(Debug, Clone, PartialEq)]
pub struct Constellation {
    lights: Vec<Vector3<f64>>,
}

impl Constellation {
    pub fn new(lights_frd_m: &[[f64; 3]]) -> Result<Self, ConstellationError> {
        if !(3..=5).contains(&lights_frd_m.len()) {
            return Err(ConstellationError::Count {
                actual: lights_frd_m.len(),
            });
        }
        let lights: Vec<Vector3<f64>> = lights_frd_m.iter().map(|l| Vector3::from(*l)).collect();
        for (index, l) in lights.iter().enumerate() {
            if !(l.iter().all(|v| v.is_finite()) && l.norm() <= 2.0) {
                return Err(ConstellationError::NotFinite { index });
            }
        }
        let mut pairs = Vec::new();
        for a in 0..lights.len() {
            for b in a + 1..lights.len() {
                let distance_m = (lights[a] - lights[b]).norm();
                if distance_m < MIN_SEPARATION_M {
                    return Err(ConstellationError::TooClose { a, b, distance_m });
                }
                pairs.push(((a, b), distance_m));
            }
        }
        for (i, (a, da)) in pairs.iter().enumerate() {
            for (b, db) in &pairs[i + 1..] {
                if (da - db).abs() < MIN_DISTANCE_GAP_M {
                    return Err(ConstellationError::Symmetric {
                        a: *a,
                        b: *b,
                        difference_m: (da - db).abs(),
                    });
                }
            }
        }
        let mean = lights.iter().sum::<Vector3<f64>>() / lights.len() as f64;
        let spread = lights.iter().fold(nalgebra::Matrix3::zeros(), |m, l| {
            m + (l - mean) * (l - mean).transpose()
        });
        let mut ev: Vec<f64> = spread.symmetric_eigenvalues().iter().copied().collect();
        ev.sort_by(|a, b| b.total_cmp(a));
        if ev[1].max(0.0).sqrt() < MIN_SEPARATION_M / 2.0 {
            return Err(ConstellationError::Collinear);
        }
        Ok(Self { lights })
    }

    /// The LEDs, body FRD, metres.
    pub fn lights(&self) -> &[Vector3<f64>] {
        &self.lights
    }

    pub fn len(&self) -> usize {
        self.lights.len()
    }

    pub fn is_empty(&self) -> bool {
        self.lights.is_empty()
    }

    fn distance(&self, a: usize, b: usize) -> f64 {
        (self.lights[a] - self.lights[b]).norm()
    }

    /// Three LEDs of this constellation and three of `other` whose triangles have the same
    /// sides (each within [`MIN_DISTANCE_GAP_M`]), in corresponding order: the distances that
    /// label a cold start cannot tell those LEDs of the two vehicles apart (several vehicles,
    /// issue 28). `None` when every triangle of one differs from every triangle of the other.
    pub fn confusable_with(&self, other: &Constellation) -> Option<([usize; 3], [usize; 3])> {
        let triangles = |n: usize| {
            let mut t = Vec::new();
            for a in 0..n {
                for b in a + 1..n {
                    for c in b + 1..n {
                        t.push([a, b, c]);
                    }
                }
            }
            t
        };
        let orders = [
            [0, 1, 2],
            [0, 2, 1],
            [1, 0, 2],
            [1, 2, 0],
            [2, 0, 1],
            [2, 1, 0],
        ];
        let sides = |c: &Constellation, t: [usize; 3]| {
            [
                c.distance(t[0], t[1]),
                c.distance(t[1], t[2]),
                c.distance(t[2], t[0]),
            ]
        };
        for t in triangles(self.len()) {
            let mine = sides(self, t);
            for u in triangles(other.len()) {
                for o in &orders {
                    let v = [u[o[0]], u[o[1]], u[o[2]]];
                    let theirs = sides(other, v);
                    if (0..3).all(|k| (mine[k] - theirs[k]).abs() < MIN_DISTANCE_GAP_M) {
                        return Some((t, v));
                    }
                }
            }
        }
        None
    }
}

/// The rays of one camera in one frame (every blob that is not a static light).
#[derive(Debug, Clone, PartialEq)]
pub struct CameraRays {
    pub camera: usize,
    pub rays: Vec<Ray>,
}

/// Angle between a ray and the direction from its origin to `p`, radians.
pub(crate) fn angle_to(ray: &Ray, p: &Vector3<f64>) -> f64 {
    let v = p - ray.origin.0;
    v.cross(ray.dir.as_vector())
        .norm()
        .atan2(v.dot(ray.dir.as_vector()))
}

/// Rays labelled with the body points they see: `points[..n]` are the constellation's LEDs
/// (`light` < n is that LED), the rest the mean of LEDs whose images merge in a camera (a
/// ray labelled with one of them sees their blob).
#[derive(Debug, Clone, PartialEq, Default)]
pub struct Labelled {
    pub rays: Vec<LightRay>,
    pub points: Vec<Vector3<f64>>,
}

/// The body point of LEDs `members` merged into one blob: their mean (their blob's centroid
/// for LEDs of equal flux), its index in `points` (added once).
pub(crate) fn merged_point(
    points: &mut Vec<Vector3<f64>>,
    c: &Constellation,
    members: &[usize],
) -> usize {
    let p = members.iter().map(|&i| c.lights[i]).sum::<Vector3<f64>>() / members.len() as f64;
    if let Some(i) = points
        .iter()
        .skip(c.len())
        .position(|q| (q - p).norm() < 1e-12)
    {
        return c.len() + i;
    }
    points.push(p);
    points.len() - 1
}

/// Labels the rays from a predicted pose (`body_to_room`, centre of gravity `position`).
///
/// In each camera a ray may see one LED, or two LEDs predicted within `resolve_deg` of each
/// other merged into one blob. Its candidates: each LED within `predicted_gate_deg` (and
/// within half the angle to the next LED, so that the label is not a guess), and the mean
/// point of each such close pair within the gate plus half their separation. Candidates are
/// taken nearest first (in units of their gate), each LED once per camera. A lone LED's ray
/// keeps its sigma; an LED with another within `resolve_deg` is pulled towards it (sigma
/// widened by a quarter of their separation); a merged blob is labelled with the pair's mean
/// point (their centroid for equal fluxes) and its sigma widened by the separation / sqrt(12)
/// (where the centroid lies between them depends on their fluxes: uniform over the segment).
/// With `merged_blobs` off, an LED with another within `resolve_deg` is not labelled at all.
pub fn associate_predicted(
    cams: &[CameraRays],
    c: &Constellation,
    body_to_room: &Rotation3<f64>,
    position: &Vector3<f64>,
    params: &AssociationParams,
) -> Labelled {
    let leds: Vec<Vector3<f64>> = c
        .lights
        .iter()
        .map(|b| position + body_to_room * b)
        .collect();
    let mut out = Labelled {
        rays: Vec::new(),
        points: c.lights.clone(),
    };
    let resolve = params.resolve_deg.to_radians();
    let gate = params.predicted_gate_deg.to_radians();
    let n = leds.len();
    for cr in cams {
        let Some(origin) = cr.rays.first().map(|r| r.origin.0) else {
            continue;
        };
        let dirs: Vec<Vector3<f64>> = leds.iter().map(|p| (p - origin).normalize()).collect();
        let sep = |i: usize, j: usize| dirs[i].angle(&dirs[j]);
        let nearest: Vec<f64> = (0..n)
            .map(|i| {
                (0..n)
                    .filter(|&j| j != i)
                    .map(|j| sep(i, j))
                    .fold(f64::INFINITY, f64::min)
            })
            .collect();
        // (angle / its gate, LEDs it takes, ray).
        let mut cand: Vec<(f64, u32, usize)> = Vec::new();
        let nomerge = !params.merged_blobs;
        for (k, r) in cr.rays.iter().enumerate() {
            let d = r.dir.as_vector();
            for i in 0..n {
                let g = gate.min(nearest[i] / 2.0);
                let a = dirs[i].angle(d);
                if a <= g && !(nomerge && nearest[i] < resolve) {
                    cand.push((a / g, 1 << i, k));
                }
                for j in i + 1..n {
                    let s = sep(i, j);
                    if s >= resolve || nomerge {
                        continue;
                    }
                    let g = gate + s / 2.0;
                    let a = (dirs[i] + dirs[j]).normalize().angle(d);
                    if a <= g {
                        cand.push((a / g, (1 << i) | (1 << j), k));
                    }
                }
            }
        }
        cand.sort_by(|a, b| a.0.total_cmp(&b.0));
        let (mut led_used, mut ray_used) = (0u32, vec![false; cr.rays.len()]);
        for (_, mask, k) in cand {
            if led_used & mask != 0 || ray_used[k] {
                continue;
            }
            led_used |= mask;
            ray_used[k] = true;
            let mut ray = cr.rays[k];
            let members: Vec<usize> = (0..n).filter(|i| mask & (1 << i) != 0).collect();
            let light = if let [i, j] = members[..] {
                let s = sep(i, j) / 12f64.sqrt();
                ray.sigma = (ray.sigma * ray.sigma + s * s).sqrt();
                merged_point(&mut out.points, c, &members)
            } else {
                members[0]
            };
            out.rays.push(LightRay {
                camera: cr.camera,
                ray,
                light,
            });
        }
    }
    out
}

/// A point two cameras' rays agree on, with the rays (camera, ray index) through it.
#[derive(Debug, Clone)]
struct Candidate {
    point: Vector3<f64>,
    rays: Vec<(usize, usize)>,
    chi2: f64,
}

/// Labels the rays without a prior pose; empty when no three candidate points match the LEDs.
pub fn associate_cold(
    cams: &[CameraRays],
    c: &Constellation,
    tri: &TriangulationParams,
    params: &AssociationParams,
) -> Vec<LightRay> {
    let mut cands: Vec<Candidate> = Vec::new();
    for (ai, a) in cams.iter().enumerate() {
        for b in &cams[ai + 1..] {
            for (ka, ra) in a.rays.iter().enumerate() {
                for (kb, rb) in b.rays.iter().enumerate() {
                    // Rays that meet within their noise only (ghost pairs of two LEDs rarely do).
                    let Ok(fix) = triangulate(&[*ra, *rb], tri) else {
                        continue;
                    };
                    if fix.chi2 > tri.outlier_sigma * tri.outlier_sigma {
                        continue;
                    }
                    let p = fix.position.0;
                    let mut rays = vec![(a.camera, ka), (b.camera, kb)];
                    // The rays of the other cameras through the point.
                    for o in cams
                        .iter()
                        .filter(|o| o.camera != a.camera && o.camera != b.camera)
                    {
                        let best = o
                            .rays
                            .iter()
                            .enumerate()
                            .map(|(k, r)| (k, angle_to(r, &p) / r.sigma))
                            .min_by(|x, y| x.1.total_cmp(&y.1));
                        if let Some((k, s)) = best {
                            if s <= tri.outlier_sigma {
                                rays.push((o.camera, k));
                            }
                        }
                    }
                    rays.sort_unstable();
                    if cands.iter().any(|x| x.rays == rays) {
                        continue;
                    }
                    cands.push(Candidate {
                        point: p,
                        rays,
                        chi2: fix.chi2,
                    });
                }
            }
        }
    }
    // Points seen by more cameras, then the more consistent, first.
    cands.sort_by(|x, y| {
        y.rays
            .len()
            .cmp(&x.rays.len())
            .then(x.chi2.total_cmp(&y.chi2))
    });
    cands.truncate(MAX_CANDIDATES);
    let mut search = Search {
        c,
        cands: &cands,
        tol: params.match_tolerance_m,
        chosen: vec![None; c.len()],
        best: (0, f64::INFINITY, vec![None; c.len()]),
    };
    search.step(0, 0, 0.0);
    let (n, _, labels) = search.best;

    if n < super::pose6::MIN_LIGHTS {
        return Vec::new();
    }
    let mut out = Vec::new();
    for (light, cand) in labels.iter().enumerate() {
        let Some(ci) = cand else { continue };
        for (camera, k) in &cands[*ci].rays {
            if let Some(ray) = cams
                .iter()
                .find(|cr| cr.camera == *camera)
                .and_then(|cr| cr.rays.get(*k))
            {
                out.push(LightRay {
                    camera: *camera,
                    ray: *ray,
                    light,
                });
            }
        }
    }
    out
}

/// The interpretation tree: LED by LED, a candidate or none.
struct Search<'a> {
    c: &'a Constellation,
    cands: &'a [Candidate],
    tol: f64,
    chosen: Vec<Option<usize>>,
    /// Most LEDs labelled, smallest sum of squared distance errors, the labels.
    best: (usize, f64, Vec<Option<usize>>),
}

impl Search<'_> {
    fn step(&mut self, light: usize, n: usize, err: f64) {
        if light == self.c.len() {
            if n > self.best.0 || (n == self.best.0 && err < self.best.1) {
                self.best = (n, err, self.chosen.clone());
            }
            return;
        }
        // Even labelling every remaining LED cannot beat the best: stop.
        if n + (self.c.len() - light) < self.best.0 {
            return;
        }
        for ci in 0..self.cands.len() {
            let cand = &self.cands[ci];
            let mut e = 0.0;
            let mut ok = true;
            for (other, chosen) in self.chosen.iter().enumerate().take(light) {
                let Some(oi) = chosen else { continue };
                let o = &self.cands[*oi];
                // The same ray cannot see two LEDs.
                if *oi == ci || cand.rays.iter().any(|r| o.rays.contains(r)) {
                    ok = false;
                    break;
                }
                let d = (cand.point - o.point).norm() - self.c.distance(light, other);
                if d.abs() > self.tol {
                    ok = false;
                    break;
                }
                e += d * d;
            }
            if ok {
                self.chosen[light] = Some(ci);
                self.step(light + 1, n + 1, err + e);
                self.chosen[light] = None;
            }
        }
        self.step(light + 1, n, err);
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::geometry::{RoomDir, RoomPoint};

    pub(crate) const LEDS: [[f64; 3]; 4] = [
        [0.12, 0.0, -0.02],
        [-0.05, 0.10, -0.02],
        [-0.07, -0.08, -0.03],
        [0.03, 0.02, -0.09],
    ];

    fn cams() -> Vec<Vector3<f64>> {
        vec![
            Vector3::new(-3.0, 0.2, 1.0),
            Vector3::new(0.1, -4.0, 1.2),
            Vector3::new(2.5, 2.5, 2.0),
        ]
    }

    fn rays(rot: &Rotation3<f64>, p: &Vector3<f64>, extra: &[Vector3<f64>]) -> Vec<CameraRays> {
        let c = Constellation::new(&LEDS).unwrap();
        cams()
            .iter()
            .enumerate()
            .map(|(camera, o)| {
                let mut pts: Vec<Vector3<f64>> = c.lights().iter().map(|b| p + rot * b).collect();
                pts.extend_from_slice(extra);
                // Blob order is the image's, not the LEDs'.
                pts.reverse();
                CameraRays {
                    camera,
                    rays: pts
                        .iter()
                        .map(|x| Ray {
                            origin: RoomPoint(*o),
                            dir: RoomDir::new_normalize(x - o).unwrap(),
                            sigma: 1e-4,
                        })
                        .collect(),
                }
            })
            .collect()
    }

    fn labels_right(labelled: &[LightRay], rot: &Rotation3<f64>, p: &Vector3<f64>) -> bool {
        let c = Constellation::new(&LEDS).unwrap();
        labelled.iter().all(|lr| {
            let x = p + rot * c.lights()[lr.light];
            angle_to(&lr.ray, &x) < 1e-9
        })
    }

    #[test]
    fn two_constellations_sharing_a_triangle_are_confusable_and_others_not() {
        let a = Constellation::new(&[
            [0.224, 0.0, -0.032],
            [-0.112, 0.16, 0.096],
            [-0.144, -0.16, -0.064],
            [0.032, 0.048, -0.224],
        ])
        .unwrap();
        // The same LEDs turned and moved, one of them elsewhere: LEDs 0, 1, 3 of `a` are 2, 0, 1
        // of `b` (in that order).
        let r = Rotation3::from_euler_angles(0.3, -0.2, 1.1);
        let l = a.lights();
        let at = |v: &Vector3<f64>| {
            let p = r * v + Vector3::new(0.01, 0.02, 0.0);
            [p.x, p.y, p.z]
        };
        let b = Constellation::new(&[at(&l[1]), at(&l[3]), at(&l[0]), [0.0, -0.19, 0.05]]).unwrap();
        assert_eq!(a.confusable_with(&b), Some(([0, 1, 3], [2, 0, 1])));
        assert!(b.confusable_with(&a).is_some());
        // The 250 mm constellation of small-6dof against this 450 mm one: nothing in common.
        let small = Constellation::new(&[
            [0.12, 0.0, -0.02],
            [-0.064, 0.083, 0.038],
            [-0.09, -0.084, -0.047],
            [0.022, 0.012, -0.092],
        ])
        .unwrap();
        assert_eq!(a.confusable_with(&small), None);
    }

    #[test]
    fn a_symmetric_or_degenerate_constellation_is_refused() {
        assert!(Constellation::new(&LEDS).is_ok());
        let square = [
            [0.1, 0.0, 0.0],
            [0.0, 0.1, 0.0],
            [-0.1, 0.0, 0.0],
            [0.0, -0.1, 0.0],
        ];
        assert!(matches!(
            Constellation::new(&square),
            Err(ConstellationError::Symmetric { .. })
        ));
        let line = [[0.0, 0.0, 0.0], [0.05, 0.0, 0.0], [0.13, 0.0, 0.0]];
        assert_eq!(
            Constellation::new(&line),
            Err(ConstellationError::Collinear)
        );
        assert!(matches!(
            Constellation::new(&LEDS[..2]),
            Err(ConstellationError::Count { actual: 2 })
        ));
        let close = [[0.0, 0.0, 0.0], [0.01, 0.0, 0.0], [0.0, 0.13, 0.0]];
        assert!(matches!(
            Constellation::new(&close),
            Err(ConstellationError::TooClose { a: 0, b: 1, .. })
        ));
    }

    #[test]
    fn cold_association_labels_every_ray_despite_a_stray_light() {
        let c = Constellation::new(&LEDS).unwrap();
        let rot = Rotation3::from_euler_angles(0.2, -0.1, 2.9);
        let p = Vector3::new(0.3, -0.2, 1.1);
        let stray = [Vector3::new(0.5, 0.4, 0.0)];
        let cams = rays(&rot, &p, &stray);
        let l = associate_cold(
            &cams,
            &c,
            &TriangulationParams::default(),
            &AssociationParams::default(),
        );
        assert_eq!(l.len(), 12, "{l:?}");
        assert!(labels_right(&l, &rot, &p));
        // With one LED hidden from every camera the other three still give the labels.
        let mut hidden = cams.clone();
        for cr in &mut hidden {
            // The reversed order puts LED 3 right after the stray light.
            cr.rays.remove(1);
        }
        let l = associate_cold(
            &hidden,
            &c,
            &TriangulationParams::default(),
            &AssociationParams::default(),
        );
        assert_eq!(l.len(), 9);
        assert!(labels_right(&l, &rot, &p));
    }

    #[test]
    fn predicted_association_follows_the_pose_and_works_for_one_camera() {
        let c = Constellation::new(&LEDS).unwrap();
        let rot = Rotation3::from_euler_angles(0.0, 0.1, 1.0);
        let p = Vector3::new(0.0, 0.0, 1.0);
        let cams = rays(&rot, &p, &[]);
        // The prediction 1 cm and 1 degree off.
        let pred = Rotation3::from_euler_angles(0.0, 0.0, 0.0175) * rot;
        let l = associate_predicted(
            &cams[..1],
            &c,
            &pred,
            &(p + Vector3::new(0.01, 0.0, 0.0)),
            &AssociationParams::default(),
        );
        assert_eq!(l.rays.len(), 4);
        assert!(labels_right(&l.rays, &rot, &p));
        // A prediction far off labels nothing rather than the wrong LEDs.
        let l = associate_predicted(
            &cams,
            &c,
            &rot,
            &(p + Vector3::new(0.0, 0.0, 0.3)),
            &AssociationParams::default(),
        );
        assert!(l.rays.is_empty());
    }
}

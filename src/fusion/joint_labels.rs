//! Joint labelling of the rays while tracking: which ray sees which LED (or which merged pair),
//! chosen for all rays of all cameras at once against the predicted pose and its doubt.
//!
//! The joint compatibility branch and bound (JCBB) of Neira and Tardós, "Data association in
//! stochastic mapping using the joint compatibility test", IEEE Trans. Robotics and Automation
//! 17(6), 2001, with the pose as the state: the rays are the measurements, a label (one LED,
//! or the mean point of two LEDs predicted within `resolve_deg` of each other, whose blobs
//! merge) is a pairing, and a set of pairings is taken only when its stacked innovation is
//! compatible with the predicted pose's covariance: `nu^T (H P H^T + R)^-1 nu` within the
//! chi-square bound of its dimension. Among compatible sets the one with the most pairings,
//! then the smallest joint chi-square, wins. This is what a nearest-first labelling cannot do
//! when the prediction is degrees off and the LEDs sit a few pixels apart (a 250 mm body at
//! 4 m): each ray's nearest LED is then often the wrong one, but the wrong set does not fit one
//! pose. The joint chi-square is kept in information form (`c - b^T A^-1 b` with
//! `A = P^-1 + sum H^T R^-1 H`), so adding a pairing costs one 6x6 Cholesky.
//!
//! State and linearisation: the pose `(R, p)` (body FRD -> room, centre of gravity) perturbed
//! as `exp([theta]x) R`, `p + dp`, the 6-vector `[theta; dp]` (room frame, the small rotation
//! on the left as in `docs/conventions.md`). A body point `b` is at `X = p + R b`, and a ray
//! from `o` with direction `d` measures the two components of `d` across `u = (X - o) / |X - o|`.
//! Bounded work: at most [`MAX_NODES`] nodes of the tree per frame; the best set found by then
//! is taken (candidates are tried in the order of their own chi-square, so the first leaf is
//! the nearest-first answer).

use nalgebra::{
    Matrix2, Matrix2x6, Matrix3, Matrix6, Rotation3, SMatrix, Vector2, Vector3, Vector6,
};

use super::constellation::{merged_point, AssociationParams, CameraRays, Constellation, Labelled};
use super::pose6::LightRay;

/// Nodes of the search tree at most per frame.
pub const MAX_NODES: usize = 4096;
/// Another labelling with as many pairings within this joint chi-square of the best (3 sigma
/// of one more degree of freedom, the cold start's bound) whose pose differs makes the
/// labelling ambiguous.
pub const RIVAL_CHI2: f64 = 9.0;
/// Poses closer than this (metres, degrees) are the same pose: labellings that differ only in
/// a merged pair's label, say, are no rivals.
const SAME_POSE_M: f64 = 0.01;
const SAME_POSE_DEG: f64 = 1.0;
/// A pairing on its own: the 99.9 % point of chi-square with 2 degrees of freedom.
const INDIVIDUAL_CHI2: f64 = 13.8155;
/// The standard normal's 99.9 % point, for the joint bound (Wilson-Hilferty).
const Z_999: f64 = 3.0902;
/// No ray is paired with a point predicted farther from it than this, degrees, whatever the
/// prediction's doubt (beyond it the linearisation is not to be trusted).
const MAX_ANGLE_DEG: f64 = 10.0;

/// The predicted pose and its doubt.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PosePrior {
    /// Body FRD -> room.
    pub body_to_room: Rotation3<f64>,
    /// Centre of gravity, room frame, metres.
    pub position: Vector3<f64>,
    /// Covariance of `[theta; dp]` (rad^2, m^2; room frame).
    pub covariance: Matrix6<f64>,
}

/// The chi-square bound for `k` degrees of freedom at 99.9 % (Wilson-Hilferty).
fn chi2_bound(k: usize) -> f64 {
    let k = k as f64;
    let a = 2.0 / (9.0 * k);
    k * (1.0 - a + Z_999 * a.sqrt()).powi(3)
}

/// One possible label of one ray.
#[derive(Debug, Clone, Copy)]
struct Pairing {
    /// The LEDs it takes (bit i: LED i).
    mask: u32,
    /// Its ray's sigma (widened for a merged pair), rad.
    sigma: f64,
    nu: Vector2<f64>,
    h: Matrix2x6<f64>,
    chi2: f64,
}

/// What one label predicts in one camera.
struct Predicted {
    /// The LEDs it takes.
    mask: u32,
    /// The sigma a merged pair adds, rad.
    widen: f64,
    /// Its predicted direction, and the two unit vectors across it.
    u: Vector3<f64>,
    across: (Vector3<f64>, Vector3<f64>),
    /// The Jacobian of the ray's two components across `u` by `[theta; dp]`, and `H P H^T`.
    h: Matrix2x6<f64>,
    hph: Matrix2<f64>,
}

/// The joint state of a partial hypothesis.
#[derive(Debug, Clone, Copy)]
struct Info {
    a: Matrix6<f64>,
    b: Vector6<f64>,
    c: f64,
}

impl Info {
    fn with(&self, p: &Pairing) -> Self {
        let w = 1.0 / (p.sigma * p.sigma);
        Self {
            a: self.a + p.h.transpose() * p.h * w,
            b: self.b + p.h.transpose() * p.nu * w,
            c: self.c + p.nu.norm_squared() * w,
        }
    }

    /// `nu^T S^-1 nu` of the pairings so far.
    fn chi2(&self) -> Option<f64> {
        let chol = self.a.cholesky()?;
        Some(self.c - self.b.dot(&chol.solve(&self.b)))
    }
}

/// A complete labelling found: its pairings, joint chi-square and the linearised pose it
/// implies (`[theta; dp]` from the prediction, `A^-1 b`).
struct Leaf {
    pairings: usize,
    chi2: f64,
    state: Vector6<f64>,
}

struct Tree<'a> {
    rays: &'a [(usize, Vec<Pairing>)],
    used: Vec<u32>,
    chosen: Vec<Option<usize>>,
    nodes: usize,
    best: (usize, f64, Vec<Option<usize>>),
    /// Leaves with the most pairings so far (the rivals' candidates).
    leaves: Vec<Leaf>,
}

impl Tree<'_> {
    fn step(&mut self, k: usize, pairings: usize, info: &Info, chi2: f64) {
        self.nodes += 1;
        if k == self.rays.len() {
            if pairings > self.best.0 {
                self.leaves.clear();
            }
            if pairings >= self.best.0 {
                if let Some(chol) = info.a.cholesky() {
                    self.leaves.push(Leaf {
                        pairings,
                        chi2,
                        state: chol.solve(&info.b),
                    });
                }
            }
            if pairings > self.best.0 || (pairings == self.best.0 && chi2 < self.best.1) {
                self.best = (pairings, chi2, self.chosen.clone());
            }
            return;
        }
        // Even pairing every ray left cannot beat the best: stop.
        let left = self.rays[k..].iter().filter(|r| !r.1.is_empty()).count();
        if pairings + left < self.best.0 || self.nodes > MAX_NODES {
            return;
        }
        let (cam, options) = &self.rays[k];
        for (i, p) in options.iter().enumerate() {
            if self.used[*cam] & p.mask != 0 {
                continue;
            }
            let next = info.with(p);
            let Some(x2) = next.chi2() else { continue };
            if x2 > chi2_bound(2 * (pairings + 1)) {
                continue;
            }
            self.used[*cam] |= p.mask;
            self.chosen[k] = Some(i);
            self.step(k + 1, pairings + 1, &next, x2);
            self.chosen[k] = None;
            self.used[*cam] &= !p.mask;
        }
        self.step(k + 1, pairings, info, chi2);
    }
}

/// The two unit vectors across `u`.
fn across(u: &Vector3<f64>) -> (Vector3<f64>, Vector3<f64>) {
    let seed = if u.x.abs() < 0.9 {
        Vector3::x()
    } else {
        Vector3::y()
    };
    let e1 = u.cross(&seed).normalize();
    (e1, u.cross(&e1))
}

/// The joint labelling, and whether another one fits as well.
#[derive(Debug, Clone, PartialEq)]
pub struct JointLabels {
    pub labelled: Labelled,
    /// Another labelling pairs as many rays within [`RIVAL_CHI2`] of this one's joint
    /// chi-square and implies a pose 1 cm or 1 degree away: the rays and the prediction do not
    /// tell the two apart. With LEDs a few pixels apart and a prediction in doubt (the first
    /// frames after a start, a gap) a wrong labelling fits as well as the right one, and the
    /// pose refined from it claims a tenth of a degree.
    pub ambiguous: bool,
}

/// Labels every camera's rays jointly from the predicted pose and its doubt; `None` when the
/// prior's covariance is not positive definite. Rays left unpaired are left out (stray lights,
/// three LEDs in one blob).
pub fn associate_joint(
    cams: &[CameraRays],
    c: &Constellation,
    prior: &PosePrior,
    params: &AssociationParams,
) -> Option<Labelled> {
    label_joint(cams, c, prior, params).map(|j| j.labelled)
}

/// [`associate_joint`], and whether its labelling is ambiguous ([`JointLabels::ambiguous`]):
/// every complete labelling with the most pairings is kept with its linearised pose, and any
/// within [`RIVAL_CHI2`] of the best whose pose differs from the best's is a rival.
pub fn label_joint(
    cams: &[CameraRays],
    c: &Constellation,
    prior: &PosePrior,
    params: &AssociationParams,
) -> Option<JointLabels> {
    let p_inv = prior.covariance.cholesky()?.inverse();
    let n = c.len();
    let r = &prior.body_to_room;
    let resolve = params.resolve_deg.to_radians();
    let max_angle = MAX_ANGLE_DEG.to_radians();
    let leds: Vec<Vector3<f64>> = c.lights().iter().map(|b| prior.position + r * b).collect();
    // Per ray (camera slot, its pairings by their own chi-square); and the body point of each
    // mask.
    let mut rays: Vec<(usize, Vec<Pairing>)> = Vec::new();
    let mut source: Vec<(usize, usize)> = Vec::new();
    for (slot, cr) in cams.iter().enumerate() {
        let Some(origin) = cr.rays.first().map(|ray| ray.origin.0) else {
            continue;
        };
        let dirs: Vec<Vector3<f64>> = leds.iter().map(|x| (x - origin).normalize()).collect();
        // The labels this camera may see: each LED, and each pair predicted within resolve.
        let mut labels: Vec<(u32, Vector3<f64>, f64)> =
            (0..n).map(|i| (1u32 << i, c.lights()[i], 0.0)).collect();
        if params.merged_blobs {
            for i in 0..n {
                for j in i + 1..n {
                    let s = dirs[i].angle(&dirs[j]);
                    if s < resolve {
                        let mean = (c.lights()[i] + c.lights()[j]) / 2.0;
                        labels.push(((1 << i) | (1 << j), mean, s / 12f64.sqrt()));
                    }
                }
            }
        }
        // What each label predicts in this camera: its direction, the two directions across
        // it, the Jacobian and its share of the innovation's covariance (the same for every
        // ray of the camera).
        let predicted: Vec<Predicted> = labels
            .iter()
            .map(|(mask, b, widen)| {
                let rb = r * b;
                let v = prior.position + rb - origin;
                let rho = v.norm();
                let u = v / rho;
                let (e1, e2) = across(&u);
                // dX / d[theta; dp] = [-[R b]x, I].
                let mut jx = SMatrix::<f64, 3, 6>::zeros();
                jx.fixed_view_mut::<3, 3>(0, 0)
                    .copy_from(&(-rb.cross_matrix()));
                jx.fixed_view_mut::<3, 3>(0, 3)
                    .copy_from(&Matrix3::identity());
                let mut e = SMatrix::<f64, 2, 3>::zeros();
                e.set_row(0, &e1.transpose());
                e.set_row(1, &e2.transpose());
                let h = e * jx / rho;
                let hph = h * prior.covariance * h.transpose();
                Predicted {
                    mask: *mask,
                    widen: *widen,
                    u,
                    across: (e1, e2),
                    h,
                    hph,
                }
            })
            .collect();
        for (k, ray) in cr.rays.iter().enumerate() {
            let d = ray.dir.as_vector();
            let mut options = Vec::new();
            for Predicted {
                mask,
                widen,
                u,
                across: (e1, e2),
                h,
                hph,
            } in &predicted
            {
                if u.angle(d) > max_angle {
                    continue;
                }
                let nu = Vector2::new(e1.dot(d), e2.dot(d));
                let sigma = (ray.sigma * ray.sigma + widen * widen).sqrt();
                let s = hph + Matrix2::identity() * (sigma * sigma);
                let Some(s_inv) = s.try_inverse() else {
                    continue;
                };
                let chi2 = nu.dot(&(s_inv * nu));
                if chi2 <= INDIVIDUAL_CHI2 {
                    options.push(Pairing {
                        mask: *mask,
                        sigma,
                        nu,
                        h: *h,
                        chi2,
                    });
                }
            }
            options.sort_by(|a, b| a.chi2.total_cmp(&b.chi2));
            rays.push((slot, options));
            source.push((slot, k));
        }
    }
    let mut tree = Tree {
        rays: &rays,
        used: vec![0; cams.len()],
        chosen: vec![None; rays.len()],
        nodes: 0,
        best: (0, f64::INFINITY, vec![None; rays.len()]),
        leaves: Vec::new(),
    };
    let start = Info {
        a: p_inv,
        b: Vector6::zeros(),
        c: 0.0,
    };
    tree.step(0, 0, &start, 0.0);
    let (pairings, best_chi2) = (tree.best.0, tree.best.1);
    let best_state = tree
        .leaves
        .iter()
        .filter(|l| l.pairings == pairings)
        .min_by(|a, b| a.chi2.total_cmp(&b.chi2))
        .map(|l| l.state);
    let ambiguous = best_state.is_some_and(|x| {
        tree.leaves.iter().any(|l| {
            let d = l.state - x;
            l.pairings == pairings
                && l.chi2 <= best_chi2 + RIVAL_CHI2
                && (d.fixed_rows::<3>(0).norm() > SAME_POSE_DEG.to_radians()
                    || d.fixed_rows::<3>(3).norm() > SAME_POSE_M)
        })
    });
    let mut out = Labelled {
        rays: Vec::new(),
        points: c.lights().to_vec(),
    };
    for (k, choice) in tree.best.2.iter().enumerate() {
        let Some(i) = choice else { continue };
        let p = &rays[k].1[*i];
        let (slot, ri) = source[k];
        let cr = &cams[slot];
        let members: Vec<usize> = (0..n).filter(|m| p.mask & (1 << m) != 0).collect();
        let light = if members.len() == 1 {
            members[0]
        } else {
            merged_point(&mut out.points, c, &members)
        };
        let mut ray = cr.rays[ri];
        ray.sigma = p.sigma;
        out.rays.push(LightRay {
            camera: cr.camera,
            ray,
            light,
        });
    }
    Some(JointLabels {
        labelled: out,
        ambiguous,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::fusion::constellation::associate_predicted;
    use crate::fusion::triangulate::Ray;
    use crate::geometry::{RoomDir, RoomPoint};

    /// small-6dof's 250 mm constellation.
    const LEDS: [[f64; 3]; 4] = [
        [0.12, 0.0, -0.02],
        [-0.064, 0.083, 0.038],
        [-0.09, -0.084, -0.047],
        [0.022, 0.012, -0.092],
    ];

    /// Seeded normal and uniform deviates (the crate's test generator, as in `pose6`).
    struct Rng(rand_chacha::ChaCha8Rng);
    impl Rng {
        fn seeded(seed: u64) -> Self {
            use rand::SeedableRng;
            Self(rand_chacha::ChaCha8Rng::seed_from_u64(seed))
        }
        fn uniform(&mut self) -> f64 {
            rand::Rng::random(&mut self.0)
        }
        fn vector(&mut self, sigma: f64) -> Vector3<f64> {
            use rand_distr::{Distribution, StandardNormal};
            Vector3::from_fn(|_, _| StandardNormal.sample(&mut self.0)) * sigma
        }
    }

    /// Two cameras 4 to 5 m away; a ray per LED, or one per pair closer than `merge` (their
    /// mean point, as a merged blob's centroid), with 0.02 degrees of noise.
    fn frame(
        rot: &Rotation3<f64>,
        p: &Vector3<f64>,
        merge: f64,
        rng: &mut Rng,
    ) -> (Vec<CameraRays>, Vec<Vec<u32>>) {
        let c = Constellation::new(&LEDS).unwrap();
        let sigma = 0.02f64.to_radians();
        let mut truth = Vec::new();
        let cams = [Vector3::new(-4.0, 0.3, 1.0), Vector3::new(0.2, -4.6, 1.1)]
            .iter()
            .enumerate()
            .map(|(camera, o)| {
                let pts: Vec<Vector3<f64>> = c.lights().iter().map(|b| p + rot * b).collect();
                let dir = |x: &Vector3<f64>| (x - o).normalize();
                let mut blobs: Vec<(u32, Vector3<f64>)> = Vec::new();
                let mut taken = 0u32;
                for i in 0..pts.len() {
                    if taken & (1 << i) != 0 {
                        continue;
                    }
                    let partner = (i + 1..pts.len()).find(|&j| {
                        taken & (1 << j) == 0 && dir(&pts[i]).angle(&dir(&pts[j])) < merge
                    });
                    match partner {
                        Some(j) => {
                            taken |= (1 << i) | (1 << j);
                            blobs.push(((1 << i) | (1 << j), (pts[i] + pts[j]) / 2.0));
                        }
                        None => {
                            taken |= 1 << i;
                            blobs.push((1 << i, pts[i]));
                        }
                    }
                }
                blobs.reverse();
                truth.push(blobs.iter().map(|b| b.0).collect());
                CameraRays {
                    camera,
                    rays: blobs
                        .iter()
                        .map(|(_, x)| Ray {
                            origin: RoomPoint(*o),
                            dir: RoomDir::new_normalize(dir(x) + rng.vector(sigma / 2f64.sqrt()))
                                .unwrap(),
                            sigma,
                        })
                        .collect(),
                }
            })
            .collect();
        (cams, truth)
    }

    /// Whether every ray is labelled and with the LEDs it sees.
    fn right(l: &Labelled, cams: &[CameraRays], truth: &[Vec<u32>]) -> bool {
        let total: usize = cams.iter().map(|c| c.rays.len()).sum();
        l.rays.len() == total && none_wrong(l, cams, truth)
    }

    /// Whether every ray labelled is labelled with the LEDs it sees (some may be left out).
    fn none_wrong(l: &Labelled, cams: &[CameraRays], truth: &[Vec<u32>]) -> bool {
        let c = Constellation::new(&LEDS).unwrap();
        let mask_of = |light: usize| -> u32 {
            if light < c.len() {
                return 1 << light;
            }
            let p = l.points[light];
            let mut m = 0;
            for i in 0..c.len() {
                for j in i + 1..c.len() {
                    if ((c.lights()[i] + c.lights()[j]) / 2.0 - p).norm() < 1e-12 {
                        m = (1 << i) | (1 << j);
                    }
                }
            }
            m
        };
        l.rays.iter().all(|lr| {
            let cam = &cams[lr.camera];
            let k = cam.rays.iter().position(|r| r.dir == lr.ray.dir).unwrap();
            truth[lr.camera][k] == mask_of(lr.light)
        })
    }

    #[test]
    fn joint_labels_survive_a_prediction_degrees_off_where_nearest_first_does_not() {
        let c = Constellation::new(&LEDS).unwrap();
        let params = AssociationParams::default();
        let mut rng = Rng::seeded(0x2545_f491_4f6c_dd1d);
        // The prediction's doubt: 6 degrees and 15 mm (one sigma), as a 30 Hz track of a
        // 250 mm body at 4 m has it after a crowded second.
        let (sa, sp) = (6f64.to_radians(), 0.015);
        let mut cov = Matrix6::zeros();
        for i in 0..3 {
            cov[(i, i)] = sa * sa;
            cov[(i + 3, i + 3)] = sp * sp;
        }
        let (mut joint_right, mut greedy_right, mut cases) = (0, 0, 0);
        for _ in 0..400 {
            let rot = Rotation3::new(rng.vector(0.15) + Vector3::z() * rng.uniform() * 6.3);
            let p = Vector3::new(0.0, 0.0, 1.0) + rng.vector(0.4);
            let (cams, truth) = frame(&rot, &p, params.resolve_deg.to_radians() * 0.8, &mut rng);
            let pred_rot = Rotation3::new(rng.vector(sa)) * rot;
            let pred_p = p + rng.vector(sp);
            let prior = PosePrior {
                body_to_room: pred_rot,
                position: pred_p,
                covariance: cov,
            };
            let joint = associate_joint(&cams, &c, &prior, &params).unwrap();
            let greedy = associate_predicted(&cams, &c, &pred_rot, &pred_p, &params);
            cases += 1;
            joint_right += right(&joint, &cams, &truth) as usize;
            greedy_right += right(&greedy, &cams, &truth) as usize;
        }
        // Measured: joint 0.94 right, nearest first 0.47 (this seed).
        let (j, g) = (
            joint_right as f64 / cases as f64,
            greedy_right as f64 / cases as f64,
        );
        assert!(j > 0.85, "joint right in {j}, nearest first {g}");
        assert!(j > g + 0.2, "joint right in {j}, nearest first {g}");
    }

    #[test]
    fn a_sharp_prediction_labels_as_nearest_first_does() {
        let c = Constellation::new(&LEDS).unwrap();
        let params = AssociationParams::default();
        let mut rng = Rng::seeded(7);
        let mut cov = Matrix6::identity() * 1e-8;
        for i in 0..3 {
            cov[(i, i)] = 0.1f64.to_radians().powi(2);
        }
        for _ in 0..100 {
            let rot = Rotation3::new(rng.vector(0.15) + Vector3::z() * rng.uniform() * 6.3);
            let p = Vector3::new(0.0, 0.0, 1.0) + rng.vector(0.4);
            let (cams, truth) = frame(&rot, &p, params.resolve_deg.to_radians() * 0.8, &mut rng);
            let prior = PosePrior {
                body_to_room: rot,
                position: p,
                covariance: cov,
            };
            let joint = label_joint(&cams, &c, &prior, &params).unwrap();
            assert!(right(&joint.labelled, &cams, &truth));
            assert!(!joint.ambiguous);
        }
        // A covariance that is not positive definite is refused, not searched with.
        let bad = PosePrior {
            body_to_room: Rotation3::identity(),
            position: Vector3::zeros(),
            covariance: Matrix6::zeros(),
        };
        let (cams, _) = frame(&Rotation3::identity(), &Vector3::z(), 0.0, &mut rng);
        assert!(associate_joint(&cams, &c, &bad, &params).is_none());
    }

    #[test]
    fn a_labelling_the_prediction_cannot_vouch_for_is_flagged_and_the_others_are_right() {
        // A prediction 10 degrees and 5 cm in doubt (the frame after a start, or after a
        // gap): many labellings fit it. Those flagged are left; those not flagged must be right.
        let c = Constellation::new(&LEDS).unwrap();
        let params = AssociationParams::default();
        let mut rng = Rng::seeded(0x9e37_79b9_7f4a_7c15);
        let (sa, sp) = (10f64.to_radians(), 0.05);
        let mut cov = Matrix6::zeros();
        for i in 0..3 {
            cov[(i, i)] = sa * sa;
            cov[(i + 3, i + 3)] = sp * sp;
        }
        let (mut flagged, mut kept, mut kept_right) = (0, 0, 0);
        for _ in 0..300 {
            let rot = Rotation3::new(rng.vector(0.15) + Vector3::z() * rng.uniform() * 6.3);
            let p = Vector3::new(0.0, 0.0, 1.0) + rng.vector(0.4);
            let (cams, truth) = frame(&rot, &p, params.resolve_deg.to_radians() * 0.8, &mut rng);
            let prior = PosePrior {
                body_to_room: Rotation3::new(rng.vector(sa / 3f64.sqrt())) * rot,
                position: p + rng.vector(sp / 3f64.sqrt()),
                covariance: cov,
            };
            let joint = label_joint(&cams, &c, &prior, &params).unwrap();
            if joint.ambiguous {
                flagged += 1;
            } else {
                kept += 1;
                kept_right += none_wrong(&joint.labelled, &cams, &truth) as usize;
            }
        }
        // Measured (this seed): 31 flagged, 269 of 269 kept with no ray mislabelled. Beyond
        // the linearisation's range the test thins out: at 15 degrees 7 of the 240 kept are
        // mislabelled, at 25 degrees 34 of 154 (the pipeline's refinement and its gate on the
        // prediction are what is left there).
        let msg = format!("{flagged} flagged, {kept_right} of {kept} kept with no ray mislabelled");
        assert!(flagged > 0, "{msg}");
        eprintln!("{msg}");
        assert!(kept_right * 100 >= kept * 98, "{msg}");
    }

    #[test]
    fn the_chi2_bound_is_the_999_point() {
        // Tabulated 99.9 % points: 13.816 (2 dof), 18.467 (4), 26.124 (8), 29.588 (10).
        assert!((chi2_bound(2) - 13.816).abs() < 0.5);
        assert!((chi2_bound(4) - 18.467).abs() < 0.3);
        assert!((chi2_bound(8) - 26.124).abs() < 0.2);
        assert!((chi2_bound(10) - 29.588).abs() < 0.2);
    }
}

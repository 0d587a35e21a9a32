//! The rigid-body path of the fuser, with a constellation (`vehicle.lights_frd_m`): which ray
//! sees which LED (`fusion::constellation`: from the predicted pose while tracking, merged
//! blobs included, nearest first and jointly against the prediction's doubt,
//! `fusion::joint_labels`, the pose that explains the most rays and fits them and the
//! prediction best taken, and none when another labelling fits them and the prediction as
//! well (no cold start either then: the prediction has said the rays fit two poses; nor while a
//! pose was solved within the last 0.1 s: a frame whose tracking fails is coasted); without
//! one from the LEDs' distances between triangulated points, and when no three LEDs
//! triangulate, from every ray there is by hypothesise and verify on
//! three-ray poses, `fusion::hypotheses`), the pose with its 6x6 covariance
//! (`fusion::pose6`: Horn's registration, then Levenberg-Marquardt on the rays), then the
//! position filter on the centre of gravity and the attitude filter
//! (`fusion::attitude_filter`). When no pose can be solved but the LEDs are seen by two
//! cameras, a position-only fix: the rays labelled from the predicted pose, each moved by its
//! LED's lever arm under the predicted attitude (`p + R b` on the ray is `p` on the ray moved
//! by `-R b`), triangulated as one light, the attitude's doubt carried into the position's
//! covariance through those lever arms. The attitude for it is the autopilot's own
//! (`fusion::external_attitude`, its ATTITUDE at the capture time) when the link has one,
//! else, with `position_only`, our filter's prediction.

use nalgebra::{Matrix3, Matrix6, Rotation3, Vector3};

use std::sync::Arc;

use crate::fusion::associate::triangulate_rejecting;
use crate::fusion::constellation::{associate_cold, associate_predicted, Labelled};
use crate::fusion::external_attitude::{AttitudeFeed, ExternalAttitude};
use crate::fusion::hypotheses::{self, pose_difference};
use crate::fusion::joint_labels::{label_joint, PosePrior};
use crate::fusion::pose6::{refine_rejecting, register};
use crate::fusion::{
    triangulate, AssociationParams, AttitudeFilter, BodyAttitude, Constellation, Fix, GroupResult,
    LightRay, Pose6, PoseError, PositionFilter, Ray, TriangulationParams, Update,
};
use crate::geometry::RoomPoint;

/// Another cold pose within this chi-square of the best (3 sigma of one more degree of
/// freedom) that fits as many rays makes the start ambiguous.
const AMBIGUITY_CHI2: f64 = 9.0;

/// A position-only fix needs the predicted attitude within this doubt (one sigma of its worst
/// axis), degrees: beyond it the labels and the lever arms are both in doubt.
const POSITION_ONLY_MAX_ATTITUDE_SIGMA_DEG: f64 = 10.0;

/// Whether two labellings pair the same rays with the same body points.
fn same_labels(a: &Labelled, b: &Labelled) -> bool {
    let key = |l: &Labelled| {
        let mut v: Vec<(usize, [u64; 3], [u64; 3])> = l
            .rays
            .iter()
            .map(|r| {
                let d = r.ray.dir.as_vector();
                let p = l.points[r.light];
                (
                    r.camera,
                    [d.x.to_bits(), d.y.to_bits(), d.z.to_bits()],
                    [p.x.to_bits(), p.y.to_bits(), p.z.to_bits()],
                )
            })
            .collect();
        v.sort_unstable();
        v
    };
    key(a) == key(b)
}

/// A tracked pose farther from the prediction than this (Mahalanobis, squared; the 99.9 %
/// point of chi-square with 6 degrees of freedom) is a wrong labelling's.
const PRIOR_CHI2: f64 = 22.46;

/// A track whose last pose is this recent is not started again cold, microseconds: a cold
/// start, knowing nothing of the prediction, can label a crowded frame wrong with every ray
/// fitting (`small-6dof` closed loop: a pose 88 mm off at a sigma of 0.7 mm, within the
/// position filter's 5-sigma gate of a 20 mm prediction).
const COLD_START_AFTER_US: u64 = 100_000;

/// Counters of the rigid-body path.
#[derive(Debug, Clone, Default)]
pub struct BodyStats {
    /// Poses solved.
    pub poses: u64,
    /// Of them, labelled from the LEDs' distances (no usable prediction).
    pub cold: u64,
    /// Of them, from a three-ray pose verified on the other rays (no three LEDs triangulated).
    pub cold_from_rays: u64,
    /// Minimal three-ray solves run by cold starts, in all.
    pub minimal_solves: u64,
    /// Cold starts refused because two poses fit the rays.
    pub ambiguous: u64,
    /// Tracked poses refused because another labelling fits the rays and the prediction as
    /// well ([`crate::fusion::joint_labels::JointLabels::ambiguous`]).
    pub ambiguous_tracked: u64,
    /// Groups where fewer than three LEDs could be labelled.
    pub too_few_lights: u64,
    /// Poses refused by the refinement (rays missing their LEDs, not observable).
    pub pose_failed: u64,
    /// Attitudes outside the attitude filter's gate.
    pub attitude_rejected: u64,
    /// Rays dropped from poses as outliers (merged LEDs, stray lights).
    pub rays_dropped: u64,
    /// Position-only fixes: no pose, the centre of gravity from the rays and the predicted
    /// attitude.
    pub position_only: u64,
    /// Of them, made with the autopilot's attitude.
    pub position_only_autopilot: u64,
    /// Poses whose attitude the autopilot's disagreed with (beyond 3 sigma of both): until one
    /// agrees again, the autopilot's attitude is not used.
    pub autopilot_disagreed: u64,
}

/// What the body path made of one group.
pub(super) enum BodyOutcome {
    /// A pose, and the position filter's answer to it.
    Pose(Box<Pose6>, Update),
    /// No pose: the centre of gravity from the rays and the predicted attitude.
    PositionOnly(Box<PositionOnly>, Update),
    /// No pose; counted. `ambiguous`: because two poses fit the rays alike (tracked or cold).
    Nothing { ambiguous: bool },
}

/// A position-only fix: the centre of gravity (its covariance with the attitude's doubt), the
/// attitude it was made with (predicted), and the cameras whose rays it used.
pub(super) struct PositionOnly {
    pub fix: Fix,
    pub attitude: BodyAttitude,
    pub cameras: usize,
}

/// The rigid-body state of the fuser.
pub(super) struct BodyFusion {
    constellation: Constellation,
    association: AssociationParams,
    triangulation: TriangulationParams,
    pub(super) attitude: AttitudeFilter,
    pub(super) stats: BodyStats,
    /// The autopilot's attitude, when the link hands it on.
    autopilot: Option<Arc<AttitudeFeed>>,
    /// Whether the autopilot's attitude agreed with our last pose's (within 3 sigma of both):
    /// a heading not yet aligned, an estimator still converging, a reboot are not used.
    autopilot_agrees: bool,
    /// The angular acceleration noise (rad/s^2): how far the autopilot's attitude moves
    /// between its samples.
    angular_accel: f64,
}

impl BodyFusion {
    pub(super) fn new(
        constellation: Constellation,
        association: AssociationParams,
        triangulation: TriangulationParams,
        attitude: AttitudeFilter,
        angular_accel: f64,
    ) -> Self {
        Self {
            constellation,
            association,
            triangulation,
            attitude,
            stats: BodyStats::default(),
            autopilot: None,
            autopilot_agrees: false,
            angular_accel,
        }
    }

    /// The constellation's LEDs, body FRD, metres.
    pub(super) fn leds(&self) -> &[Vector3<f64>] {
        self.constellation.lights()
    }

    /// Position-only fixes from the autopilot's attitude in `feed` (with
    /// `autopilot_attitude`).
    pub(super) fn set_autopilot_attitude(&mut self, feed: Arc<AttitudeFeed>) {
        self.autopilot = Some(feed);
    }

    /// The variance of the autopilot's attitude `e` per axis (rad^2): its configured doubt
    /// and the interpolation's.
    fn autopilot_variance(&self, e: &ExternalAttitude) -> f64 {
        let sigma = self.association.autopilot_attitude_sigma_deg.to_radians();
        sigma * sigma + e.gap_sigma(self.angular_accel).powi(2)
    }

    /// The autopilot's attitude `e` at `t_us` as a [`BodyAttitude`] (the rates our filter's)
    /// with [`Self::autopilot_variance`]; `None` without one, when `autopilot_attitude` is off
    /// or while it disagrees with our last pose.
    fn autopilot_attitude(&self, e: Option<&ExternalAttitude>, t_us: u64) -> Option<BodyAttitude> {
        if !(self.association.autopilot_attitude && self.autopilot_agrees) {
            return None;
        }
        let e = e?;
        Some(BodyAttitude {
            body_to_room: e.body_to_room,
            covariance: Matrix3::identity() * self.autopilot_variance(e),
            ..self.attitude.state_at(t_us)
        })
    }

    /// The pose from labelled rays, started from the LEDs' triangulated positions.
    fn pose_registered(&mut self, labelled: &[LightRay]) -> Result<Pose6, PoseError> {
        let (mut body, mut room, mut w) = (Vec::new(), Vec::new(), Vec::new());
        for (i, b) in self.constellation.lights().iter().enumerate() {
            let rays: Vec<Ray> = labelled
                .iter()
                .filter(|l| l.light == i)
                .map(|l| l.ray)
                .collect();
            if let Ok(fix) = triangulate(&rays, &self.triangulation) {
                body.push(*b);
                room.push(fix.position.0);
                w.push(1.0 / fix.covariance.trace().max(1e-12));
            }
        }
        let start = register(&body, &room, &w).ok_or(PoseError::TooFewLights {
            required: crate::fusion::pose6::MIN_LIGHTS,
            actual: body.len(),
        })?;
        self.refine(labelled, start)
    }

    /// The pose with the rays labelled from a predicted pose `(r, p)`.
    fn pose_predicted(
        &mut self,
        g: &GroupResult,
        (r, p): (Rotation3<f64>, Vector3<f64>),
    ) -> Result<Pose6, PoseError> {
        let labelled =
            associate_predicted(&g.lights, &self.constellation, &r, &p, &self.association);
        self.refine_on(&labelled.rays, &labelled.points, (r, p))
    }

    /// The pose while tracking: the rays labelled jointly against the predicted pose and its
    /// doubt ([`associate_joint`]) and nearest first ([`associate_predicted`]); where the two
    /// differ, each set is refined, labelled again from its pose and refined once more, and
    /// the pose that explains the most rays, then fits them and the prediction best (its
    /// chi-square plus its Mahalanobis distance from the prediction), is taken.
    fn pose_tracked(&mut self, g: &GroupResult, prior: &PosePrior) -> Result<Pose6, PoseError> {
        let start = (prior.body_to_room, prior.position);
        let greedy = associate_predicted(
            &g.lights,
            &self.constellation,
            &start.0,
            &start.1,
            &self.association,
        );
        let joint = label_joint(&g.lights, &self.constellation, prior, &self.association);
        if joint.as_ref().is_some_and(|j| j.ambiguous) {
            self.stats.ambiguous_tracked += 1;
            return Err(PoseError::Ambiguous);
        }
        let joint = joint.map(|j| j.labelled);
        let Some(joint) = joint.filter(|j| !same_labels(j, &greedy)) else {
            return self.refine_on(&greedy.rays, &greedy.points, start);
        };
        let Some(p_inv) = prior.covariance.cholesky().map(|c| c.inverse()) else {
            return self.refine_on(&greedy.rays, &greedy.points, start);
        };
        let distance = |p: &Pose6| -> f64 {
            let mut d = nalgebra::Vector6::zeros();
            d.fixed_rows_mut::<3>(0)
                .copy_from(&(p.body_to_room * prior.body_to_room.inverse()).scaled_axis());
            d.fixed_rows_mut::<3>(3)
                .copy_from(&(p.position.0 - prior.position));
            d.dot(&(p_inv * d))
        };
        let mut best: Option<(Pose6, f64)> = None;
        let mut last = None;
        for labelled in [joint, greedy] {
            let solved = self
                .refine_on(&labelled.rays, &labelled.points, start)
                .and_then(|first| self.pose_predicted(g, (first.body_to_room, first.position.0)));
            match solved.map(|p| {
                let d = distance(&p);
                (p, d)
            }) {
                Ok((p, d)) if d <= PRIOR_CHI2 => {
                    let score = p.chi2 + d;
                    let better = best.as_ref().is_none_or(|(b, s)| {
                        p.residuals.len() > b.residuals.len()
                            || (p.residuals.len() == b.residuals.len() && score < *s)
                    });
                    if better {
                        best = Some((p, score));
                    }
                }
                Ok(_) => {}
                Err(e) => last = Some(e),
            }
        }
        match (best, last) {
            (Some((p, _)), _) => Ok(p),
            (None, Some(e)) => Err(e),
            (None, None) => Err(PoseError::TooFewLights {
                required: crate::fusion::pose6::MIN_LIGHTS,
                actual: 0,
            }),
        }
    }

    /// The pose without a prediction: labelled from the LEDs' distances, then labelled again
    /// from that first pose as tracking would (the 4th LED seen by one camera only, merged
    /// LEDs) and solved once more; when no three LEDs triangulate, from the three-ray pose
    /// that explains the most rays, labelled and solved the same way. Counts why when there
    /// is none.
    fn pose_cold(&mut self, g: &GroupResult) -> Option<Pose6> {
        let labelled = associate_cold(
            &g.lights,
            &self.constellation,
            &self.triangulation,
            &self.association,
        );
        let from_points = (!labelled.is_empty())
            .then(|| {
                self.pose_registered(&labelled)
                    .and_then(|first| {
                        self.pose_predicted(g, (first.body_to_room, first.position.0))
                    })
                    .ok()
            })
            .flatten();
        if let Some(p) = from_points {
            self.stats.cold += 1;
            return Some(p);
        }
        // The search verifies a pose on every ray, merged blobs included: without them a
        // wrong pose that explains the few rays left beats the right one, which cannot explain
        // the merged blobs (small-6dof with merged_blobs off: 43 degrees of roll RMS).
        if !self.association.merged_blobs {
            self.stats.too_few_lights += 1;
            return None;
        }
        let search = hypotheses::search(&g.lights, &self.constellation, &self.association);
        self.stats.minimal_solves += search.solves as u64;
        // Each candidate refined on every ray it labels; the most rays, then the smallest
        // chi-square, unless another pose (1 cm or 1 degree away) fits as many rays within
        // AMBIGUITY_CHI2 of it.
        let mut solved: Vec<Pose6> = search
            .candidates
            .iter()
            .filter_map(|h| self.pose_predicted(g, (h.body_to_room, h.position)).ok())
            .collect();
        solved.sort_by(|a, b| {
            b.residuals
                .len()
                .cmp(&a.residuals.len())
                .then(a.chi2.total_cmp(&b.chi2))
        });
        let Some(best) = solved.first() else {
            if search.candidates.is_empty() {
                self.stats.too_few_lights += 1;
            } else {
                self.stats.pose_failed += 1;
            }
            return None;
        };
        let rival = solved.iter().skip(1).any(|p| {
            let (d, angle) = pose_difference(
                (&p.body_to_room, &p.position.0),
                (&best.body_to_room, &best.position.0),
            );
            p.residuals.len() == best.residuals.len()
                && p.chi2 <= best.chi2 + AMBIGUITY_CHI2
                && (d > 0.01 || angle > 1f64.to_radians())
        });
        if rival {
            self.stats.ambiguous += 1;
            return None;
        }
        self.stats.cold += 1;
        self.stats.cold_from_rays += 1;
        Some(solved.swap_remove(0))
    }

    /// The refinement with the merged or stray rays dropped.
    fn refine(
        &mut self,
        labelled: &[LightRay],
        start: (Rotation3<f64>, Vector3<f64>),
    ) -> Result<Pose6, PoseError> {
        let leds = self.constellation.lights().to_vec();
        self.refine_on(labelled, &leds, start)
    }

    /// [`Self::refine`] on rays labelled with `points` (the LEDs, then merged blobs' points).
    fn refine_on(
        &mut self,
        labelled: &[LightRay],
        points: &[Vector3<f64>],
        start: (Rotation3<f64>, Vector3<f64>),
    ) -> Result<Pose6, PoseError> {
        let (pose, dropped) = refine_rejecting(
            labelled,
            points,
            start,
            self.triangulation.max_residual_deg,
            self.triangulation.outlier_sigma,
        )?;
        self.stats.rays_dropped += dropped as u64;
        Ok(pose)
    }

    /// Compares our pose's attitude with the autopilot's `e` at its time: the autopilot's is
    /// used only while the last such comparison agreed within 3 sigma of both doubts.
    fn check_autopilot(&mut self, e: Option<&ExternalAttitude>, pose: &Pose6) {
        let Some(e) = e else {
            return;
        };
        let ours = crate::link::messages::largest_sigma(&pose.attitude_covariance());
        let bound = 3.0 * (self.autopilot_variance(e) + ours * ours).sqrt();
        let angle = (pose.body_to_room * e.body_to_room.inverse()).angle();
        let agrees = angle <= bound;
        if !agrees {
            self.stats.autopilot_disagreed += 1;
        }
        self.autopilot_agrees = agrees;
    }

    /// The centre of gravity from the rays labelled by the predicted position `p` and an
    /// attitude, each ray moved by its LED's lever arm under it: the autopilot's at the
    /// capture time (`autopilot`) when there is one, else (with `position_only`) the
    /// predicted `r`;
    /// `None` without two cameras, with our attitude older than the filters bridge or in more
    /// doubt than [`POSITION_ONLY_MAX_ATTITUDE_SIGMA_DEG`].
    fn position_only(
        &self,
        g: &GroupResult,
        (r, p): (Option<Rotation3<f64>>, Vector3<f64>),
        autopilot: Option<BodyAttitude>,
        max_gap_us: u64,
    ) -> Option<PositionOnly> {
        let t = g.capture_us;
        let attitude = match autopilot {
            Some(a) => a,
            None => {
                let r = r.filter(|_| self.association.position_only)?;
                let fresh = self
                    .attitude
                    .state_time_us()
                    .is_some_and(|t0| t >= t0 && t - t0 <= max_gap_us);
                if !fresh {
                    return None;
                }
                let mut a = self.attitude.state_at(t);
                a.body_to_room = r;
                a
            }
        };
        let doubt = crate::link::messages::largest_sigma(&attitude.covariance);
        // A NaN doubt (a covariance not finite) is no doubt measured: refused as well.
        if doubt.is_nan() || doubt > POSITION_ONLY_MAX_ATTITUDE_SIGMA_DEG.to_radians() {
            return None;
        }
        let r = attitude.body_to_room;
        let labelled =
            associate_predicted(&g.lights, &self.constellation, &r, &p, &self.association);
        let moved = |rot: &Rotation3<f64>, keep: &[usize]| -> Vec<(usize, Ray)> {
            keep.iter()
                .map(|&i| {
                    let l = &labelled.rays[i];
                    let origin = RoomPoint(l.ray.origin.0 - rot * labelled.points[l.light]);
                    (i, Ray { origin, ..l.ray })
                })
                .collect()
        };
        let all: Vec<usize> = (0..labelled.rays.len()).collect();
        // Triangulated as one light's rays, outliers dropped; the indices of the kept ones.
        let (fix, kept, _) = triangulate_rejecting(moved(&r, &all), &self.triangulation);
        let mut fix = fix.ok()?;
        let mut cameras: Vec<usize> = kept.iter().map(|&i| labelled.rays[i].camera).collect();
        cameras.sort_unstable();
        cameras.dedup();
        if cameras.len() < 2 {
            return None;
        }
        // The attitude's doubt through the lever arms: d position / d theta by central
        // differences on the kept rays.
        let h = 1e-4;
        let mut j = Matrix3::zeros();
        for k in 0..3 {
            let mut d = Vector3::zeros();
            d[k] = h;
            let at = |d: Vector3<f64>| -> Option<Vector3<f64>> {
                let rays: Vec<Ray> = moved(&(Rotation3::new(d) * r), &kept)
                    .into_iter()
                    .map(|(_, ray)| ray)
                    .collect();
                triangulate(&rays, &self.triangulation)
                    .ok()
                    .map(|f| f.position.0)
            };
            j.set_column(k, &((at(d)? - at(-d)?) / (2.0 * h)));
        }
        fix.covariance += j * attitude.covariance * j.transpose();
        Some(PositionOnly {
            fix,
            attitude,
            cameras: cameras.len(),
        })
    }

    /// Solves the group's pose and feeds both filters; without a pose, a position-only fix
    /// feeds the position filter.
    pub(super) fn fuse(&mut self, g: &GroupResult, position: &mut PositionFilter) -> BodyOutcome {
        let t = g.capture_us;
        // The autopilot's attitude, read once: for the prediction, a position-only fix, and
        // the comparison with our pose.
        let external = self.autopilot.as_ref().and_then(|f| f.at(t));
        let autopilot = self.autopilot_attitude(external.as_ref(), t);
        let prior = (position.is_initialised() && self.attitude.is_initialised()).then(|| {
            let (x, p) = position.predicted(t);
            // Our attitude predicted, or the autopilot's where it is in less doubt (after
            // frames without a pose ours widens by the frame; the autopilot's gyros hold it).
            let ours = self.attitude.state_at(t);
            let a = match autopilot {
                Some(ap)
                    if crate::link::messages::largest_sigma(&ap.covariance)
                        < crate::link::messages::largest_sigma(&ours.covariance) =>
                {
                    ap
                }
                _ => ours,
            };
            let mut covariance = Matrix6::zeros();
            covariance
                .fixed_view_mut::<3, 3>(0, 0)
                .copy_from(&a.covariance);
            covariance
                .fixed_view_mut::<3, 3>(3, 3)
                .copy_from(&p.fixed_view::<3, 3>(0, 0));
            PosePrior {
                body_to_room: a.body_to_room,
                position: Vector3::new(x[0], x[1], x[2]),
                covariance,
            }
        });
        let predicted = prior.map(|p| (p.body_to_room, p.position));
        let tracked = prior.map(|prior| self.pose_tracked(g, &prior));
        // An ambiguous labelling is not started again cold: the prediction already says the
        // rays fit two poses, and the cold start, which knows less, would pick one of them.
        let ambiguous = matches!(tracked, Some(Err(PoseError::Ambiguous)));
        let tracked = tracked.and_then(Result::ok);
        let cold_ambiguous_before = self.stats.ambiguous;
        // While a pose was solved lately (the track alive), no cold start: one frame whose
        // tracking fails is coasted or bridged, not restarted from the rays alone.
        let alive = self
            .attitude
            .state_time_us()
            .is_some_and(|t0| t >= t0 && t - t0 <= COLD_START_AFTER_US);
        let cold = || (!ambiguous && !alive).then(|| self.pose_cold(g)).flatten();
        let Some(pose) = tracked.or_else(cold) else {
            let ambiguous = ambiguous || self.stats.ambiguous > cold_ambiguous_before;
            // The position predicted even when our attitude is not (the autopilot's may be).
            let p = position.is_initialised().then(|| {
                let (x, _) = position.predicted(t);
                Vector3::new(x[0], x[1], x[2])
            });
            let r = predicted.map(|(r, _)| r);
            let Some(fix) =
                p.and_then(|p| self.position_only(g, (r, p), autopilot, position.max_gap_us()))
            else {
                return BodyOutcome::Nothing { ambiguous };
            };
            self.stats.position_only += 1;
            // A fix is made with the autopilot's attitude whenever there is one.
            if autopilot.is_some() {
                self.stats.position_only_autopilot += 1;
            }
            let u = position.update(t, &fix.fix.position.0, &fix.fix.covariance);
            return BodyOutcome::PositionOnly(Box::new(fix), u);
        };
        self.stats.poses += 1;
        self.check_autopilot(external.as_ref(), &pose);
        let epoch = position.epoch();
        let u = position.update(t, &pose.position.0, &pose.position_covariance());
        match u {
            Update::Accepted | Update::Initialised => {
                if position.epoch() != epoch {
                    self.attitude.restart();
                }
                let a = self
                    .attitude
                    .update(t, &pose.body_to_room, &pose.attitude_covariance());
                if matches!(a, Update::Rejected { .. }) {
                    self.stats.attitude_rejected += 1;
                }
            }
            Update::Rejected { .. } | Update::OutOfOrder => {}
        }
        BodyOutcome::Pose(Box::new(pose), u)
    }
}

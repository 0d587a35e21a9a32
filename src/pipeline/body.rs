//! The rigid-body path of the fuser, with a constellation (`vehicle.lights_frd_m`): which ray
//! sees which LED (`fusion::constellation`: from the predicted pose while tracking, from the
//! LEDs' distances otherwise), the pose with its 6x6 covariance (`fusion::pose6`: Horn's
//! registration, then Levenberg-Marquardt on the rays), then the position filter on the
//! centre of gravity and the attitude filter (`fusion::attitude_filter`).

use nalgebra::{Rotation3, Vector3};

use crate::fusion::constellation::{associate_cold, associate_predicted};
use crate::fusion::pose6::{refine_rejecting, register};
use crate::fusion::{
    triangulate, AssociationParams, AttitudeFilter, Constellation, GroupResult, LightRay, Pose6,
    PoseError, PositionFilter, Ray, TriangulationParams, Update,
};

/// Counters of the rigid-body path.
#[derive(Debug, Clone, Default)]
pub struct BodyStats {
    /// Poses solved.
    pub poses: u64,
    /// Of them, labelled from the LEDs' distances (no usable prediction).
    pub cold: u64,
    /// Groups where fewer than three LEDs could be labelled.
    pub too_few_lights: u64,
    /// Poses refused by the refinement (rays missing their LEDs, not observable).
    pub pose_failed: u64,
    /// Attitudes outside the attitude filter's gate.
    pub attitude_rejected: u64,
    /// Rays dropped from poses as outliers (merged LEDs, stray lights).
    pub rays_dropped: u64,
}

/// What the body path made of one group.
pub(super) enum BodyOutcome {
    /// A pose, and the position filter's answer to it.
    Pose(Box<Pose6>, Update),
    /// No pose; counted.
    Nothing,
}

/// The rigid-body state of the fuser.
pub(super) struct BodyFusion {
    constellation: Constellation,
    association: AssociationParams,
    triangulation: TriangulationParams,
    pub(super) attitude: AttitudeFilter,
    pub(super) stats: BodyStats,
}

impl BodyFusion {
    pub(super) fn new(
        constellation: Constellation,
        association: AssociationParams,
        triangulation: TriangulationParams,
        attitude: AttitudeFilter,
    ) -> Self {
        Self {
            constellation,
            association,
            triangulation,
            attitude,
            stats: BodyStats::default(),
        }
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
        self.refine(&labelled, (r, p))
    }

    /// The pose without a prediction: labelled from the LEDs' distances, then labelled again
    /// from that first pose as tracking would (the 4th LED seen by one camera only, LEDs merged
    /// in a camera left out) and solved once more. Counts why when there is none.
    fn pose_cold(&mut self, g: &GroupResult) -> Option<Pose6> {
        let labelled = associate_cold(
            &g.lights,
            &self.constellation,
            &self.triangulation,
            &self.association,
        );
        if labelled.is_empty() {
            self.stats.too_few_lights += 1;
            return None;
        }
        let pose = self
            .pose_registered(&labelled)
            .and_then(|first| self.pose_predicted(g, (first.body_to_room, first.position.0)));
        match pose {
            Ok(p) => {
                self.stats.cold += 1;
                Some(p)
            }
            Err(_) => {
                self.stats.pose_failed += 1;
                None
            }
        }
    }

    /// The refinement with the merged or stray rays dropped.
    fn refine(
        &mut self,
        labelled: &[LightRay],
        start: (Rotation3<f64>, Vector3<f64>),
    ) -> Result<Pose6, PoseError> {
        let (pose, dropped) = refine_rejecting(
            labelled,
            self.constellation.lights(),
            start,
            self.triangulation.max_residual_deg,
            self.triangulation.outlier_sigma,
        )?;
        self.stats.rays_dropped += dropped as u64;
        Ok(pose)
    }

    /// Solves the group's pose and feeds both filters.
    pub(super) fn fuse(&mut self, g: &GroupResult, position: &mut PositionFilter) -> BodyOutcome {
        let t = g.capture_us;
        let predicted = (position.is_initialised() && self.attitude.is_initialised()).then(|| {
            let (x, _) = position.predicted(t);
            (self.attitude.predicted(t), Vector3::new(x[0], x[1], x[2]))
        });
        let tracked = predicted.and_then(|rp| self.pose_predicted(g, rp).ok());
        let Some(pose) = tracked.or_else(|| self.pose_cold(g)) else {
            return BodyOutcome::Nothing;
        };
        self.stats.poses += 1;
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

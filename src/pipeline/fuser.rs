//! Grouping, triangulation and filtering of the cameras' rays (`fusion::associate`,
//! `fusion::triangulate`, `fusion::filter`), with the counters that say why no estimate came.

use super::body::{BodyFusion, BodyOutcome, BodyStats};
use super::{ranked, PipelineSetup};
use crate::fusion::{
    Associator, AttitudeFilter, Fix, FixKind, GroupResult, Observation, OutgoingEstimate, Pose6,
    PositionFilter, Ray, Update,
};
use crate::geometry::{RoomPoint, RoomVelocity};

/// Fusion counters.
#[derive(Debug, Clone, Default)]
pub struct FusionStats {
    pub groups: u64,
    pub fixes: u64,
    pub no_fix: u64,
    pub rays_rejected: u64,
    pub filter_rejected: u64,
    pub resets: u64,
    /// Single rays fused by the filter (cameras not triggered together).
    pub single_rays: u64,
    /// Single rays not fused because no other camera had seen the light within
    /// `lost_timeout_ms` (one camera alone cannot hold the position along its ray).
    pub single_rays_refused: u64,
    /// Fixes older than the filter's state, dropped.
    pub out_of_order: u64,
    /// Groups closed more than `lost_timeout_ms` after their last observation arrived (a
    /// camera missing when every source paused: the group waited for the next observation),
    /// dropped: their estimate would go out stamped that long ago.
    pub stale_groups: u64,
    /// Groups without a fix, by reason.
    pub too_few_rays: u64,
    pub near_parallel: u64,
    pub rays_miss: u64,
    pub other_no_fix: u64,
    /// With a constellation: estimates from a pose, and position-only ones (no pose: the
    /// centre of gravity from the rays and the predicted attitude).
    pub poses: u64,
    pub position_only: u64,
    /// With a constellation, groups seen by two cameras or more without a pose: two poses fit
    /// the rays alike (ambiguous labellings, cold or tracked), or none could be solved (too
    /// few LEDs told apart, or the rays did not fit one).
    pub ambiguous_poses: u64,
    pub no_pose: u64,
}

impl FusionStats {
    /// Why the fuser made no estimate from the groups since `before`, largest count first.
    pub fn why_no_estimate(&self, before: &FusionStats) -> String {
        let d = |a: u64, b: u64| a.saturating_sub(b);
        let mut reasons = [
            (
                d(self.too_few_rays, before.too_few_rays),
                "fewer than 2 cameras with a ray",
            ),
            (
                d(self.near_parallel, before.near_parallel),
                "rays too parallel (fusion.triangulation.min_parallax_deg)",
            ),
            (
                d(self.rays_miss, before.rays_miss),
                "rays miss each other (fusion.triangulation.max_residual_deg)",
            ),
            (
                d(self.rays_rejected, before.rays_rejected),
                "rays dropped as outliers",
            ),
            (
                d(self.filter_rejected, before.filter_rejected),
                "fixes outside the filter's gate (fusion.gate_sigma)",
            ),
            (
                d(self.single_rays_refused, before.single_rays_refused),
                "single rays with no other camera recent",
            ),
            (
                d(self.out_of_order, before.out_of_order),
                "fixes older than the last",
            ),
            (
                d(self.other_no_fix, before.other_no_fix),
                "other triangulation failures",
            ),
            (
                d(self.stale_groups, before.stale_groups),
                "groups closed after link.lost_timeout_ms",
            ),
            (
                d(self.ambiguous_poses, before.ambiguous_poses),
                "two poses fit the LEDs' rays alike",
            ),
            (
                d(self.no_pose, before.no_pose),
                "no pose from the LEDs' rays",
            ),
        ];
        let groups = d(self.groups, before.groups);
        let parts = ranked(&mut reasons, |n, why| format!("{why} ({n})"));
        if parts.is_empty() {
            format!("{groups} groups of rays, none gave a reason")
        } else {
            format!("{groups} groups of rays: {}", parts.join(", "))
        }
    }
}

/// One estimate with the raw fix it came from (`None` for a single ray fused by the filter),
/// or with a constellation the raw pose.
#[derive(Debug, Clone)]
pub struct FusedEstimate {
    pub estimate: OutgoingEstimate,
    pub fix: Option<Fix>,
    pub pose: Option<Box<Pose6>>,
    pub cameras: Vec<usize>,
}

/// The raw measurement behind an estimate, for the estimates' CSV: the fix's or the pose's
/// RMS ray residual (degrees), the rays in it, and its position (the light's, or with a
/// constellation the centre of gravity's); `None` for a single ray fused by the filter.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RawMeasurement {
    pub rms_residual_deg: f64,
    pub rays: usize,
    pub position: crate::geometry::RoomPoint,
}

impl FusedEstimate {
    pub fn raw(&self) -> Option<RawMeasurement> {
        if let Some(p) = &self.pose {
            return Some(RawMeasurement {
                rms_residual_deg: p.rms_residual().to_degrees(),
                rays: p.residuals.len(),
                position: p.position,
            });
        }
        self.fix.as_ref().map(|f| RawMeasurement {
            rms_residual_deg: f.rms_residual().to_degrees(),
            rays: f.residuals.len(),
            position: f.position,
        })
    }
}

/// Rays of different cameras at most this far apart in capture time may start the filter when
/// the cameras are not triggered together, microseconds.
const INIT_WINDOW_US: u64 = 50_000;
/// Speed assumed when initialising from rays taken at different times, m/s.
const INIT_SPEED: f64 = 2.0;

/// Grouping, triangulation and filtering.
pub struct Fuser {
    assoc: Associator,
    filter: PositionFilter,
    params: crate::fusion::TriangulationParams,
    latest: Vec<Option<(u64, Ray)>>,
    lost_timeout_us: u64,
    seq: u64,
    /// With a constellation: the pose path and the attitude filter.
    body: Option<BodyFusion>,
    /// Fuse a lone camera's ray even when no other camera has seen the light lately.
    lone_rays: bool,
    pub stats: FusionStats,
}

impl Fuser {
    pub fn new(setup: &PipelineSetup) -> Self {
        let f = &setup.fusion;
        let n = setup.cameras.len();
        Self {
            assoc: Associator::new(n, f.group_window_us, f.group_timeout_us, f.triangulation),
            filter: PositionFilter::new(f.accel_noise, f.gate_sigma, setup.lost_timeout_us),
            params: f.triangulation,
            latest: vec![None; n],
            lost_timeout_us: setup.lost_timeout_us,
            seq: 0,
            body: setup.constellation.clone().map(|c| {
                BodyFusion::new(
                    c,
                    f.constellation,
                    f.triangulation,
                    AttitudeFilter::new(f.angular_accel_noise, f.gate_sigma, setup.lost_timeout_us),
                    f.angular_accel_noise,
                )
            }),
            lone_rays: false,
            stats: FusionStats::default(),
        }
    }

    /// With a constellation, position-only fixes from the autopilot's attitude in `feed`
    /// (the link fills it from ATTITUDE) when no pose can be solved
    /// (`fusion.constellation.autopilot_attitude`).
    pub fn use_autopilot_attitude(
        &mut self,
        feed: std::sync::Arc<crate::fusion::external_attitude::AttitudeFeed>,
    ) {
        if let Some(b) = self.body.as_mut() {
            b.set_autopilot_attitude(feed);
        }
    }

    /// Fuses a lone camera's ray even when no other camera has seen the light within
    /// `lost_timeout_ms` (by default such a ray is refused: one camera does not hold the
    /// position along its ray). Several vehicles need it: their rays across that camera's
    /// line of sight still tell them apart there, while the covariance grows along it and the
    /// link's `max_sigma_m` withholds what is too uncertain to send.
    pub fn fuse_lone_rays(&mut self) {
        self.lone_rays = true;
    }

    /// The rigid-body path's counters (`None` with one light).
    pub fn body_stats(&self) -> Option<&BodyStats> {
        self.body.as_ref().map(|b| &b.stats)
    }

    /// The estimate of the filters' state at the group's time.
    fn estimate(&mut self, g: &GroupResult, now_us: u64, cameras: usize) -> OutgoingEstimate {
        self.seq += 1;
        // For the capture time, with the doubt it has then: after a rejected update the filter's
        // state is older than the group (it carried the last accepted attitude as it was).
        let attitude = self
            .body
            .as_ref()
            .map(|b| b.attitude.state_at(g.capture_us));
        let attitude_epoch = self.body.as_ref().map_or(0, |b| b.attitude.epoch());
        OutgoingEstimate {
            seq: self.seq,
            capture_us: g.capture_us,
            made_us: now_us,
            arrival_us: g.arrival_us,
            position: RoomPoint(self.filter.position()),
            covariance: self.filter.position_covariance(),
            velocity: RoomVelocity(self.filter.velocity()),
            velocity_covariance: self.filter.velocity_covariance(),
            reset_epoch: self.filter.epoch() + attitude_epoch,
            cameras: cameras.min(255) as u8,
            attitude,
            kind: if self.body.is_some() {
                FixKind::Pose
            } else {
                FixKind::Light
            },
        }
    }

    /// A group of a constellation's rays: the pose, both filters, the estimate.
    fn push_body(&mut self, g: &GroupResult, now_us: u64) -> Option<FusedEstimate> {
        let body = self.body.as_mut()?;
        let before = self.filter.epoch() + body.attitude.epoch();
        let (pose, position_only, u) = match body.fuse(g, &mut self.filter) {
            BodyOutcome::Nothing { ambiguous } => {
                self.stats.no_fix += 1;
                let cameras = g.lights.iter().filter(|c| !c.rays.is_empty()).count();
                if ambiguous {
                    self.stats.ambiguous_poses += 1;
                } else if cameras >= 2 {
                    self.stats.no_pose += 1;
                } else {
                    self.stats.too_few_rays += 1;
                }
                return None;
            }
            BodyOutcome::Pose(p, u) => (Some(p), None, u),
            BodyOutcome::PositionOnly(f, u) => (None, Some(f), u),
        };
        self.stats.fixes += 1;
        match u {
            Update::Rejected { .. } => {
                self.stats.filter_rejected += 1;
                return None;
            }
            Update::OutOfOrder => {
                self.stats.out_of_order += 1;
                return None;
            }
            Update::Accepted | Update::Initialised => {}
        }
        if self.filter.epoch() + body.attitude.epoch() != before {
            self.stats.resets += 1;
        }
        // One entry per camera, in camera order (the associator's).
        let cameras: Vec<usize> = g.lights.iter().map(|c| c.camera).collect();
        let used = pose.as_ref().map_or_else(
            || position_only.as_ref().map_or(0, |f| f.cameras),
            |p| p.cameras,
        );
        let mut estimate = self.estimate(g, now_us, used);
        match position_only {
            Some(_) => self.stats.position_only += 1,
            None => self.stats.poses += 1,
        }
        let fix = position_only.map(|f| {
            // The attitude it was made with: predicted, and so marked.
            estimate.attitude = Some(f.attitude);
            estimate.kind = FixKind::PositionOnly;
            f.fix
        });
        Some(FusedEstimate {
            estimate,
            fix,
            pose,
            cameras,
        })
    }

    /// The time of the position filter's state (its last update), microseconds.
    pub fn state_time_us(&self) -> Option<u64> {
        self.filter.state_time_us()
    }

    /// The tracked point (the light, or a constellation's centre of gravity) predicted at
    /// `t_us`, with its covariance: room frame, metres.
    pub fn predicted_light(&self, t_us: u64) -> (nalgebra::Vector3<f64>, nalgebra::Matrix3<f64>) {
        let (x, p) = self.filter.predicted(t_us);
        (
            x.fixed_rows::<3>(0).into_owned(),
            p.fixed_view::<3, 3>(0, 0).into_owned(),
        )
    }

    /// With a constellation and a pose tracked: its LEDs predicted at `t_us` (room frame,
    /// metres) and the prediction's doubt at them (one sigma, metres: the centre of gravity's
    /// worst axis and the attitude's through the longest lever arm). `None` with one light,
    /// before the first pose or once the attitude filter has restarted.
    pub fn predicted_leds(&self, t_us: u64) -> Option<(Vec<nalgebra::Vector3<f64>>, f64)> {
        let body = self.body.as_ref()?;
        if !(body.attitude.is_initialised() && self.filter.is_initialised()) {
            return None;
        }
        let (p, cov) = self.predicted_light(t_us);
        let a = body.attitude.state_at(t_us);
        let worst = |m: &nalgebra::Matrix3<f64>| m.symmetric_eigenvalues().max().max(0.0).sqrt();
        let leds = body.leds();
        let arm = leds.iter().map(|b| b.norm()).fold(0.0, f64::max);
        let sigma = worst(&cov).hypot(worst(&a.covariance) * arm);
        let points = leds.iter().map(|b| p + a.body_to_room * b).collect();
        sigma.is_finite().then_some((points, sigma))
    }

    /// The filter's epoch (its restarts so far).
    pub fn epoch(&self) -> u32 {
        self.filter.epoch()
    }

    /// Adds an observation; returns the estimates it completed.
    pub fn push(&mut self, o: Observation, now_us: u64) -> Vec<FusedEstimate> {
        let mut out = Vec::new();
        for g in self.assoc.push(o) {
            self.stats.groups += 1;
            if now_us.saturating_sub(g.arrival_us) > self.lost_timeout_us {
                self.stats.stale_groups += 1;
                continue;
            }
            if self.body.is_some() {
                out.extend(self.push_body(&g, now_us));
                continue;
            }
            self.stats.rays_rejected += g.rejected as u64;
            for (c, r) in &g.rays {
                if let Some(slot) = self.latest.get_mut(*c) {
                    *slot = Some((g.capture_us, *r));
                }
            }
            let epoch_before = self.filter.epoch();
            let (update, fix, cameras) = match &g.fix {
                Ok(fix) => {
                    self.stats.fixes += 1;
                    let u = self
                        .filter
                        .update(g.capture_us, &fix.position.0, &fix.covariance);
                    (u, Some(fix.clone()), g.cameras.clone())
                }
                Err(_) if g.rays.len() == 1 => {
                    // A camera not triggered with the others: fuse its ray alone when the
                    // filter has a state, else try to start it from every camera's latest ray.
                    let (c, r) = g.rays[0];
                    let max_gap_us = self.filter.max_gap_us();
                    let others_recent = self.latest.iter().enumerate().any(|(i, l)| {
                        i != c && l.is_some_and(|(t, _)| g.capture_us.abs_diff(t) <= max_gap_us)
                    });
                    if self.filter.is_initialised() && !others_recent && !self.lone_rays {
                        self.stats.single_rays_refused += 1;
                        continue;
                    }
                    if self.filter.is_initialised() {
                        self.stats.single_rays += 1;
                        let u = self.filter.update_ray(
                            g.capture_us,
                            &r.origin.0,
                            r.dir.as_vector(),
                            r.sigma,
                        );
                        (u, None, vec![c])
                    } else {
                        let recent: Vec<(usize, Ray)> = self
                            .latest
                            .iter()
                            .enumerate()
                            .filter_map(|(i, l)| {
                                l.filter(|(t, _)| g.capture_us.saturating_sub(*t) <= INIT_WINDOW_US)
                                    .map(|(_, r)| (i, r))
                            })
                            .collect();
                        let spread = self
                            .latest
                            .iter()
                            .flatten()
                            .map(|(t, _)| g.capture_us.saturating_sub(*t))
                            .filter(|d| *d <= INIT_WINDOW_US)
                            .max()
                            .unwrap_or(0);
                        match crate::fusion::associate::triangulate_rejecting(recent, &self.params)
                        {
                            (Ok(fix), cams, _) => {
                                let blur = (INIT_SPEED * spread as f64 * 1e-6).powi(2);
                                let cov = fix.covariance + nalgebra::Matrix3::identity() * blur;
                                let u = self.filter.update(g.capture_us, &fix.position.0, &cov);
                                (u, Some(fix), cams)
                            }
                            _ => {
                                self.stats.no_fix += 1;
                                self.stats.too_few_rays += 1;
                                continue;
                            }
                        }
                    }
                }
                Err(e) => {
                    self.stats.no_fix += 1;
                    use crate::fusion::TriangulationError as T;
                    match e {
                        T::InsufficientRays { .. } => self.stats.too_few_rays += 1,
                        T::NearParallel { .. } => self.stats.near_parallel += 1,
                        T::RaysMiss { .. } => self.stats.rays_miss += 1,
                        _ => self.stats.other_no_fix += 1,
                    }
                    continue;
                }
            };
            match update {
                Update::Rejected { .. } => {
                    self.stats.filter_rejected += 1;
                    continue;
                }
                Update::OutOfOrder => {
                    self.stats.out_of_order += 1;
                    continue;
                }
                Update::Accepted | Update::Initialised => {}
            }
            if self.filter.epoch() != epoch_before {
                self.stats.resets += 1;
            }
            let estimate = self.estimate(&g, now_us, cameras.len());
            out.push(FusedEstimate {
                estimate,
                fix,
                pose: None,
                cameras,
            });
        }
        out
    }
}

//! Several single-light vehicles seen by the same cameras (issue 28): one associator groups
//! every camera's frames by capture time, each group's blobs are shared out among the vehicles
//! (`fusion::assign`), and each vehicle's part goes, camera by camera, to its own [`Fuser`].
//!
//! Each vehicle's light is predicted by its own filter (its velocity carries it through a
//! crossing; before its first fix, around its take-off pad; after two seconds unseen, around its
//! last position with a doubt growing at 2 m/s). A vehicle keeps a flux history per camera (a
//! merged blob is nobody's) and fuses a lone camera's rays (its covariance grows along them; the
//! link's `max_sigma_m` withholds what is too uncertain to send). Its identity is lost when its
//! light goes unseen for `link.lost_timeout_ms` while another vehicle's prediction is within its
//! gate: vision cannot then say which light is which, so it is looked for on its own pad only
//! and its estimates are withheld until a light is there (within `start_sigma_m`), as
//! Crazyswarm re-seats single-marker Crazyflies.
//!
//! Vehicles with an LED constellation (`lights_frd_m`) are tracked by their geometry instead:
//! each tracked one claims the blobs near its predicted LEDs (`fusion::claim`; a blob near two
//! alike goes to neither), one not tracked (at start, after a loss) gets the blobs nobody
//! claimed, and each runs its own rigid-body fuser (`pipeline::body`) on its blobs. The
//! single-light vehicles share out the blobs no constellation claimed. A constellation's
//! identity never needs its pad: the config refuses two that distances cannot tell apart.

use std::borrow::Cow;

use nalgebra::{Matrix3, Vector3};

use super::{FusedEstimate, Fuser, PipelineSetup};
use crate::fusion::assign::{crowded, share_group, Predicted, Sharing};
use crate::fusion::claim::{claim_blobs, Claim, PredictedBody};
use crate::fusion::{Constellation, GroupResult, Observation, Ray, TriangulationParams};

/// How long after its last fix a vehicle is still looked for where its filter predicts it,
/// microseconds; after that, around its last position with a doubt growing at [`LOST_SPEED`].
const LOST_PREDICTION_US: u64 = 2_000_000;

/// The speed a vehicle's doubt grows with while it is not tracked, m/s.
const LOST_SPEED: f64 = 2.0;

/// A lost vehicle's doubt stops growing here, metres (one sigma).
const LOST_SIGMA_MAX: f64 = 3.0;

/// A constellation whose prediction is in more doubt than this at its LEDs (one sigma,
/// metres) claims no blobs: it is looked for as at a start, among the blobs nobody claimed.
const MAX_CLAIM_SIGMA_M: f64 = 0.1;

/// One vehicle of the fleet, as the config names it.
#[derive(Debug, Clone, PartialEq)]
pub struct FleetMember {
    pub name: String,
    /// Its take-off pad: where its light is looked for before its first fix, room frame, m.
    pub start_m: Vector3<f64>,
    /// How far from the pad the light may be, metres (one sigma).
    pub start_sigma_m: f64,
    /// Its LEDs, when it carries a constellation (`lights_frd_m`) instead of one light.
    pub constellation: Option<Constellation>,
}

/// Why a fleet could not be built.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum FleetError {
    #[error("a fleet needs at least one vehicle")]
    Empty,
    #[error("vehicle {name}: start_sigma_m {sigma} must be positive and finite")]
    StartSigma { name: String, sigma: f64 },
}

/// One vehicle's counters.
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct MemberStats {
    /// Camera frames in which it was given a blob's ray (with a constellation: some blob).
    pub rays: u64,
    /// Camera frames in which it was withheld (another vehicle's light as likely; with a
    /// constellation: a blob near another vehicle's LEDs as near its own, given to neither).
    pub withheld: u64,
    /// Camera frames with no blob inside its gate.
    pub unseen: u64,
    /// Estimates withheld because its identity was lost ([`Fleet::identity_lost`]).
    pub identity_withheld: u64,
    /// Times its identity was lost, and given back on its pad.
    pub identity_losses: u64,
    pub reseated: u64,
}

struct Member {
    name: String,
    fuser: Fuser,
    start_m: Vector3<f64>,
    start_sigma_m: f64,
    /// The last fix's capture time and position.
    last: Option<(u64, Vector3<f64>)>,
    /// Its light's recent flux in each camera (an exponential average of the blobs it was
    /// given), electrons.
    flux: Vec<Option<f64>>,
    /// Not updated since another vehicle's prediction came within its gate.
    at_risk: bool,
    /// Lost while at risk: which light it follows is not known until it is back on its pad.
    identity_lost: bool,
    stats: MemberStats,
}

impl Member {
    /// It carries a constellation (its fuser solves poses).
    fn body(&self) -> bool {
        self.fuser.body_stats().is_some()
    }
}

/// The weight of a vehicle's flux history against each new blob's.
const FLUX_MEMORY: f64 = 0.8;

/// Several single-light vehicles: every camera's observations grouped by capture time (one
/// associator for all), each group's blobs shared out among the vehicles ([`share_group`]), and
/// each vehicle's part, camera by camera, to its own [`Fuser`].
pub struct Fleet {
    members: Vec<Member>,
    assoc: crate::fusion::Associator,
    params: TriangulationParams,
    /// The constellations' tracking gate, degrees (`fusion.constellation.predicted_gate_deg`).
    gate_deg: f64,
    lost_timeout_us: u64,
    /// (capture time, vehicle, camera) of every withheld ray since the last
    /// [`Fleet::take_withheld`].
    withheld_log: Vec<(u64, usize, usize)>,
}

impl Fleet {
    /// A fleet of `members`, each with a fuser built from `setup` (whose cameras report every
    /// blob: `setup.every_blob`) with its own constellation or light.
    pub fn new(setup: &PipelineSetup, members: &[FleetMember]) -> Result<Self, FleetError> {
        if members.is_empty() {
            return Err(FleetError::Empty);
        }
        let mut out = Vec::with_capacity(members.len());
        for m in members {
            if !(m.start_sigma_m.is_finite() && m.start_sigma_m > 0.0) {
                return Err(FleetError::StartSigma {
                    name: m.name.clone(),
                    sigma: m.start_sigma_m,
                });
            }
            let own = PipelineSetup {
                constellation: m.constellation.clone(),
                ..setup.clone()
            };
            let mut fuser = Fuser::new(&own);
            fuser.fuse_lone_rays();
            out.push(Member {
                name: m.name.clone(),
                fuser,
                start_m: m.start_m,
                start_sigma_m: m.start_sigma_m,
                last: None,
                flux: vec![None; setup.cameras.len()],
                at_risk: false,
                identity_lost: false,
                stats: MemberStats::default(),
            });
        }
        let f = &setup.fusion;
        Ok(Self {
            members: out,
            assoc: crate::fusion::Associator::new(
                setup.cameras.len(),
                f.group_window_us,
                f.group_timeout_us,
                f.triangulation,
            ),
            params: f.triangulation,
            gate_deg: f.constellation.predicted_gate_deg,
            lost_timeout_us: setup.lost_timeout_us,
            withheld_log: Vec::new(),
        })
    }

    pub fn len(&self) -> usize {
        self.members.len()
    }

    pub fn is_empty(&self) -> bool {
        self.members.is_empty()
    }

    pub fn name(&self, i: usize) -> Option<&str> {
        self.members.get(i).map(|m| m.name.as_str())
    }

    pub fn stats(&self, i: usize) -> Option<&MemberStats> {
        self.members.get(i).map(|m| &m.stats)
    }

    pub fn fuser(&self, i: usize) -> Option<&Fuser> {
        self.members.get(i).map(|m| &m.fuser)
    }

    /// Position-only fixes for vehicle `i`'s constellation from its autopilot's attitude in
    /// `feed` (its link fills it from ATTITUDE); nothing for a single light.
    pub fn use_autopilot_attitude(
        &mut self,
        i: usize,
        feed: std::sync::Arc<crate::fusion::external_attitude::AttitudeFeed>,
    ) {
        if let Some(m) = self.members.get_mut(i) {
            m.fuser.use_autopilot_attitude(feed);
        }
    }

    /// The (capture time, vehicle, camera) of every ray withheld since the last call.
    pub fn take_withheld(&mut self) -> Vec<(u64, usize, usize)> {
        std::mem::take(&mut self.withheld_log)
    }

    /// Each vehicle's light predicted at `t_us`.
    pub fn predicted(&self, t_us: u64) -> Vec<Predicted> {
        self.members
            .iter()
            .map(|m| {
                // Its identity lost: looked for on its own pad only, where it is itself again.
                if m.identity_lost {
                    return Predicted {
                        position: m.start_m,
                        covariance: Matrix3::identity() * m.start_sigma_m * m.start_sigma_m,
                    };
                }
                // Tracked, or lost lately: the filter's own prediction, its velocity carrying
                // the light on (through a crossing) and its doubt growing with the silence.
                let tracked = m
                    .fuser
                    .state_time_us()
                    .filter(|t| t_us.saturating_sub(*t) <= LOST_PREDICTION_US);
                if tracked.is_some() {
                    let (position, covariance) = m.fuser.predicted_light(t_us);
                    return Predicted {
                        position,
                        covariance,
                    };
                }
                // Not tracked: around the last position (or the pad), wider with time.
                let (position, sigma) = match m.last {
                    Some((t, p)) => {
                        let dt = t_us.saturating_sub(t) as f64 * 1e-6;
                        (
                            p,
                            (m.start_sigma_m.hypot(LOST_SPEED * dt)).min(LOST_SIGMA_MAX),
                        )
                    }
                    None => (m.start_m, m.start_sigma_m),
                };
                Predicted {
                    position,
                    covariance: Matrix3::identity() * sigma * sigma,
                }
            })
            .collect()
    }

    /// One camera's observation (the rays of all its blobs in `o.lights`); the estimates it
    /// completed, by vehicle index.
    pub fn push(&mut self, o: Observation, now_us: u64) -> Vec<(usize, FusedEstimate)> {
        let mut out = Vec::new();
        self.push_each(o, now_us, &mut |i, e| out.push((i, e)));
        out
    }

    /// [`Fleet::push`], each estimate handed to `emit` as soon as its vehicle's fuser gives it
    /// (the daemon's first vehicle goes to its link while the others are still fused).
    pub fn push_each(
        &mut self,
        o: Observation,
        now_us: u64,
        emit: &mut dyn FnMut(usize, FusedEstimate),
    ) {
        for g in self.assoc.push(o) {
            // The constellations first: each tracked one claims the blobs near its LEDs.
            let bodies: Vec<Option<PredictedBody>> = self
                .members
                .iter()
                .map(|m| {
                    m.body()
                        .then(|| m.fuser.predicted_leds(g.capture_us))
                        .flatten()
                        .filter(|(_, sigma)| *sigma <= MAX_CLAIM_SIGMA_M)
                        .map(|(leds, sigma_m)| PredictedBody { leds, sigma_m })
                })
                .collect();
            let claims: Vec<Vec<Claim>> = g
                .lights
                .iter()
                .map(|c| claim_blobs(&c.rays, &bodies, self.gate_deg))
                .collect();
            // The single lights share out what no constellation claimed.
            let singles: Vec<usize> = (0..self.members.len())
                .filter(|i| !self.members[*i].body())
                .collect();
            let free: Vec<Vec<usize>> = claims
                .iter()
                .map(|c| (0..c.len()).filter(|j| c[*j] == Claim::Free).collect())
                .collect();
            let (sharing, crowded) = self.share_singles(&g, &singles, &free);
            for (i, predicted) in bodies.iter().enumerate() {
                if self.members[i].body() {
                    self.push_body(i, &g, &claims, predicted.is_some(), now_us, emit);
                } else if let Some(s) = singles.iter().position(|v| *v == i) {
                    let crowded = crowded.get(s).copied().unwrap_or(false);
                    self.push_single(i, s, &g, &sharing, &free, crowded, now_us, emit);
                }
            }
        }
    }

    /// The single-light vehicles' (`singles`) share of each camera's `free` blobs, and which of
    /// them are crowded by another's prediction.
    fn share_singles(
        &self,
        g: &GroupResult,
        singles: &[usize],
        free: &[Vec<usize>],
    ) -> (Vec<Sharing>, Vec<bool>) {
        if singles.is_empty() {
            return (Vec::new(), Vec::new());
        }
        let all = self.predicted(g.capture_us);
        let predicted: Vec<Predicted> = singles.iter().map(|i| all[*i]).collect();
        // A camera whose blobs are all free (no constellation claimed one: always, with single
        // lights only) lends its own; otherwise its free blobs are copied.
        fn of_free<'a, T: Copy>(all: &'a [T], free: &[usize]) -> Cow<'a, [T]> {
            if all.is_empty() || free.len() == all.len() {
                Cow::Borrowed(all)
            } else {
                Cow::Owned(free.iter().filter_map(|j| all.get(*j).copied()).collect())
            }
        }
        let rays: Vec<Cow<[Ray]>> = g
            .lights
            .iter()
            .zip(free)
            .map(|(c, f)| of_free(&c.rays, f))
            .collect();
        let flux: Vec<Cow<[f64]>> = (0..g.lights.len())
            .map(|k| {
                let f = g.light_flux.get(k).map_or(&[][..], |f| f.as_slice());
                of_free(f, &free[k])
            })
            .collect();
        let expected: Vec<Vec<Option<f64>>> = g
            .lights
            .iter()
            .map(|c| {
                singles
                    .iter()
                    .map(|i| self.members[*i].flux.get(c.camera).copied().flatten())
                    .collect()
            })
            .collect();
        let rays_ref: Vec<&[Ray]> = rays.iter().map(|r| r.as_ref()).collect();
        let flux_ref: Vec<&[f64]> = flux.iter().map(|f| f.as_ref()).collect();
        let sharing = share_group(&rays_ref, &flux_ref, &predicted, &expected, &self.params);
        (sharing, crowded(&predicted))
    }

    /// Constellation `i`'s part of group `g`: in each camera the blobs it claimed, or, not
    /// tracked (`tracked` false), the ones nobody claimed; to its rigid-body fuser.
    fn push_body(
        &mut self,
        i: usize,
        g: &GroupResult,
        claims: &[Vec<Claim>],
        tracked: bool,
        now_us: u64,
        emit: &mut dyn FnMut(usize, FusedEstimate),
    ) {
        let m = &mut self.members[i];
        for &camera in &g.reported {
            let (mut lights, mut light_flux) = (Vec::new(), Vec::new());
            let mut contested = false;
            if let Some(k) = g.lights.iter().position(|c| c.camera == camera) {
                let flux = g.light_flux.get(k).map_or(&[][..], |f| f.as_slice());
                for (j, claim) in claims[k].iter().enumerate() {
                    let mine = match claim {
                        Claim::Body(b) => *b == i,
                        Claim::Free => !tracked,
                        Claim::Contested(a, b) => {
                            contested |= *a == i || *b == i;
                            false
                        }
                    };
                    if let (true, Some(r)) = (mine, g.lights[k].rays.get(j)) {
                        lights.push(*r);
                        if let Some(f) = flux.get(j) {
                            light_flux.push(*f);
                        }
                    }
                }
            }
            if contested {
                m.stats.withheld += 1;
                self.withheld_log.push((g.capture_us, i, camera));
            }
            if lights.is_empty() {
                m.stats.unseen += 1;
            } else {
                m.stats.rays += 1;
            }
            if light_flux.len() != lights.len() {
                light_flux.clear();
            }
            let mine = Observation {
                camera,
                capture_us: g.capture_us,
                arrival_us: g.arrival_us,
                ray: None,
                lights,
                light_flux,
            };
            for e in m.fuser.push(mine, now_us) {
                m.last = Some((e.estimate.capture_us, e.estimate.position.0));
                emit(i, e);
            }
        }
    }

    /// Single-light vehicle `i`'s (the `s`-th single light) part of group `g`: the blob its
    /// sharing out gave it in each camera (an index into that camera's `free` blobs).
    #[allow(clippy::too_many_arguments)]
    fn push_single(
        &mut self,
        i: usize,
        s: usize,
        g: &GroupResult,
        sharing: &[Sharing],
        free: &[Vec<usize>],
        crowded: bool,
        now_us: u64,
        emit: &mut dyn FnMut(usize, FusedEstimate),
    ) {
        let m = &mut self.members[i];
        // The blob (an index into the camera's rays) it was given in camera k.
        let blob_of = |k: usize| -> Option<usize> {
            sharing
                .get(k)
                .and_then(|sh| sh.blob.get(s).copied().flatten())
                .and_then(|j| free.get(k).and_then(|f| f.get(j)).copied())
        };
        let withheld_in = |k: usize| sharing.get(k).is_some_and(|sh| sh.withheld[s]);
        // A vehicle looked for on its pad is seated again only by a light two cameras put
        // there: one camera's ray through the pad may be another light beyond it.
        let seen_by = (0..g.lights.len())
            .filter(|k| blob_of(*k).is_some())
            .count();
        let seating_refused = m.identity_lost && seen_by < 2;
        for &camera in &g.reported {
            let k = g.lights.iter().position(|c| c.camera == camera);
            let mut ray = None;
            match k {
                Some(k) if seating_refused && blob_of(k).is_some() => {
                    m.stats.unseen += 1;
                }
                Some(k) if withheld_in(k) => {
                    m.stats.withheld += 1;
                    self.withheld_log.push((g.capture_us, i, camera));
                }
                Some(k) if blob_of(k).is_some() => {
                    let j = blob_of(k);
                    ray = j.and_then(|j| g.lights[k].rays.get(j)).copied();
                    let f = j.and_then(|j| g.light_flux.get(k).and_then(|f| f.get(j)));
                    if let (Some(f), Some(slot)) = (f, m.flux.get_mut(camera)) {
                        *slot =
                            Some(slot.map_or(*f, |e| FLUX_MEMORY * e + (1.0 - FLUX_MEMORY) * f));
                    }
                    m.stats.rays += 1;
                }
                _ => m.stats.unseen += 1,
            }
            let mine = Observation {
                camera,
                capture_us: g.capture_us,
                arrival_us: g.arrival_us,
                ray,
                lights: Vec::new(),
                light_flux: Vec::new(),
            };
            for e in m.fuser.push(mine, now_us) {
                m.last = Some((e.estimate.capture_us, e.estimate.position.0));
                let p = e.estimate.position.0;
                if m.identity_lost && (p - m.start_m).norm() <= m.start_sigma_m {
                    // Back on its own pad: it is this vehicle again.
                    m.identity_lost = false;
                    m.stats.reseated += 1;
                }
                if m.identity_lost {
                    m.stats.identity_withheld += 1;
                } else {
                    emit(i, e);
                }
            }
        }
        // Its identity: at risk while another prediction is within its gate and it is not
        // updated; lost when it then goes unseen for `lost_timeout_ms`.
        let updated = m.fuser.state_time_us() == Some(g.capture_us);
        if updated {
            m.at_risk = false;
        } else if crowded {
            m.at_risk = true;
        }
        let silent = m
            .fuser
            .state_time_us()
            .is_none_or(|t| g.capture_us.saturating_sub(t) > self.lost_timeout_us);
        if m.at_risk && silent && !m.identity_lost && m.fuser.state_time_us().is_some() {
            m.identity_lost = true;
            m.stats.identity_losses += 1;
        }
    }

    /// Whether vehicle `i`'s identity is lost: its light was lost while another vehicle's was
    /// within its gate, so which of them it follows now is not known. Its estimates are
    /// withheld until it is back within `start_sigma_m` of its own pad.
    pub fn identity_lost(&self, i: usize) -> bool {
        self.members.get(i).is_some_and(|m| m.identity_lost)
    }
}

//! Every vehicle's fusion behind one door: the one vehicle's [`Fuser`] (`[vehicle]`), or with
//! `[[vehicles]]` the [`Fleet`] that shares the blobs out among theirs. What the daemon's fusion
//! thread and `replay` both run, so that a recorded fleet flight replays through exactly what
//! flew it. It keeps what it was built from, to start afresh after a panic with the same
//! autopilot attitude feeds.

use std::sync::Arc;

use crate::fusion::external_attitude::AttitudeFeed;
use crate::fusion::Observation;

use super::PipelineSetup;
use super::{Fleet, FleetError, FleetMember, FusedEstimate, Fuser, FusionStats, MemberStats};

/// One vehicle's fuser or several vehicles' fleet, restartable.
pub struct Vehicles {
    setup: PipelineSetup,
    members: Vec<FleetMember>,
    engine: Engine,
    /// Each vehicle's autopilot attitude for its constellation (kept across a restart).
    attitude_feeds: Vec<(usize, Arc<AttitudeFeed>)>,
}

enum Engine {
    One(Box<Fuser>),
    Fleet(Fleet),
}

impl Vehicles {
    /// A fuser, or with `members` (`[[vehicles]]`, [`crate::config::Config::fleet_members`]) a
    /// fleet of them. The setup of a fleet should have `every_blob` set (the config's
    /// `pipeline_setup` does when it has `[[vehicles]]`).
    pub fn new(setup: &PipelineSetup, members: Vec<FleetMember>) -> Result<Self, FleetError> {
        let engine = Self::engine(setup, &members)?;
        Ok(Vehicles {
            setup: setup.clone(),
            members,
            engine,
            attitude_feeds: Vec::new(),
        })
    }

    fn engine(setup: &PipelineSetup, members: &[FleetMember]) -> Result<Engine, FleetError> {
        Ok(if members.is_empty() {
            Engine::One(Box::new(Fuser::new(setup)))
        } else {
            Engine::Fleet(Fleet::new(setup, members)?)
        })
    }

    /// How many vehicles.
    pub fn len(&self) -> usize {
        match &self.engine {
            Engine::One(_) => 1,
            Engine::Fleet(f) => f.len(),
        }
    }

    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    /// Position-only fixes for vehicle `k`'s constellation from its autopilot's attitude in
    /// `feed`.
    pub fn use_autopilot_attitude(&mut self, k: usize, feed: Arc<AttitudeFeed>) {
        self.engine_use_attitude(k, feed.clone());
        self.attitude_feeds.push((k, feed));
    }

    fn engine_use_attitude(&mut self, k: usize, feed: Arc<AttitudeFeed>) {
        match &mut self.engine {
            Engine::One(f) if k == 0 => f.use_autopilot_attitude(feed),
            Engine::One(_) => {}
            Engine::Fleet(f) => f.use_autopilot_attitude(k, feed),
        }
    }

    /// Started afresh (after a panic), with the same attitude feeds.
    pub fn restart(&mut self) -> Result<(), FleetError> {
        self.engine = Self::engine(&self.setup, &self.members)?;
        for (k, feed) in self.attitude_feeds.clone() {
            self.engine_use_attitude(k, feed);
        }
        Ok(())
    }

    /// One observation; each estimate it completed handed to `emit` (with its vehicle's
    /// index) as soon as it is made: with several vehicles, one vehicle's goes out while the
    /// next is fused.
    pub fn push_each(
        &mut self,
        o: Observation,
        now_us: u64,
        emit: &mut dyn FnMut(usize, FusedEstimate),
    ) {
        match &mut self.engine {
            Engine::One(f) => {
                for e in f.push(o, now_us) {
                    emit(0, e);
                }
            }
            Engine::Fleet(f) => f.push_each(o, now_us, emit),
        }
    }

    /// Vehicle `i`'s fuser.
    pub fn fuser(&self, i: usize) -> Option<&Fuser> {
        match &self.engine {
            Engine::One(f) => (i == 0).then_some(&**f),
            Engine::Fleet(f) => f.fuser(i),
        }
    }

    /// The highest filter epoch of any vehicle.
    pub fn epoch(&self) -> u32 {
        (0..self.len())
            .filter_map(|i| self.fuser(i).map(|x| x.epoch()))
            .max()
            .unwrap_or(0)
    }

    /// The (first) vehicle's fusion counters: the one vehicle's, or the fleet's first member's.
    pub fn first_stats(&self) -> Option<&FusionStats> {
        self.fuser(0).map(|f| &f.stats)
    }

    /// Vehicle `i`'s tracking counters in a fleet (none with one vehicle).
    pub fn member_stats(&self, i: usize) -> Option<&MemberStats> {
        match &self.engine {
            Engine::One(_) => None,
            Engine::Fleet(f) => f.stats(i),
        }
    }

    /// Whether fleet vehicle `i` is withheld for a possible identity swap.
    pub fn identity_lost(&self, i: usize) -> bool {
        match &self.engine {
            Engine::One(_) => false,
            Engine::Fleet(f) => f.identity_lost(i),
        }
    }
}

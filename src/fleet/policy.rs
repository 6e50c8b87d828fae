//! What every fleet policy is: the trait the hybrid, `chs bench` and the service call once
//! a step, what a policy is built from, the counters it reports and why it cannot be
//! built.

use super::fallbacks::{Fallbacks, StallStats};
use crate::grid::{Action, Cell, Dims, Grid};
use crate::knowledge::{KnowledgeError, ShareConfig, Traffic};
use crate::sim::{CollisionSystem, FleetObs, OnTarget};
use serde::{Deserialize, Serialize};

/// Counters a policy reports after (or during) an episode.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
pub struct PolicyStats {
    /// Search nodes expanded by the planners.
    pub expansions: u64,
    /// Shared-map traffic.
    pub traffic: Traffic,
    /// Bytes of planner and knowledge state at the time of the call.
    pub memory_bytes: u64,
    /// What a step budget made it fall back to, summed over its steps.
    #[serde(default)]
    pub fallbacks: Fallbacks,
    /// What the never-stuck fallback did (the hybrid's; zero for the other policies).
    #[serde(default)]
    pub stalls: StallStats,
}

/// Why a fleet policy cannot be built.
#[derive(Clone, Debug, PartialEq, Eq, thiserror::Error)]
pub enum FleetError {
    #[error(transparent)]
    Knowledge(#[from] KnowledgeError),
    /// A full-information policy (`pibt`, `lacam`) was given no true map.
    #[error("{0} is a full-information policy: it needs the true map")]
    NeedsTrueMap(&'static str),
}

/// A policy for a whole fleet.
pub trait FleetPolicy: Send {
    fn name(&self) -> &'static str;
    /// Fills `actions` (one per agent of `obs`; inactive agents get `Wait`).
    fn act(&mut self, obs: &FleetObs, actions: &mut Vec<Action>);
    /// The true map changed (dynamic obstacles). Only full-information policies and the
    /// `full` knowledge mode use this; the others discover changes by observing.
    fn map_changed(&mut self, _changes: &[(Cell, bool)]) {}
    fn stats(&self) -> PolicyStats;
    /// The move each agent wanted first at the last step, before the conflicts were
    /// resolved (empty when the policy does not rank moves, or the robots do not turn:
    /// `FleetObs::headings` empty). Robots that turn face it while they wait
    /// ([`crate::motion::realize`]).
    fn wanted(&self) -> &[Action] {
        &[]
    }
}

/// What a policy is built from.
pub struct PolicySetup<'a> {
    pub dims: Dims,
    /// The executor's collision system: full-information planners propose only moves it
    /// carries out.
    pub collision: CollisionSystem,
    /// What happens to an arrived agent: full-information planners plan for it.
    pub on_target: OnTarget,
    pub agents: usize,
    pub share: ShareConfig,
    /// The map known up front: required by `full` knowledge and by `pibt`.
    pub known: Option<&'a Grid>,
    pub seed: u64,
}

//! Fleet policies behind one trait: what the hybrid controller, `chs bench` and the
//! service call once per step to turn the fleet's observations into a joint action.
//!
//! - [`DStarPolicy`] (`dstar`): incremental D* Lite per agent on its knowledge; waits when
//!   the next cell holds a visible agent. [`DStarFleet`] is also the D* Lite half of the
//!   hybrid.
//! - [`AStarReplanPolicy`] (`astar-replan`): A* from scratch per agent per step, which is
//!   what the CHS authors' Python code does in effect (their D* Lite is reset before every
//!   call).
//! - [`PibtPolicy`] (`pibt`): full-information centralised PIBT, collision-free by
//!   construction: the quality reference and the expert the learned policy imitates.
//! - [`LacamPolicy`] (`lacam`): full-information LaCAM, executed one configuration a step.
//!
//! Which kinds exist and how each is built (the learned ones included) is the business of
//! the catalog, a layer above this one; this layer knows nothing of the learned policy.

mod astar_replan_policy;
mod dstar_policy;
mod fallbacks;
mod lacam_policy;
mod pibt_policy;

pub use astar_replan_policy::AStarReplanPolicy;
pub use dstar_policy::{DStarFleet, DStarPolicy};
pub use fallbacks::{Fallbacks, StallStats};
pub use lacam_policy::LacamPolicy;
pub use pibt_policy::PibtPolicy;

use crate::grid::{Action, Cell, Dims, Grid};
use crate::knowledge::{
    Delta, FleetKnowledge, KnowledgeError, KnowledgeMode, ShareConfig, Traffic,
};
use crate::planners::{FollowRule, Pibt};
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

/// In `full` knowledge mode the true map is known, so world changes reach every agent at
/// once; in the other modes agents discover them by observing.
pub(crate) fn report_if_full(
    knowledge: &mut FleetKnowledge,
    dims: Dims,
    step: u32,
    changes: &[(Cell, bool)],
) {
    if knowledge.config().mode == KnowledgeMode::Full {
        let deltas: Vec<Delta> = changes
            .iter()
            .map(|&(c, b)| Delta {
                cell: dims.idx(c),
                blocked: b,
            })
            .collect();
        knowledge.report(step, &deltas);
    }
}

/// The moves into occupied cells a full-information planner proposes under an executor:
/// none under `block_both`, which refuses them all; otherwise any (under `priority` only
/// those behind a lower index are carried out, and PIBT retries the refused ones first at
/// the next step, which measured better than not proposing them; under `simultaneous`
/// each waits for its occupant to leave).
pub(crate) fn follow_rule(c: CollisionSystem) -> FollowRule {
    match c {
        CollisionSystem::BlockBoth => FollowRule::Never,
        _ => FollowRule::Any,
    }
}

/// The actions that take each agent from `positions` to `next` (waits where not adjacent).
pub(crate) fn moves_to(positions: &[Cell], next: &[Cell], actions: &mut Vec<Action>) {
    actions.clear();
    actions.extend(
        next.iter()
            .zip(positions)
            .map(|(&n, &p)| Action::between(p, n).unwrap_or(Action::Wait)),
    );
}

/// Applies world changes to a full-information policy's copy of the true map.
pub(crate) fn apply_to_truth(grid: &mut Grid, pibt: Option<&mut Pibt>, changes: &[(Cell, bool)]) {
    for &(c, b) in changes {
        let i = grid.idx(c);
        grid.set_blocked(i, b);
    }
    if let Some(p) = pibt {
        p.refresh_distances(grid);
    }
}

/// Turns a planned next cell into an action, waiting when a visible agent stands there.
pub(crate) fn action_towards(obs: &FleetObs, i: usize, next: Option<Cell>) -> Action {
    match next {
        Some(n) if n != obs.positions[i] && !obs.sees_agent_at(i, n) => {
            Action::between(obs.positions[i], n).unwrap_or(Action::Wait)
        }
        _ => Action::Wait,
    }
}

//! What the planners' fleet policies share to turn plans into moves: actions towards a
//! next cell, the follow rule for a full-information planner, and world changes applied
//! to what a policy knows.

use crate::grid::{Action, Cell, Dims, Grid};
use crate::knowledge::{Delta, FleetKnowledge, KnowledgeMode};
use crate::planners::{FollowRule, Pibt};
use crate::sim::{CollisionSystem, FleetObs};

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

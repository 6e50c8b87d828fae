//! What a fleet policy under a step budget fell back to, counted so that a deadline that
//! cuts work is seen (in `chs bench`'s results, a session's metrics and each step's answer).
//! What each fallback is, the hybrid controller's step budget says (its `budget` module).

use serde::{Deserialize, Serialize};

/// The fallbacks of one step, or their sums over a session (agent-steps, tables, tests).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
pub struct Fallbacks {
    /// Steps that ran under a budget (summed: how many; one step: 1).
    pub budgeted_steps: u64,
    /// Steps whose work did not all fit: at least one fallback below.
    pub cut_steps: u64,
    /// Agents that followed their last plan without repairing it.
    pub kept_plan: u64,
    /// Agents not yet searched for that moved by the Manhattan distance.
    pub no_plan: u64,
    /// Agents in policy mode that took the planner's best move instead of the network's.
    pub no_network: u64,
    /// Contraflow tables due for a rebuild that were not rebuilt.
    pub flow_postponed: u64,
    /// Swap tests skipped (their distance tables were not built).
    pub swap_skipped: u64,
}

impl Fallbacks {
    /// Whether anything fell back.
    pub fn any(&self) -> bool {
        self.kept_plan + self.no_plan + self.no_network + self.flow_postponed + self.swap_skipped
            > 0
    }

    /// Adds one step's fallbacks.
    pub fn add(&mut self, step: &Fallbacks) {
        self.budgeted_steps += step.budgeted_steps;
        self.cut_steps += step.cut_steps;
        self.kept_plan += step.kept_plan;
        self.no_plan += step.no_plan;
        self.no_network += step.no_network;
        self.flow_postponed += step.flow_postponed;
        self.swap_skipped += step.swap_skipped;
    }
}

/// The never-stuck fallback's work (the hybrid's `rescue`): searches for stalled groups
/// and the agent-steps they drove, summed.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
pub struct StallStats {
    /// Stalled groups found (each one search).
    pub searches: u64,
    /// Searches that found a way out.
    pub solved: u64,
    /// Searches that gave up (their limit reached, or no way out on the known map).
    pub failed: u64,
    /// Agent-steps driven by a search's plan (waiting for the search included).
    pub agent_steps: u64,
    /// Configurations the searches generated.
    pub nodes: u64,
}

impl StallStats {
    /// Adds another's counts.
    pub fn add(&mut self, o: &StallStats) {
        self.searches += o.searches;
        self.solved += o.solved;
        self.failed += o.failed;
        self.agent_steps += o.agent_steps;
        self.nodes += o.nodes;
    }
}

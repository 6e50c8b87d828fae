//! What an episode is judged by: the paper's and POGEMA's metrics (success rates, episode
//! length, sum of costs, conflicts, throughput), computed from the world's counters.

use serde::{Deserialize, Serialize};

/// Per-episode results. Field names match the JSON that `chs bench` writes.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct EpisodeMetrics {
    pub agents: usize,
    /// 1 when every agent reached its goal (all at once for `nothing`).
    pub csr: f64,
    /// Fraction of agents that reached their goal.
    pub isr: f64,
    /// Steps until every agent arrived, or the step limit when not all did (the paper's EL).
    pub el: u32,
    /// Mean per-agent arrival step, non-arrived agents counted at the episode's end
    /// (POGEMA's `ep_length` in `finish` mode).
    pub mean_arrival: f64,
    /// Latest arrival step among the agents that arrived.
    pub makespan: u32,
    /// Sum of arrival steps (non-arrived agents counted at the episode's end).
    pub sum_of_costs: u64,
    /// Vertex conflicts in the joint actions asked for (pairs of agents), before resolution.
    pub vertex_conflicts: u64,
    /// Swap conflicts in the joint actions asked for (pairs of agents), before resolution.
    pub swap_conflicts: u64,
    /// `vertex_conflicts + swap_conflicts`.
    pub conflicts: u64,
    /// Moves refused by the collision system.
    pub blocked_moves: u64,
    /// Pairs of agents that moved into one cell: only under `simultaneous` execution,
    /// where the joint action meets the robots' failures to move (the other systems stop
    /// the movers first).
    #[serde(default)]
    pub collisions: u64,
    /// Moves that were not carried out because the agent failed to move (a delay or a
    /// freeze, see [`crate::sim::Delays`]).
    #[serde(default)]
    pub failed_moves: u64,
    /// Moves into an obstacle or off the map (turned into waits).
    pub obstacle_bumps: u64,
    /// The longest true shortest start-goal distance, agents ignored.
    pub lower_bound: u32,
    /// Goals reached (more than `agents` in `restart` mode).
    pub goals_reached: u64,
    /// `goals_reached / el` (the lifelong metric).
    pub throughput: f64,
}

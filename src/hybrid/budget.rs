//! The step budget ([`HybridConfig::step_budget_ms`]): a deadline for one step of the
//! hybrid, and what the step falls back to when its work does not fit.
//!
//! A warehouse controller has a hard deadline per step: a late answer makes every robot
//! wait. The step's parts are cut in this order, each checked against the clock:
//! - **planning**: agents are planned in turn, starting where the last step stopped (so an
//!   agent cut once is among the first the next step). Past the planning deadline an agent
//!   follows its last plan without repairing it (`kept_plan`), or, before its first search,
//!   ranks its moves by the Manhattan distance on its knowledge (`no_plan`). A big fleet's
//!   initial searches are spread over its first steps this way instead of stalling one.
//!   Planning gets at least 5 % of the budget even when fusing used it all, so every agent
//!   is searched for in turn;
//! - **contraflow tables**: no table is rebuilt past its deadline; the agent ranks by D*
//!   Lite's costs until its turn comes (`flow_postponed`);
//! - **the network**: the agents in policy mode that fit go through it, in batches of at
//!   most [`MAX_BATCH`] with the clock checked between; the others take the planner's
//!   best move (`no_network`);
//! - **the swap technique**: no swap test (they build distance tables) once the resolution
//!   is behind its schedule (`swap_skipped`); the inheritance still resolves every
//!   conflict.
//!
//! What is never cut: fusing the observations into the shared map (state every later step
//! builds on) and the conflict resolution (it makes the joint action safe). Their cost is
//! the stated slack (`docs/performance.md` measures it); each deadline leaves room for the
//! resolution, estimated from the previous steps. With a budget, decisions depend on the
//! machine's speed: only a step without one repeats exactly from a seed.

pub use crate::fleet::Fallbacks;
use std::time::{Duration, Instant};

/// The smallest budget accepted, milliseconds.
pub const MIN_BUDGET_MS: f64 = 0.1;
/// The largest budget accepted, milliseconds (a minute).
pub const MAX_BUDGET_MS: f64 = 60_000.0;

/// Share of the time left after fusing (and the resolution's reserve) that planning may
/// use; the ranking's tables and the network share the rest.
const PLAN_SHARE: f64 = 0.6;
/// Planning gets at least this share of the budget after fusing, even when fusing used it
/// up: every agent is searched for in turn however late the steps run (the slack grows by
/// this much at most).
const MIN_PLAN_SHARE: f64 = 0.05;

/// The deadlines of one step.
#[derive(Clone, Copy, Debug)]
pub(super) struct Deadlines {
    /// Planning stops (agents left fall back).
    pub plan: Instant,
    /// Contraflow tables are no longer rebuilt.
    pub tables: Instant,
    /// The resolution must start: the network's batch is cut to what fits before it, and
    /// the swap technique runs only while the resolution is ahead of it (what the
    /// resolution still has to do after it must fit before the end).
    pub resolve: Instant,
}

/// What the budget learns from the steps it ran: the cost of the parts it cannot cut and
/// of the network, per agent (exponential averages), to size the next step's deadlines.
#[derive(Clone, Copy, Debug, Default)]
pub(super) struct Estimates {
    /// The resolution (ranking, inheritance, the traffic record), ms per active agent.
    resolve_ms: f64,
    /// The network (encoding, inference, the draw), ms per agent through it.
    infer_ms: f64,
}

/// The network's first batch under a budget, which measures its cost.
pub(super) const FIRST_BATCH: usize = 16;
/// The most agents in one batch under a budget: the clock is checked between batches, so
/// a batch slower than its estimate overruns by one batch at most.
pub(super) const MAX_BATCH: usize = 256;

/// Weight of the newest step in the averages.
const ALPHA: f64 = 0.25;

impl Estimates {
    /// The deadlines of a step of `agents` active agents and budget `budget_ms`, starting
    /// at `start`, once fusing ended at `fused`.
    pub fn deadlines(
        &self,
        start: Instant,
        fused: Instant,
        budget_ms: f64,
        agents: usize,
    ) -> Deadlines {
        let end = start + Duration::from_secs_f64(budget_ms / 1e3);
        // Room for the resolution, with a margin; at most half the step.
        let reserve = (self.resolve_ms * agents as f64 * 1.25).min(budget_ms / 2.0);
        let resolve = end
            .checked_sub(Duration::from_secs_f64(reserve / 1e3))
            .unwrap_or(start)
            .max(fused);
        let left = resolve.saturating_duration_since(fused);
        let least = fused + Duration::from_secs_f64(budget_ms * MIN_PLAN_SHARE / 1e3);
        let plan = (fused + left.mul_f64(PLAN_SHARE)).max(least);
        let tables = (fused + left.mul_f64(PLAN_SHARE + (1.0 - PLAN_SHARE) / 2.0)).max(plan);
        Deadlines {
            plan,
            tables,
            resolve,
        }
    }

    /// Whether the network's cost has been measured (the first budgeted step with more
    /// than [`FIRST_BATCH`] agents for it measures it on that many first).
    pub fn network_measured(&self) -> bool {
        self.infer_ms > 0.0
    }

    /// How many agents the network can take before `resolve`, from `now` (all of them
    /// before its cost is measured).
    pub fn network_room(&self, now: Instant, resolve: Instant, wanted: usize) -> usize {
        if self.infer_ms <= 0.0 {
            return wanted;
        }
        let ms = resolve.saturating_duration_since(now).as_secs_f64() * 1e3;
        // A batch has a fixed cost too: charge one agent more.
        ((ms / self.infer_ms) as usize)
            .saturating_sub(1)
            .min(wanted)
    }

    /// Learns from a step: `resolve_ms` for `agents` active agents, `infer_ms` for
    /// `inferred` agents through the network.
    pub fn learn(&mut self, resolve_ms: f64, agents: usize, infer_ms: f64, inferred: usize) {
        let avg = |old: f64, new: f64| {
            if old <= 0.0 {
                new
            } else {
                old + ALPHA * (new - old)
            }
        };
        if agents > 0 {
            self.resolve_ms = avg(self.resolve_ms, resolve_ms / agents as f64);
        }
        if inferred > 0 {
            self.infer_ms = avg(self.infer_ms, infer_ms / inferred as f64);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn deadlines_leave_room_for_the_resolution_and_keep_their_order() {
        let mut e = Estimates::default();
        e.learn(1.0, 100, 0.0, 0); // 10 us per agent
        let t0 = Instant::now();
        let fused = t0 + Duration::from_millis(1);
        let d = e.deadlines(t0, fused, 5.0, 100);
        // 100 agents x 10 us x 1.25 = 1.25 ms reserved.
        assert_eq!(d.resolve, t0 + Duration::from_micros(3750));
        assert!(fused <= d.plan && d.plan <= d.tables && d.tables <= d.resolve);
        assert_eq!(d.plan, fused + Duration::from_micros(1650));
        // Fusing past the budget: planning still gets 5 % of it (0.25 ms), the rest none.
        let late = e.deadlines(t0, t0 + Duration::from_millis(9), 5.0, 100);
        assert_eq!(late.resolve, t0 + Duration::from_millis(9));
        assert_eq!(late.plan, t0 + Duration::from_micros(9250));
        assert_eq!(late.tables, late.plan);
    }

    #[test]
    fn the_reserve_is_at_most_half_the_budget() {
        let mut e = Estimates::default();
        e.learn(100.0, 10, 0.0, 0);
        let t0 = Instant::now();
        let d = e.deadlines(t0, t0, 4.0, 10);
        assert_eq!(d.resolve, t0 + Duration::from_millis(2));
    }

    #[test]
    fn network_room_counts_what_fits() {
        let mut e = Estimates::default();
        let t0 = Instant::now();
        assert_eq!(e.network_room(t0, t0, 7), 7, "unmeasured: everyone");
        assert!(!e.network_measured());
        e.learn(0.0, 0, 1.0, 10); // 0.1 ms per agent
        assert_eq!(e.network_room(t0, t0 + Duration::from_millis(1), 50), 9);
        assert_eq!(e.network_room(t0, t0 + Duration::from_millis(10), 50), 50);
        assert_eq!(e.network_room(t0 + Duration::from_millis(1), t0, 50), 0);
    }
}

//! The never-stuck fallback (beyond the paper): a group of robots that makes no progress is
//! handed to a complete search, and follows its result until the group is free.
//!
//! PIBT with inheritance decides one step at a time and is not complete: a dense jam, or a
//! goal behind another robot's goal in a corridor, can hold robots until the step limit.
//! LaCAM (Okumura 2023) is complete for the same moves. So each agent's best distance to its
//! goal is tracked; an agent that has not bettered it for [`STALL_STEPS`] steps while off
//! its goal is stalled ([`STALL_STEPS_FINISH`] where arrived robots leave). The stalled
//! agents near the longest stalled one ([`CLUSTER`]), the robots within [`RADIUS`] of them
//! and those standing on their planned paths form a group; everyone else is a fixed
//! obstacle. LaCAM searches, on the fleet's known map (unknown cells free, as D* Lite
//! assumes), from where the group stands to a configuration where every stalled agent is
//! on its goal or [`GAIN`] moves nearer it. Its PIBT follows the executor's rule (in index
//! order under `sequential`, no cycle where none executes), so what it plans is carried
//! out; its low level constrains the robots nearest the stalled agents first.
//!
//! When LaCAM fails, the next group is the corridor puzzle (`puzzle.rs`) of the longest
//! stalled agent: the few robots on its way, searched breadth first, one move at a time.
//! That is the jam LaCAM's limits left for good: goals stacked in a dead end in the wrong
//! order, robots on the outer goals that must come out first. The two alternate while
//! the stall lasts.
//!
//! While the search runs (under a step budget it resumes across steps) the group waits;
//! then each member is sent to its cell of the next configuration, first in the
//! inheritance's order. The plan is dropped when the world leaves it (a robot failed to
//! move, a wall was found, a goal changed: a later stall triggers a new search) or when it
//! ends. A failed LaCAM search is followed by the puzzle at once, a failed puzzle waits
//! [`STALL_STEPS`] steps before the next search.
//!
//! It serves fleets whose robots stay on their goals (`nothing`), where PIBT alone leaves
//! a goal behind a goal for good: there it took SR at 40x40 / 30 % from 0.60 to 0.95
//! (128 agents, simultaneous, seeds 7000-7099), and with the puzzle to 1.00 (sequential:
//! 0.86 to 0.95, 2026-12-24). Where arrived robots leave (`finish`) jams
//! thin out by themselves and it did not pay (sequential 128 agents: SR 0.97 with and
//! without it, EL 141.7 without, 144.6 with it even when triggered only after 64 steps;
//! POGEMA 20x20 / 30 % / 64: SR 0.98 without, 0.95 with), so it is off there
//! ([`Rescue::new`]'s `off`; the code keeps both). Lifelong fleets (`restart`, or an
//! external fleet whose robots get new goals) keep moving on, and there it cost
//! throughput (`wfi_warehouse`, 128 robots: 4.02 goals a step without it, 3.84 with it,
//! seeds 1000-1015, 2026-12-24), so it stands down once a goal changes.

use crate::fleet::{DStarFleet, StallStats};
use crate::grid::{Cell, Grid, Passability};
use crate::planners::lacam::{Search, Status, GONE};
use crate::planners::Pibt;
use crate::sim::{CollisionSystem, FleetObs};
use puzzle::Puzzle;

mod groups;
mod puzzle;

/// Steps without a new best distance to the goal after which an agent is stalled, where
/// arrived robots stay (`nothing`).
pub const STALL_STEPS: u32 = 24;
/// The same where arrived robots leave (`finish`): their jams thin out by themselves, and
/// an earlier search only slowed them (40x40, 30 %, seeds 7000-7099, sequential, 128
/// agents: EL 155.3 at 24 steps, 144.6 at 64, 141.7 without the fallback).
pub const STALL_STEPS_FINISH: u32 = 64;
/// Robots within this Chebyshev distance of a stalled one join its group (doubled after
/// each failed search, and while a stalled agent has no way to its goal past the robots
/// left out, up to [`MAX_LEVEL`] times).
pub const RADIUS: u32 = 3;
/// The most doublings of [`RADIUS`].
const MAX_LEVEL: u32 = 3;
/// How much nearer its goal (in moves on the known map) a stalled agent must get.
pub const GAIN: u32 = 4;
/// Cells of a stalled agent's planned path whose robots join the group.
const PATH_CELLS: usize = 16;
/// Configurations of a plan followed at most: a long one (LaCAM's first solution can
/// wander) is cut, and a group still stalled after it is searched for again.
const MAX_FOLLOW: usize = 32;
/// Steps a plan may stand still (robots that failed to move) before it is dropped.
const PLAN_PATIENCE: u32 = 3;
/// The most configurations one search generates before it gives up. A search that finds
/// a way out finds it early; the long ones mostly fail, and under a step budget the group
/// waits through them: at 5,000 (with [`MAX_EXPANSIONS`] 20,000 and the puzzle's 200,000
/// placements) a 5 ms budget took SR from 0.95 to 0.81 (40x40 / 30 % / 128 agents, arrived
/// robots staying, `sequential`, seeds 7000-7199; 0.93 to 0.75 on 7200-7299), the fallback
/// alone (its search left uncut, the rest budgeted: 0.94). At these limits the same budget
/// gives 0.92 (0.93), `simultaneous` 0.98 -> 0.99 (0.99), and without a budget SR is the
/// same (0.95 / 0.99 at 128 agents, 0.99 / 1.00 at 64, 2026-12-24) at half the time a step.
const MAX_NODES: usize = 1_000;
/// The most low-level expansions (PIBT calls) of one step's share of a search: none
/// without a step budget (the limits below bound a search). Spreading searches over steps
/// at 512 expansions a step, the group waiting, cost SR (robots staying, 128 agents,
/// simultaneous: 0.92 -> 0.89; sequential 0.83 -> 0.42, seeds 7000-7099, at radius 2):
/// under a budget only the clock cuts a search, and the group then waits for the rest.
const EXPANSIONS_PER_STEP: usize = usize::MAX;
/// Stalled agents within this Chebyshev distance of the longest stalled one are searched
/// for with it; the others wait for a later group (a search for every stalled agent of
/// the fleet at once has to free jams far apart together: sequential, 128 agents, seeds
/// 7000-7099, SR 0.94 without, 0.95 with it).
const CLUSTER: u32 = 2 * RADIUS;
/// The most stalled agents one group is built around (those stalled longest).
const MAX_STALLED: usize = 16;
/// The most low-level expansions (PIBT calls) of one search (see [`MAX_NODES`]).
const MAX_EXPANSIONS: usize = 4_000;

/// Where the current group is.
enum Phase {
    /// LaCAM on the group's map, with its configuration generator.
    Searching {
        search: Box<Search>,
        pibt: Box<Pibt>,
    },
    /// The corridor puzzle of one stalled agent (`puzzle.rs`).
    Puzzling(Box<Puzzle>),
    Following {
        plan: Vec<Vec<u32>>,
        at: usize,
        /// Steps since `at` last advanced.
        waited: u32,
        /// Configurations followed at most ([`MAX_FOLLOW`] for LaCAM's plans; a puzzle's
        /// are shortest and followed to their end).
        cut: usize,
    },
}

/// A stalled group and its search.
struct Group {
    /// Agents, ascending (so the search's index order is the executor's).
    members: Vec<usize>,
    goals: Vec<Cell>,
    grid: Grid,
    phase: Phase,
    /// The cells the plan uses: nobody outside the group is sent into them, so that the
    /// robots the search took for fixed obstacles stay out of its way.
    footprint: Vec<bool>,
}

/// What following a plan gives this step.
enum Follow {
    /// The world left the plan (or a goal changed): drop it.
    Off,
    /// The plan's last configuration is reached.
    Done,
    /// Each active member and the cell it is sent to.
    Moves(Vec<(usize, Cell)>),
}

impl Group {
    /// Follows `plan` from its start, its cells kept from everyone else.
    fn follow_plan(&mut self, plan: Vec<Vec<u32>>, cut: usize) {
        for c in plan.iter().flatten().filter(|&&c| c != GONE) {
            self.footprint[*c as usize] = true;
        }
        // A member that arrives on the way enters its goal.
        for (k, &goal) in self.goals.iter().enumerate() {
            if plan.iter().any(|c| c[k] == GONE) {
                self.footprint[self.grid.dims().idx(goal) as usize] = true;
            }
        }
        self.phase = Phase::Following {
            plan,
            at: 0,
            waited: 0,
            cut,
        };
    }

    /// The next configuration's cells, once the fleet is checked to be on the plan and
    /// none of them is known blocked now (`blocked`: the plan was made when they were
    /// unknown, and a wall found on the way drops it).
    fn follow(&mut self, obs: &FleetObs, blocked: impl Fn(usize, u32) -> bool) -> Follow {
        let Phase::Following {
            plan,
            at,
            waited,
            cut,
        } = &mut self.phase
        else {
            return Follow::Off;
        };
        let dims = self.grid.dims();
        let (members, goals) = (&self.members, &self.goals);
        let here = |k: usize| (obs.active[members[k]], dims.idx(obs.positions[members[k]]));
        let reached = |k: usize, c: u32| {
            let (active, p) = here(k);
            match c {
                GONE => !active || p == dims.idx(goals[k]),
                c => active && p == c,
            }
        };
        let goals_kept = members
            .iter()
            .zip(goals)
            .all(|(&i, &goal)| obs.goals[i] == goal && !obs.is_held(i));
        let consistent = goals_kept
            && (0..members.len()).all(|k| {
                reached(k, plan[*at][k]) || plan.get(*at + 1).is_some_and(|c| reached(k, c[k]))
            });
        if !consistent {
            return Follow::Off;
        }
        let was = *at;
        while *at + 1 < plan.len() && (0..members.len()).all(|k| reached(k, plan[*at + 1][k])) {
            *at += 1;
        }
        if *at + 1 >= plan.len() || *at >= *cut {
            return Follow::Done;
        }
        *waited = if *at == was { *waited + 1 } else { 0 };
        if *waited > PLAN_PATIENCE {
            // Robots that failed to move, or a push the plan did not foresee.
            return Follow::Off;
        }
        let mut moves = Vec::with_capacity(members.len());
        for (k, &i) in members.iter().enumerate() {
            let (active, p) = here(k);
            if !active {
                continue;
            }
            let t = match plan[*at + 1][k] {
                GONE => dims.idx(goals[k]),
                c => c,
            };
            if blocked(i, t) {
                return Follow::Off;
            }
            let to = if dims.manhattan(p, t) <= 1 { t } else { p };
            moves.push((i, dims.cell(to)));
        }
        Follow::Moves(moves)
    }
}

/// The fallback's state for one fleet.
pub(super) struct Rescue {
    collision: CollisionSystem,
    vanish: bool,
    seed: u64,
    best: Vec<u32>,
    idle: Vec<u32>,
    goals: Vec<Cell>,
    group: Option<Group>,
    /// No new search before this step (after a failed one).
    retry_at: u32,
    /// Searches failed in a row: each doubles the next group's radius (robots fixed as
    /// obstacles around a small group can leave it no way out).
    failures: u32,
    /// The fallback stands down: off from the start (`finish`, `restart`), or a goal
    /// changed (a lifelong external fleet).
    lifelong: bool,
    pub stats: StallStats,
}

/// Per agent, whether its goal is a shared goal another robot holds now.
fn queued(obs: &FleetObs) -> Vec<bool> {
    let Some(dims) = obs.dims else {
        return vec![false; obs.len()];
    };
    let goals: Vec<u32> = obs.goals.iter().map(|&g| dims.idx(g)).collect();
    let mut occ = vec![u32::MAX; dims.len()];
    for i in (0..obs.len()).filter(|&i| obs.active[i]) {
        occ[dims.idx(obs.positions[i]) as usize] = i as u32;
    }
    (0..obs.len())
        .map(|i| obs.active[i] && crate::planners::station::goal_held(i, &goals, &occ))
        .collect()
}

/// No goal yet.
const NO_GOAL: Cell = Cell {
    row: u32::MAX,
    col: u32::MAX,
};

impl Rescue {
    /// The fallback for a fleet executed under `collision`, whose arrived robots leave
    /// (`vanish`); `off` keeps it off for good.
    pub fn new(collision: CollisionSystem, vanish: bool, off: bool, seed: u64) -> Rescue {
        Rescue {
            collision,
            vanish,
            lifelong: off,
            seed,
            best: Vec::new(),
            idle: Vec::new(),
            goals: Vec::new(),
            group: None,
            retry_at: 0,
            failures: 0,
            stats: StallStats::default(),
        }
    }

    /// Whether agent `i` is in the current group.
    fn member(&self, i: usize) -> bool {
        self.group
            .as_ref()
            .is_some_and(|g| g.members.binary_search(&i).is_ok())
    }

    /// Updates each agent's best distance and the steps since it last got better (after
    /// this step's planning, on D* Lite's costs).
    pub fn track(&mut self, obs: &FleetObs, fleet: &DStarFleet) {
        let n = obs.len();
        self.best.resize(n, u32::MAX);
        self.idle.resize(n, 0);
        self.goals.resize(n, NO_GOAL);
        for i in 0..n {
            if self.goals[i] != NO_GOAL && obs.active[i] && self.goals[i] != obs.goals[i] {
                self.lifelong = true;
            }
            let d = fleet.cost_to_goal(i, obs.positions[i]).unwrap_or(u32::MAX);
            if !obs.active[i] || obs.is_held(i) || self.goals[i] != obs.goals[i] {
                self.goals[i] = obs.goals[i];
                (self.best[i], self.idle[i]) = (d, 0);
            } else if obs.positions[i] == obs.goals[i] || d < self.best[i] {
                (self.best[i], self.idle[i]) = (d, 0);
            } else {
                self.idle[i] += 1;
            }
        }
    }

    /// Forgets the group and its counts (the controller was restored, or a goal changed).
    pub fn reset(&mut self) {
        self.group = None;
        self.idle.iter_mut().for_each(|t| *t = 0);
    }

    /// The cell each agent of the group is sent to this step (`None` for everyone else):
    /// the next configuration of the group's plan, or where it stands while the search
    /// runs. Starts a search for a newly stalled group. `in_time` bounds the search under
    /// a step budget (`budgeted`); without one it runs to its end.
    pub fn next_cells(
        &mut self,
        obs: &FleetObs,
        fleet: &DStarFleet,
        step: u32,
        budgeted: bool,
        in_time: impl Fn() -> bool,
    ) -> Vec<Option<Cell>> {
        let n = obs.len();
        let mut out = vec![None; n];
        if self.lifelong {
            self.group = None;
            return out;
        }
        if self.group.is_none() && step >= self.retry_at {
            self.group = self.stalled_group(obs, fleet);
        }
        let Some(g) = self.group.as_mut() else {
            return out;
        };
        let status = match &mut g.phase {
            Phase::Searching { search, pibt } => {
                let before = search.nodes();
                let status = search.run(&g.grid, pibt, EXPANSIONS_PER_STEP, || {
                    !budgeted || in_time()
                });
                self.stats.nodes += (search.nodes() - before) as u64;
                Some((status, false))
            }
            Phase::Puzzling(puzzle) => {
                let before = puzzle.states();
                let status = puzzle.run(|| !budgeted || in_time());
                self.stats.nodes += (puzzle.states() - before) as u64;
                Some((status, true))
            }
            Phase::Following { .. } => None,
        };
        if let Some((status, puzzle)) = status {
            match status {
                Status::Solved(plan) => {
                    self.stats.solved += 1;
                    self.failures = 0;
                    g.follow_plan(plan, if puzzle { usize::MAX } else { MAX_FOLLOW });
                }
                Status::Failed => {
                    self.stats.failed += 1;
                    self.failures += 1;
                    // After LaCAM, the puzzle is tried at once (`stalled_group`).
                    self.retry_at = step + if puzzle { STALL_STEPS } else { 1 };
                    self.release();
                    return out;
                }
                Status::Running => {
                    // The group waits where it stands for the search.
                    for &i in &g.members {
                        out[i] = Some(obs.positions[i]);
                    }
                    self.stats.agent_steps += g.members.len() as u64;
                    return out;
                }
            }
        }
        match g.follow(obs, |i, c| fleet.knowledge.view(i).is_blocked(c)) {
            Follow::Off => self.release(),
            Follow::Done => {
                // Free: the planner takes over again.
                for &i in &g.members {
                    self.idle[i] = 0;
                }
                self.release();
            }
            Follow::Moves(moves) => {
                self.stats.agent_steps += moves.len() as u64;
                for (i, c) in moves {
                    out[i] = Some(c);
                }
            }
        }
        out
    }

    fn release(&mut self) {
        self.group = None;
    }

    /// Whether `cell` is kept for the group's plan: an agent outside the group is not sent
    /// there.
    pub fn reserved(&self, cell: u32) -> bool {
        self.group
            .as_ref()
            .is_some_and(|g| g.footprint.get(cell as usize).copied().unwrap_or(false))
    }

    /// Agent `i` got a new goal or left: a group it is in is dropped.
    pub fn forget(&mut self, i: usize) {
        if self.member(i) {
            self.release();
        }
    }
}

#[cfg(test)]
mod tests;

//! `dstar`: every agent follows its own incremental D* Lite plan on its knowledge.
//! [`DStarFleet`] holds the per-agent planners and is also the D* Lite half of the hybrid.

use super::moves::{action_towards, report_if_full};
use super::policy::{FleetError, FleetPolicy, PolicySetup, PolicyStats};
use crate::grid::{Action, Cell, Dims};
use crate::knowledge::FleetKnowledge;
use crate::planners::DStarLite;
use crate::sim::FleetObs;

/// Per-agent D* Lite over the fleet's knowledge. Also the D* Lite half of the hybrid.
#[derive(Clone)]
pub struct DStarFleet {
    dims: Dims,
    pub knowledge: FleetKnowledge,
    planners: Vec<Option<DStarLite>>,
    /// Per agent: how many times its view changed passability (for caches built on it).
    epochs: Vec<u64>,
    retired_expansions: u64,
    /// Per agent: its planner's bytes after its last plan; and their sum.
    bytes: Vec<usize>,
    total_bytes: usize,
    /// [`PLANNERS_BYTES`], or what [`DStarFleet::set_memory_cap`] set.
    cap: usize,
}

/// The most memory all planners of a fleet hold together. Past it, the planners holding
/// the most (agents other than the one just planned) are dropped and search afresh at
/// their next plan: a planner keeps the tiles its search touched, about a whole map for a
/// far goal, and 10,000 of them on a 500 x 140 floor would not fit in memory.
pub const PLANNERS_BYTES: usize = 2 << 30;

impl DStarFleet {
    pub fn new(setup: &PolicySetup) -> Result<Self, FleetError> {
        Ok(DStarFleet {
            dims: setup.dims,
            knowledge: FleetKnowledge::new(setup.share, setup.dims, setup.agents, setup.known)?,
            planners: (0..setup.agents).map(|_| None).collect(),
            epochs: vec![0; setup.agents],
            retired_expansions: 0,
            bytes: vec![0; setup.agents],
            total_bytes: 0,
            cap: PLANNERS_BYTES,
        })
    }

    /// Fuses this step's observations (own sensing, then the share round).
    pub fn observe(&mut self, obs: &FleetObs) {
        while self.knowledge.agents() < obs.len() {
            self.knowledge.add_agent();
            self.planners.push(None);
            self.epochs.push(0);
            self.bytes.push(0);
        }
        self.knowledge.observe(obs);
        self.knowledge.share(obs.step, &obs.positions, &obs.active);
    }

    /// Brings agent `i`'s plan up to date and returns its next cell, or `None` when its
    /// goal is unreachable on its knowledge.
    pub fn plan(&mut self, i: usize, pos: Cell, goal: Cell) -> Option<Cell> {
        self.plan_until(i, pos, goal, None)
            .expect("planning without a deadline finishes")
    }

    /// [`DStarFleet::plan`] that stops its search at `deadline`: `None` when it did (the
    /// search goes on at the agent's next plan; until then it has no plan to follow).
    pub fn plan_until(
        &mut self,
        i: usize,
        pos: Cell,
        goal: Cell,
        deadline: Option<std::time::Instant>,
    ) -> Option<Option<Cell>> {
        let (p, g) = (self.dims.idx(pos), self.dims.idx(goal));
        let planner = self.planners[i].get_or_insert_with(|| DStarLite::new(self.dims, p, g));
        if planner.goal() != g || self.knowledge.changes_lost(i) {
            // A new goal, or changes it never took: the search starts over.
            planner.set_goal(g);
        }
        planner.move_to(p);
        let changes = self.knowledge.take_changes(i);
        if !changes.is_empty() {
            self.epochs[i] += 1;
        }
        let view = self.knowledge.view(i);
        planner.notify_changed(view, &changes);
        let r = planner.compute_until(view, deadline);
        let next = r.map(|cost| cost.and_then(|_| planner.next_step(view)));
        let bytes = planner.memory_bytes();
        self.knowledge.return_buffer(i, changes);
        self.total_bytes = self.total_bytes - self.bytes[i] + bytes;
        self.bytes[i] = bytes;
        while self.total_bytes > self.cap {
            let Some(j) = (0..self.bytes.len())
                .filter(|&j| j != i && self.bytes[j] > 0)
                .max_by_key(|&j| self.bytes[j])
            else {
                break;
            };
            self.retire(j);
        }
        next.map(|n| n.map(|n| self.dims.cell(n)))
    }

    /// Caps the planners' memory at `bytes` instead of [`PLANNERS_BYTES`].
    pub fn set_memory_cap(&mut self, bytes: usize) {
        self.cap = bytes;
    }

    /// Bytes all planners hold (as of each one's last plan).
    pub fn planner_bytes(&self) -> usize {
        self.total_bytes
    }

    /// Agent `i`'s next cell on its last plan, without repairing it (the view's changes
    /// stay pending for its next [`DStarFleet::plan`]): what a step out of time does.
    /// `None` when it has no plan for `goal` yet; `Some(None)` when its plan has no next
    /// cell from `pos` (the plan's costs may be stale: the ranking still checks walls).
    pub fn follow(&mut self, i: usize, pos: Cell, goal: Cell) -> Option<Option<Cell>> {
        let (p, g) = (self.dims.idx(pos), self.dims.idx(goal));
        let planner = self.planners.get_mut(i)?.as_mut()?;
        if planner.goal() != g || !planner.initialized() {
            return None;
        }
        planner.move_to(p);
        let next = planner.next_step(self.knowledge.view(i));
        Some(next.map(|n| self.dims.cell(n)))
    }

    /// A number that changes whenever a cell of agent `i`'s view flips passability (as
    /// seen by [`DStarFleet::plan`]): what was computed on the view with the same number
    /// still holds.
    pub fn view_epoch(&self, i: usize) -> u64 {
        self.epochs.get(i).copied().unwrap_or(0)
    }

    /// Agent `i`'s D* Lite estimate of the cost from `cell` to its goal (`None` before
    /// its first plan or when unknown).
    pub fn cost_to_goal(&self, i: usize, cell: Cell) -> Option<u32> {
        let p = self.planners.get(i)?.as_ref()?;
        let c = p.cost_to_goal(self.dims.idx(cell));
        (c < crate::planners::INF).then_some(c)
    }

    /// The current planned path of agent `i` (for display), at most `max_len` cells.
    pub fn path(&self, i: usize, max_len: usize) -> Vec<Cell> {
        match &self.planners[i] {
            Some(p) => p
                .path(self.knowledge.view(i), max_len)
                .into_iter()
                .map(|c| self.dims.cell(c))
                .collect(),
            None => Vec::new(),
        }
    }

    /// Replaces the knowledge (a durable session restored from a snapshot); plans are
    /// rebuilt from it at the next step.
    pub fn set_knowledge(&mut self, knowledge: FleetKnowledge) {
        let mut knowledge = knowledge;
        knowledge.restored();
        self.planners = (0..knowledge.agents()).map(|_| None).collect();
        self.bytes = vec![0; knowledge.agents()];
        self.total_bytes = 0;
        self.epochs = (0..knowledge.agents())
            .map(|i| self.epochs.get(i).map_or(0, |e| e + 1))
            .collect();
        self.knowledge = knowledge;
    }

    /// Frees agent `i`'s planner (it arrived or left).
    pub fn retire(&mut self, i: usize) {
        if let Some(p) = self.planners[i].take() {
            self.retired_expansions += p.expansions();
        }
        if let Some(b) = self.bytes.get_mut(i) {
            self.total_bytes -= std::mem::take(b);
        }
    }

    pub fn stats(&self) -> PolicyStats {
        let live = self.planners.iter().flatten();
        PolicyStats {
            expansions: self.retired_expansions + live.clone().map(|p| p.expansions()).sum::<u64>(),
            traffic: self.knowledge.traffic(),
            memory_bytes: (self.knowledge.bytes() + live.map(|p| p.memory_bytes()).sum::<usize>())
                as u64,
            ..PolicyStats::default()
        }
    }

    fn map_changed(&mut self, step: u32, changes: &[(Cell, bool)]) {
        report_if_full(&mut self.knowledge, self.dims, step, changes);
    }
}

/// `dstar`: every agent follows its own incremental D* Lite plan.
#[derive(Clone)]
pub struct DStarPolicy {
    fleet: DStarFleet,
    step: u32,
}

impl DStarPolicy {
    pub fn new(setup: &PolicySetup) -> Result<Self, FleetError> {
        Ok(DStarPolicy {
            fleet: DStarFleet::new(setup)?,
            step: 0,
        })
    }
}

impl FleetPolicy for DStarPolicy {
    fn name(&self) -> &'static str {
        "dstar"
    }
    fn act(&mut self, obs: &FleetObs, actions: &mut Vec<Action>) {
        self.step = obs.step;
        self.fleet.observe(obs);
        actions.clear();
        for i in 0..obs.len() {
            if !obs.active[i] {
                self.fleet.retire(i);
                actions.push(Action::Wait);
                continue;
            }
            let next = self.fleet.plan(i, obs.positions[i], obs.goals[i]);
            actions.push(action_towards(obs, i, next));
        }
    }
    fn map_changed(&mut self, changes: &[(Cell, bool)]) {
        self.fleet.map_changed(self.step, changes);
    }
    fn stats(&self) -> PolicyStats {
        self.fleet.stats()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::maps::Instance;
    use crate::sim::{Env, SimConfig};

    /// Past the cap the largest planners go, and their agents plan again from scratch to
    /// the same next cells as an uncapped fleet.
    #[test]
    fn the_planners_memory_cap_drops_the_largest_and_they_plan_again() {
        let inst = Instance::random(48, 0.2, 24, 5).unwrap();
        let env = Env::new(&inst, SimConfig::default()).unwrap();
        let setup = PolicySetup {
            dims: inst.grid.dims(),
            collision: crate::sim::CollisionSystem::Priority,
            on_target: crate::sim::OnTarget::Finish,
            agents: 24,
            share: Default::default(),
            known: None,
            seed: 0,
        };
        let (mut free, mut capped) = (
            DStarFleet::new(&setup).unwrap(),
            DStarFleet::new(&setup).unwrap(),
        );
        let mut obs = FleetObs::default();
        env.observe(&mut obs);
        free.observe(&obs);
        capped.observe(&obs);
        let plan_all = |f: &mut DStarFleet| -> Vec<Option<Cell>> {
            (0..24)
                .map(|i| f.plan(i, obs.positions[i], obs.goals[i]))
                .collect()
        };
        let all = plan_all(&mut free);
        let one = free.planner_bytes() / 24;
        capped.set_memory_cap(4 * one);
        assert_eq!(plan_all(&mut capped), all);
        assert!(capped.planner_bytes() <= 4 * one + free.bytes.iter().max().unwrap());
        assert!(capped.planners.iter().filter(|p| p.is_some()).count() < 24);
        assert_eq!(plan_all(&mut capped), all, "dropped planners search again");
    }
}

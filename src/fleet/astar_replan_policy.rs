//! `astar-replan`: A* from scratch for every agent at every step (what the CHS authors'
//! Python code does in effect), the baseline that shows what D* Lite's reuse buys.

use super::moves::{action_towards, report_if_full};
use super::policy::{FleetError, FleetPolicy, PolicySetup, PolicyStats};
use crate::grid::{Action, Cell, Dims};
use crate::knowledge::FleetKnowledge;
use crate::planners::AStar;
use crate::sim::FleetObs;

/// `astar-replan`: A* from scratch for every agent at every step.
pub struct AStarReplanPolicy {
    dims: Dims,
    knowledge: FleetKnowledge,
    astar: AStar,
    step: u32,
}

impl AStarReplanPolicy {
    pub fn new(setup: &PolicySetup) -> Result<Self, FleetError> {
        Ok(AStarReplanPolicy {
            dims: setup.dims,
            knowledge: FleetKnowledge::new(setup.share, setup.dims, setup.agents, setup.known)?,
            astar: AStar::default(),
            step: 0,
        })
    }
}

impl FleetPolicy for AStarReplanPolicy {
    fn name(&self) -> &'static str {
        "astar-replan"
    }
    fn act(&mut self, obs: &FleetObs, actions: &mut Vec<Action>) {
        self.step = obs.step;
        while self.knowledge.agents() < obs.len() {
            self.knowledge.add_agent();
        }
        self.knowledge.observe(obs);
        self.knowledge.share(obs.step, &obs.positions, &obs.active);
        actions.clear();
        for i in 0..obs.len() {
            let _ = self.knowledge.take_changes(i);
            if !obs.active[i] {
                actions.push(Action::Wait);
                continue;
            }
            let (p, g) = (self.dims.idx(obs.positions[i]), self.dims.idx(obs.goals[i]));
            let next = self
                .astar
                .cost_only(self.knowledge.view(i), p, g)
                .map(|_| self.dims.cell(self.astar.first_step(p, g)));
            actions.push(action_towards(obs, i, next));
        }
    }
    fn map_changed(&mut self, changes: &[(Cell, bool)]) {
        report_if_full(&mut self.knowledge, self.dims, self.step, changes);
    }
    fn stats(&self) -> PolicyStats {
        PolicyStats {
            expansions: self.astar.expansions,
            traffic: self.knowledge.traffic(),
            memory_bytes: self.knowledge.bytes() as u64,
            ..PolicyStats::default()
        }
    }
}

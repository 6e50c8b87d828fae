//! `pibt`: full-information PIBT on the true map, collision-free by construction: the
//! quality reference and the expert the learned policy imitates.

use super::moves::{apply_to_truth, follow_rule, moves_to};
use super::policy::{FleetError, FleetPolicy, PolicySetup, PolicyStats};
use crate::grid::{Action, Cell, Grid};
use crate::planners::{FollowRule, Pibt};
use crate::sim::{CollisionSystem, FleetObs, OnTarget};

/// `pibt`: full-information PIBT on the true map.
pub struct PibtPolicy {
    grid: Grid,
    /// Whether the executor carries out cycles (only `soft` does); PIBT plans none
    /// where it does not.
    cycles: bool,
    /// Which occupied cells PIBT may plan into (see [`follow_rule`]).
    rule: FollowRule,
    /// Arrived agents leave the map (`on_target = finish`).
    vanish: bool,
    pibt: Option<Pibt>,
    seed: u64,
    pos: Vec<u32>,
}

impl PibtPolicy {
    pub fn new(setup: &PolicySetup) -> Result<Self, FleetError> {
        let grid = setup.known.ok_or(FleetError::NeedsTrueMap("pibt"))?.clone();
        Ok(PibtPolicy {
            grid,
            cycles: setup.collision == CollisionSystem::Soft,
            rule: follow_rule(setup.collision),
            vanish: setup.on_target == OnTarget::Finish,
            pibt: None,
            seed: setup.seed,
            pos: Vec::new(),
        })
    }

    /// Next cells for every agent (the expert's labels for the learned policy).
    pub fn next_cells(&mut self, obs: &FleetObs) -> Vec<Cell> {
        let d = self.grid.dims();
        let goals: Vec<u32> = obs.goals.iter().map(|c| d.idx(*c)).collect();
        let pibt = self.pibt.get_or_insert_with(|| {
            Pibt::new(&self.grid, &goals, self.seed)
                .with_cycles(self.cycles)
                .with_rule(self.rule)
                .with_vanishing(self.vanish)
        });
        for (i, &g) in goals.iter().enumerate() {
            if pibt.goal(i) != Some(g) {
                pibt.set_goal(&self.grid, i, g);
            }
        }
        self.pos.clear();
        self.pos.extend(obs.positions.iter().map(|c| d.idx(*c)));
        pibt.step(&self.grid, &self.pos, &obs.active)
            .into_iter()
            .map(|c| d.cell(c))
            .collect()
    }
}

impl FleetPolicy for PibtPolicy {
    fn name(&self) -> &'static str {
        "pibt"
    }
    fn act(&mut self, obs: &FleetObs, actions: &mut Vec<Action>) {
        let next = self.next_cells(obs);
        moves_to(&obs.positions, &next, actions);
    }
    fn map_changed(&mut self, changes: &[(Cell, bool)]) {
        apply_to_truth(&mut self.grid, self.pibt.as_mut(), changes);
    }
    fn stats(&self) -> PolicyStats {
        PolicyStats::default()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::maps::Instance;

    /// Runs PIBT through the simulator (the executor refuses what it cannot carry out).
    fn solves(collision: CollisionSystem, seed: u64, agents: usize) -> bool {
        use crate::sim::{Env, SimConfig};
        let inst = Instance::random(40, 0.3, agents, seed).unwrap();
        let sim = SimConfig {
            collision,
            max_steps: 320,
            seed,
            ..SimConfig::default()
        };
        let mut env = Env::new(&inst, sim.clone()).unwrap();
        let setup = PolicySetup {
            dims: inst.grid.dims(),
            collision,
            on_target: sim.on_target,
            agents,
            share: Default::default(),
            known: Some(&inst.grid),
            seed,
        };
        let mut pol = PibtPolicy::new(&setup).unwrap();
        let (mut obs, mut actions) = (FleetObs::default(), Vec::new());
        while !env.is_done() {
            env.observe(&mut obs);
            pol.act(&obs, &mut actions);
            env.step(&actions);
        }
        env.metrics().csr == 1.0
    }

    #[test]
    fn clears_dense_maps_under_the_priority_executor() {
        // Each of these livelocked before PIBT stopped proposing cycles the executor
        // cannot carry out and retried the moves it refused (0.23 SR in this cell then).
        let failed: Vec<u64> = (0..8)
            .filter(|&s| !solves(CollisionSystem::Priority, s, 128))
            .collect();
        assert!(failed.is_empty(), "seeds {failed:?} not solved");
    }
}

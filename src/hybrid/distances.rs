//! Exact distance tables on each agent's own knowledge, for the inheritance's swap
//! technique.
//!
//! D* Lite knows the cost to the goal only of the cells its search expanded, which are
//! those between the agent and its goal; the swap test also asks about the cells behind
//! an agent and along another agent's corridor. A table is one BFS from the agent's goal
//! on its view (unknown cells count as free, as D* Lite plans), built the first time a
//! swap test asks for it and kept until the view flips a cell or the goal changes.

use super::inherit::Terrain;
use crate::grid::{bfs_distances, Cell, Dims, Passability};
use crate::policies::DStarFleet;
use std::cell::RefCell;
use std::collections::VecDeque;

/// The most table cells kept at once (4 bytes each: 64 MiB). Beyond it the oldest table
/// is dropped and rebuilt when asked for again.
const MAX_CELLS: usize = 16 << 20;

/// One table: for which goal and which view epoch it was built.
#[derive(Clone, Debug)]
struct Table {
    goal: u32,
    epoch: u64,
    dist: Vec<u32>,
}

/// The cached tables, one slot per agent, with the build order for eviction.
#[derive(Clone, Debug, Default)]
pub struct DistanceTables {
    tables: Vec<Option<Table>>,
    built: VecDeque<usize>,
    /// Tables built over the lifetime (the tests count them).
    builds: u64,
}

impl DistanceTables {
    fn capacity(dims: Dims) -> usize {
        (MAX_CELLS / dims.len().max(1)).max(2)
    }

    /// Agent `i`'s distance from `cell` to `goal` on its view.
    fn distance(&mut self, fleet: &DStarFleet, i: usize, goal: u32, cell: u32) -> u32 {
        if self.tables.len() <= i {
            self.tables.resize(i + 1, None);
        }
        let epoch = fleet.view_epoch(i);
        let fresh = matches!(&self.tables[i], Some(t) if t.goal == goal && t.epoch == epoch);
        if !fresh {
            let view = fleet.knowledge.view(i);
            let dims = Dims {
                width: view.width(),
                height: view.height(),
            };
            if self.tables[i].is_none() {
                while self.built.len() >= Self::capacity(dims) {
                    if let Some(old) = self.built.pop_front() {
                        self.tables[old] = None;
                    }
                }
                self.built.push_back(i);
            }
            self.tables[i] = Some(Table {
                goal,
                epoch,
                dist: bfs_distances(view, goal),
            });
            self.builds += 1;
        }
        let t = self.tables[i].as_ref().expect("built above");
        t.dist[cell as usize]
    }

    /// Forgets agent `i`'s table (it left or got a new goal).
    pub fn forget(&mut self, i: usize) {
        if let Some(slot) = self.tables.get_mut(i) {
            if slot.take().is_some() {
                self.built.retain(|&k| k != i);
            }
        }
    }
}

/// The [`Terrain`] of one step: every agent's view and goal, tables built on demand.
pub struct KnownTerrain<'a> {
    pub dims: Dims,
    pub fleet: &'a DStarFleet,
    pub goals: &'a [Cell],
    pub tables: RefCell<&'a mut DistanceTables>,
}

impl Terrain for KnownTerrain<'_> {
    fn blocked(&self, agent: usize, cell: u32) -> bool {
        self.fleet.knowledge.view(agent).is_blocked(cell)
    }
    fn distance(&self, agent: usize, cell: u32) -> u32 {
        let goal = self.dims.idx(self.goals[agent]);
        self.tables
            .borrow_mut()
            .distance(self.fleet, agent, goal, cell)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::maps::{parse_ascii, Instance};
    use crate::policies::PolicySetup;
    use crate::sim::{Env, FleetObs, SimConfig};

    #[test]
    fn tables_are_reused_until_the_view_flips_a_cell() {
        // A wall between the agent (top left) and its goal (bottom left), open on the right;
        // the agent's sensor (radius 1) has not seen it at the start.
        let grid = parse_ascii(".......\n.......\n@@@@@@.\n.......").unwrap();
        let dims = grid.dims();
        let inst = Instance {
            grid,
            starts: vec![Cell::new(0, 0)],
            goals: vec![Cell::new(3, 0)],
        };
        let sim = SimConfig {
            obs_radius: 1,
            ..SimConfig::default()
        };
        let mut env = Env::new(&inst, sim.clone()).unwrap();
        let setup = PolicySetup {
            dims,
            collision: sim.collision,
            on_target: sim.on_target,
            agents: 1,
            share: Default::default(),
            known: None,
            seed: 0,
            model: None,
            hybrid: Default::default(),
        };
        let mut fleet = DStarFleet::new(&setup).unwrap();
        let mut tables = DistanceTables::default();
        let goal = dims.idx(inst.goals[0]);
        let start = dims.idx(inst.starts[0]);
        let mut obs = FleetObs::default();
        env.observe(&mut obs);
        fleet.observe(&obs);
        fleet.plan(0, obs.positions[0], obs.goals[0]);
        // The wall is unknown: straight down.
        assert_eq!(tables.distance(&fleet, 0, goal, start), 3);
        assert_eq!(tables.distance(&fleet, 0, goal, start), 3);
        assert_eq!(
            tables.builds, 1,
            "a table is reused while the view is the same"
        );
        // One step down: the sensor sees two cells of the wall, the view flips them, and the
        // table follows: round the known part of the wall through (2, 2).
        env.step(&[crate::grid::Action::Down]);
        env.observe(&mut obs);
        fleet.observe(&obs);
        fleet.plan(0, obs.positions[0], obs.goals[0]);
        assert_eq!(tables.distance(&fleet, 0, goal, start), 7);
        assert_eq!(tables.builds, 2);
        tables.forget(0);
        assert_eq!(tables.distance(&fleet, 0, goal, start), 7);
        assert_eq!(tables.builds, 3);
    }

    #[test]
    fn capacity_bounds_the_tables_kept() {
        let big = Dims {
            width: 4096,
            height: 4096,
        };
        assert_eq!(DistanceTables::capacity(big), 2);
        let small = Dims {
            width: 40,
            height: 40,
        };
        assert!(DistanceTables::capacity(small) >= 128 * 40);
    }
}

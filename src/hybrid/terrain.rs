//! The swap technique's terrain: each agent's view and its exact distances to its goal
//! there, the [`Terrain`] that the inheritance's swap test reads.
//!
//! D* Lite knows the cost to the goal only of the cells its search expanded, which are
//! those between the agent and its goal; the swap test also asks about the cells behind
//! an agent and along another agent's corridor. A BFS table ([`crate::distance::bfs`]) is
//! one search from the agent's goal on its view (unknown cells count as free, as D* Lite
//! plans), built the first time a swap test asks for it and kept until the view flips a
//! cell or the goal changes ([`AgentTables`]). Where every agent plans on the common map,
//! a table belongs to its goal, not to an agent: agents with the same goal (a warehouse's
//! few stations) share it, and it follows the map's flips instead of being dropped at each
//! one ([`GoalTables::follow`]). The contraflow tables are [`super::flow_tables`]'.

use super::inherit::Terrain;
use crate::distance::{bfs, AgentTables, GoalTables, Table};
use crate::fleet::DStarFleet;
use crate::grid::{Cell, Dims, Passability};
use std::cell::RefCell;

/// The cached BFS tables of the swap technique.
#[derive(Clone, Debug, Default)]
pub struct DistanceTables {
    /// Per agent, on views of their own.
    cache: AgentTables<u32>,
    /// Per goal, on the common map.
    by_goal: GoalTables,
    /// Tables built over the lifetime (the tests count them).
    builds: u64,
    /// Milliseconds spent building them, over the lifetime (the step budget leaves it out
    /// of what it estimates the resolution costs).
    pub build_ms: f64,
    /// The average time of one build, milliseconds.
    avg_ms: f64,
}

impl DistanceTables {
    /// Agent `i`'s distance from `cell` to `goal` on its view.
    fn distance(&mut self, fleet: &DStarFleet, i: usize, goal: u32, cell: u32) -> u32 {
        let view = fleet.knowledge.view(i);
        if let Some(version) = fleet.knowledge.common_version() {
            self.follow(fleet);
            if let Some(d) = self.by_goal.exact(goal, cell) {
                return d;
            }
            let table = self.build(view, goal, version);
            let d = table.values[cell as usize];
            self.by_goal.store(view.dims(), table);
            return d;
        }
        let epoch = fleet.view_epoch(i);
        if self.cache.current(i, goal, epoch).is_none() {
            let table = self.build(view, goal, epoch);
            self.cache.store(i, view.dims(), table);
        }
        let t = self.cache.current(i, goal, epoch).expect("built above");
        t.values[cell as usize]
    }

    /// Brings the goals' tables up to the common map's flips since they last looked (the
    /// hybrid calls it at every step, before the log drops what the planners have read; see
    /// [`GoalTables::follow`]). The map flips cells somewhere at almost every step while it
    /// is discovered, and dropping every table then was most of the swap technique's cost
    /// on big floors.
    pub fn follow(&mut self, fleet: &DStarFleet) {
        let Some(version) = fleet.knowledge.common_version() else {
            return;
        };
        if version == self.by_goal.seen() {
            return;
        }
        let view = fleet.knowledge.view(0);
        let flips = fleet.knowledge.common_flips_since(self.by_goal.seen());
        self.by_goal.follow(version, flips, |x| view.is_blocked(x));
    }

    /// One table: the BFS from `goal` on `view`, timed.
    fn build(&mut self, view: &crate::knowledge::Knowledge, goal: u32, epoch: u64) -> Table<u32> {
        let t0 = std::time::Instant::now();
        let values = bfs(view, goal);
        let ms = t0.elapsed().as_secs_f64() * 1e3;
        self.build_ms += ms;
        self.avg_ms = match self.builds {
            0 => ms,
            _ => self.avg_ms + 0.1 * (ms - self.avg_ms),
        };
        self.builds += 1;
        Table {
            goal,
            epoch,
            values,
        }
    }

    /// Forgets agent `i`'s table (it left or got a new goal). A table of the common map
    /// belongs to its goal and stays for the others heading there.
    pub fn forget(&mut self, i: usize) {
        self.cache.forget(i);
    }
}

/// The [`Terrain`] of one step: every agent's view and goal, tables built on demand.
pub struct KnownTerrain<'a> {
    pub dims: Dims,
    pub fleet: &'a DStarFleet,
    pub goals: &'a [Cell],
    pub tables: RefCell<&'a mut DistanceTables>,
    /// The step's end under a budget: past it no swap test runs (they build tables).
    pub deadline: Option<std::time::Instant>,
    /// Swap tests skipped because of `deadline`.
    pub skipped: std::cell::Cell<u64>,
}

impl Terrain for KnownTerrain<'_> {
    fn blocked(&self, agent: usize, cell: u32) -> bool {
        self.fleet.knowledge.view(agent).is_blocked(cell)
    }
    fn in_time(&self) -> bool {
        // A swap test may build two tables (the agent's and its partner's).
        let test = std::time::Duration::from_secs_f64(2.0 * self.tables.borrow().avg_ms / 1e3);
        let late = self
            .deadline
            .is_some_and(|d| std::time::Instant::now() + test >= d);
        if late {
            self.skipped.set(self.skipped.get() + 1);
        }
        !late
    }
    fn distance(&self, agent: usize, cell: u32) -> u32 {
        let goal = self.dims.idx(self.goals[agent]);
        self.tables
            .borrow_mut()
            .distance(self.fleet, agent, goal, cell)
    }
}

#[cfg(test)]
pub(super) mod tests {
    use super::*;
    use crate::fleet::PolicySetup;
    use crate::maps::{parse_ascii, Instance};
    use crate::sim::{Env, FleetObs, SimConfig};

    /// A wall between the top rows and the bottom one, open on the right, with agents at
    /// `starts` bound for `goals`, sensing `radius` round them; the fleet knows nothing yet.
    fn behind_a_wall(
        starts: Vec<Cell>,
        goals: Vec<Cell>,
        radius: u32,
        share: crate::knowledge::ShareConfig,
    ) -> (Env, DStarFleet) {
        let grid = parse_ascii(".......\n.......\n@@@@@@.\n.......").unwrap();
        let dims = grid.dims();
        let agents = starts.len();
        let inst = Instance {
            grid,
            starts,
            goals,
        };
        let sim = SimConfig {
            obs_radius: radius,
            ..SimConfig::default()
        };
        let env = Env::new(&inst, sim.clone()).unwrap();
        let setup = PolicySetup {
            dims,
            collision: sim.collision,
            on_target: sim.on_target,
            agents,
            share,
            known: None,
            seed: 0,
        };
        (env, DStarFleet::new(&setup).unwrap())
    }

    /// One agent at the top left behind the wall from its goal at the bottom left; its
    /// sensor (radius 1) has not seen the wall at the start. Returns the world, the fleet
    /// after its first observation and plan, the goal and the start.
    pub(in crate::hybrid) fn walled() -> (Env, DStarFleet, u32, u32) {
        let (start, goal) = (Cell::new(0, 0), Cell::new(3, 0));
        let (env, mut fleet) = behind_a_wall(vec![start], vec![goal], 1, Default::default());
        let dims = fleet.knowledge.view(0).dims();
        step_and_observe(&env, &mut fleet);
        (env, fleet, dims.idx(goal), dims.idx(start))
    }

    /// The fleet observes the world and plans.
    pub(in crate::hybrid) fn step_and_observe(env: &Env, fleet: &mut DStarFleet) {
        let mut obs = FleetObs::default();
        env.observe(&mut obs);
        fleet.observe(&obs);
        fleet.plan(0, obs.positions[0], obs.goals[0]);
    }

    #[test]
    fn tables_are_reused_until_the_view_flips_a_cell() {
        let (mut env, mut fleet, goal, start) = walled();
        let mut tables = DistanceTables::default();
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
        step_and_observe(&env, &mut fleet);
        assert_eq!(tables.distance(&fleet, 0, goal, start), 7);
        assert_eq!(tables.builds, 2);
        // On the common map the table is the goal's: forgetting the agent keeps it.
        tables.forget(0);
        assert_eq!(tables.distance(&fleet, 0, goal, start), 7);
        assert_eq!(tables.builds, 2);
    }

    /// Two agents heading to one goal, (3, 0), from either end of the top row of
    /// `walled`'s map, with the knowledge set-up `share`; each has seen (radius 2) its own
    /// end of the wall, both planned once.
    fn two_to_one_goal(share: crate::knowledge::ShareConfig) -> (DStarFleet, u32, [u32; 2]) {
        let starts = vec![Cell::new(0, 0), Cell::new(0, 6)];
        // The simulator wants goals of their own; both plan for (3, 0) below.
        let goal = Cell::new(3, 0);
        let (env, mut fleet) = behind_a_wall(starts.clone(), vec![goal, Cell::new(3, 1)], 2, share);
        let dims = fleet.knowledge.view(0).dims();
        let mut obs = FleetObs::default();
        env.observe(&mut obs);
        fleet.observe(&obs);
        for i in 0..2 {
            fleet.plan(i, obs.positions[i], goal);
        }
        (
            fleet,
            dims.idx(goal),
            [dims.idx(starts[0]), dims.idx(starts[1])],
        )
    }

    #[test]
    fn agents_with_one_goal_share_its_table_on_the_common_map_only() {
        use crate::knowledge::{KnowledgeMode, ShareConfig};
        let at = |fleet: &DStarFleet, r, c| fleet.knowledge.view(0).dims().idx(Cell::new(r, c));
        // The common map knows both ends of the wall (row 2, columns 0-2 and 4-5): one BFS
        // for both agents, exact for each.
        let (fleet, goal, [a, b]) = two_to_one_goal(ShareConfig::default());
        assert!(fleet.knowledge.common_version().is_some());
        let mut tables = DistanceTables::default();
        assert_eq!(tables.distance(&fleet, 0, goal, a), 9);
        assert_eq!(tables.distance(&fleet, 1, goal, b), 9);
        assert_eq!(tables.distance(&fleet, 1, goal, at(&fleet, 1, 2)), 6);
        assert_eq!(tables.distance(&fleet, 0, goal, at(&fleet, 1, 2)), 6);
        assert_eq!(tables.builds, 1, "one goal, one table");
        // Views of their own (local knowledge): one table per agent, each on its own view.
        // From (1, 2) agent 0 knows the wall below, agent 1 does not.
        let local = ShareConfig {
            mode: KnowledgeMode::Local,
            ..ShareConfig::default()
        };
        let (fleet, goal, [a, b]) = two_to_one_goal(local);
        assert!(fleet.knowledge.common_version().is_none());
        let mut tables = DistanceTables::default();
        assert_eq!(tables.distance(&fleet, 0, goal, a), 9);
        assert_eq!(tables.distance(&fleet, 1, goal, b), 9);
        assert_eq!(tables.distance(&fleet, 0, goal, at(&fleet, 1, 2)), 6);
        assert_eq!(tables.distance(&fleet, 1, goal, at(&fleet, 1, 2)), 4);
        assert_eq!(tables.builds, 2);
    }

    /// The goals' tables follow the common map's flips: whatever the map does (walls
    /// appearing near and far, cells freed, flips dropped from the log before the tables
    /// saw them), every answer is the fresh BFS's, and most answers come without one.
    #[test]
    fn goal_tables_that_follow_the_flips_answer_as_a_fresh_search() {
        use crate::knowledge::Delta;
        use rand::{Rng, SeedableRng};
        let (mut asked, mut built) = (0u64, 0u64);
        for seed in 0..20u64 {
            let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
            let dims = Dims {
                width: 14,
                height: 11,
            };
            let setup = PolicySetup {
                dims,
                collision: Default::default(),
                on_target: Default::default(),
                agents: 3,
                share: Default::default(),
                known: None,
                seed,
            };
            let mut fleet = DStarFleet::new(&setup).unwrap();
            let goals: Vec<u32> = (0..3)
                .map(|_| rng.random_range(0..dims.len() as u32))
                .collect();
            let mut tables = DistanceTables::default();
            for round in 0..40u32 {
                let deltas: Vec<Delta> = (0..rng.random_range(0..4))
                    .map(|_| Delta {
                        cell: rng.random_range(0..dims.len() as u32),
                        blocked: rng.random_bool(0.85),
                    })
                    .collect();
                fleet.knowledge.report(round, &deltas);
                if round % 9 == 8 {
                    // Every planner reads the flips and the log drops them unseen.
                    for i in 0..3 {
                        let c = fleet.knowledge.take_changes(i);
                        fleet.knowledge.return_buffer(i, c);
                    }
                    fleet.knowledge.compact(&[Cell::new(0, 0); 3]);
                } else {
                    tables.follow(&fleet);
                }
                for _ in 0..6 {
                    let (i, cell) = (
                        rng.random_range(0..3),
                        rng.random_range(0..dims.len() as u32),
                    );
                    let fresh = bfs(fleet.knowledge.view(i), goals[i])[cell as usize];
                    let before = tables.builds;
                    assert_eq!(
                        tables.distance(&fleet, i, goals[i], cell),
                        fresh,
                        "seed {seed}, round {round}, goal {}, cell {cell}",
                        goals[i]
                    );
                    asked += 1;
                    built += tables.builds - before;
                }
            }
        }
        assert!(built * 3 < asked, "{built} searches for {asked} answers");
    }

    #[test]
    fn capacity_bounds_the_tables_kept() {
        let big = Dims {
            width: 4096,
            height: 4096,
        };
        assert_eq!(AgentTables::<u32>::capacity(big), 2);
        let small = Dims {
            width: 40,
            height: 40,
        };
        assert!(AgentTables::<u32>::capacity(small) >= 128 * 40);
    }
}

//! Where a lifelong (`restart`) robot goes next: the task stream.
//!
//! Throughput is goals reached per step, so the rule that draws the next goal decides
//! how far robots travel and where they crowd. Three rules:
//!
//! - [`TaskStream::Component`], POGEMA's default on maps without pools: a free cell of
//!   the robot's connected area, not its own cell and not another robot's goal (the
//!   simulator's behaviour before task streams existed; every other rule is opt-in).
//! - [`TaskStream::Pool`], POGEMA's rule on maps with target cells (`$` in its grid
//!   strings, `possible_targets_xy`): a pool cell other than the robot's own, uniformly
//!   (`generate_from_possible_targets` in CognitiveAISystems/pogema). pogema-benchmark's
//!   `wfi_warehouse` numbers use it.
//! - [`TaskStream::Errands`], a warehouse's errands: a robot that reached a pick cell
//!   beside a rack (a shelf) next goes to a station, one that reached a station next goes
//!   to a shelf, each drawn uniformly (never the cell it stands on). This is the
//!   alternation of RHCR's sorting-centre system (Li et al., "Lifelong Multi-Agent Path
//!   Finding in Large-Scale Warehouses", AAAI 2021; `SortingSystem::update_goal_locations`
//!   in Jiaoyang-Li/RHCR: an induct station, then an eject location, then a station
//!   again), with the station drawn at random instead of by RHCR's queue-aware cost; it
//!   is the fetch-and-deliver pattern of the League of Robot Runners' fulfilment
//!   warehouses, whose task files list errands in that spirit (its `Competition Setup`).
//!   Goals may coincide: many robots deliver to one station.

use super::{Env, SimError};
use crate::grid::{Cell, Grid};
use rand::Rng;
use serde::{Deserialize, Serialize};

/// The rule that draws a lifelong robot's next goal (module docs).
// Externally tagged: the store's snapshots are bincode, which reads no internal tags.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum TaskStream {
    /// A cell of the robot's connected area (POGEMA's default).
    #[default]
    Component,
    /// A cell of a fixed pool (POGEMA's `possible_targets_xy`), as cell indices.
    Pool { targets: Vec<u32> },
    /// Shelves and stations in turn, as sorted cell indices.
    Errands {
        shelves: Vec<u32>,
        stations: Vec<u32>,
    },
}

impl TaskStream {
    /// POGEMA's target pool: every cell free and on the map, at least one.
    pub fn pool(grid: &Grid, targets: &[Cell]) -> Result<TaskStream, SimError> {
        Ok(TaskStream::Pool {
            targets: cells(grid, targets, "target")?,
        })
    }

    /// A warehouse's errands: shelves (pick cells) and stations, each free, at least one.
    pub fn errands(
        grid: &Grid,
        shelves: &[Cell],
        stations: &[Cell],
    ) -> Result<TaskStream, SimError> {
        Ok(TaskStream::Errands {
            shelves: cells(grid, shelves, "shelf")?,
            stations: cells(grid, stations, "station")?,
        })
    }
}

fn cells(grid: &Grid, list: &[Cell], what: &'static str) -> Result<Vec<u32>, SimError> {
    if list.is_empty() {
        return Err(SimError::NoTaskCells(what));
    }
    let mut out = Vec::with_capacity(list.len());
    for &c in list {
        if !grid.contains(c) {
            return Err(SimError::Outside { what, cell: c });
        }
        if grid.blocked_at(c) {
            return Err(SimError::Blocked { what, cell: c });
        }
        out.push(grid.idx(c));
    }
    out.sort_unstable();
    out.dedup();
    Ok(out)
}

impl Env {
    /// Sets the rule for the goals drawn in `restart` mode (the default is
    /// [`TaskStream::Component`]). Cells are checked against the true map.
    pub fn set_tasks(&mut self, tasks: TaskStream) -> Result<(), SimError> {
        let ok = |v: &[u32]| v.iter().all(|&i| (i as usize) < self.grid.len());
        let fine = match &tasks {
            TaskStream::Component => true,
            TaskStream::Pool { targets } => !targets.is_empty() && ok(targets),
            TaskStream::Errands { shelves, stations } => {
                !shelves.is_empty() && !stations.is_empty() && ok(shelves) && ok(stations)
            }
        };
        if !fine {
            return Err(SimError::Inconsistent);
        }
        self.tasks = tasks;
        Ok(())
    }

    /// The task stream in use.
    pub fn tasks(&self) -> &TaskStream {
        &self.tasks
    }

    /// Agent `i`'s next goal, drawn by the task stream; `i` stands on its current goal.
    pub(super) fn next_goal(&mut self, i: usize) -> u32 {
        let here = self.pos[i];
        match &self.tasks {
            TaskStream::Component => self.draw_goal(i),
            TaskStream::Pool { targets } => draw_other(&mut self.rng, targets, here),
            TaskStream::Errands { shelves, stations } => {
                let from = if stations.binary_search(&self.goals[i]).is_ok() {
                    shelves
                } else {
                    stations
                };
                draw_other(&mut self.rng, from, here)
            }
        }
    }

    /// A new goal for agent `i` in its component: free, not its cell, not another's goal.
    fn draw_goal(&mut self, i: usize) -> u32 {
        if self.labels_stale {
            self.labels = self.grid.components();
            self.labels_stale = false;
        }
        let comp = self.labels[self.pos[i] as usize];
        let members: Vec<u32> = (0..self.grid.len() as u32)
            .filter(|&c| {
                self.labels[c as usize] == comp && c != self.pos[i] && !self.goals.contains(&c)
            })
            .collect();
        if members.is_empty() {
            return self.pos[i];
        }
        members[self.rng.random_range(0..members.len())]
    }
}

/// A uniform draw from `from` other than `here` (`here` itself when it is all there is).
fn draw_other(rng: &mut impl Rng, from: &[u32], here: u32) -> u32 {
    let k = rng.random_range(0..from.len());
    if from[k] != here || from.len() == 1 {
        from[k]
    } else {
        // Redraw among the others: skip `here` by drawing from len - 1 slots.
        let j = rng.random_range(0..from.len() - 1);
        if j >= k {
            from[j + 1]
        } else {
            from[j]
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::grid::Action;
    use crate::maps::{parse_ascii, Instance};
    use crate::sim::{OnTarget, SimConfig};

    fn corridor(tasks: impl Fn(&Grid) -> TaskStream, steps: u32) -> Env {
        let grid = parse_ascii("...\n").unwrap();
        let inst = Instance {
            grid: grid.clone(),
            starts: vec![Cell::new(0, 0)],
            goals: vec![Cell::new(0, 2)],
        };
        let cfg = SimConfig {
            on_target: OnTarget::Restart,
            max_steps: steps,
            ..SimConfig::default()
        };
        let mut env = Env::new(&inst, cfg).unwrap();
        env.set_tasks(tasks(&grid)).unwrap();
        env
    }

    /// Drives the one robot straight at its goal until the episode ends.
    fn drive(env: &mut Env) -> Vec<Cell> {
        let mut goals = vec![env.goal(0)];
        while !env.is_done() {
            let (p, g) = (env.position(0), env.goal(0));
            let a = if g.col > p.col {
                Action::Right
            } else {
                Action::Left
            };
            if !env.step(&[a]).new_goals.is_empty() {
                goals.push(env.goal(0));
            }
        }
        goals
    }

    /// Throughput by hand: a robot shuttling between the two ends of a 3-cell corridor
    /// reaches a goal every 2 steps, so 8 steps give 4 goals and a throughput of 0.5,
    /// POGEMA's `avg_throughput` (goals reached / `max_episode_steps`).
    #[test]
    fn throughput_of_a_shuttle() {
        let mut env = corridor(
            |g| TaskStream::errands(g, &[Cell::new(0, 2)], &[Cell::new(0, 0)]).unwrap(),
            8,
        );
        let goals = drive(&mut env);
        let m = env.metrics();
        assert_eq!(m.goals_reached, 4);
        assert_eq!(m.throughput, 0.5);
        assert_eq!(m.el, 8);
        let expect: Vec<Cell> = [2, 0, 2, 0, 2].iter().map(|&c| Cell::new(0, c)).collect();
        assert_eq!(goals, expect, "shelf, station, shelf, ... in turn");
    }

    #[test]
    fn errands_alternate_between_shelves_and_stations() {
        let grid = parse_ascii(".....\n.....\n.....\n").unwrap();
        let shelves: Vec<Cell> = (0..5).map(|c| Cell::new(0, c)).collect();
        let stations = vec![Cell::new(2, 0), Cell::new(2, 4)];
        let inst = Instance {
            grid: grid.clone(),
            starts: vec![Cell::new(1, 2)],
            goals: vec![Cell::new(0, 1)],
        };
        let cfg = SimConfig {
            on_target: OnTarget::Restart,
            max_steps: 200,
            seed: 3,
            ..SimConfig::default()
        };
        let mut env = Env::new(&inst, cfg.clone()).unwrap();
        env.set_tasks(TaskStream::errands(&grid, &shelves, &stations).unwrap())
            .unwrap();
        let mut seen = vec![env.goal(0)];
        while !env.is_done() {
            let (p, g) = (env.position(0), env.goal(0));
            let a = if g.row > p.row {
                Action::Down
            } else if g.row < p.row {
                Action::Up
            } else if g.col > p.col {
                Action::Right
            } else {
                Action::Left
            };
            if !env.step(&[a]).new_goals.is_empty() {
                seen.push(env.goal(0));
            }
        }
        assert!(seen.len() > 10);
        for (k, g) in seen.iter().enumerate() {
            let list = if k % 2 == 0 { &shelves } else { &stations };
            assert!(list.contains(g), "goal {k} {g}");
        }
        // The same seed draws the same stream.
        let mut again = Env::new(&inst, cfg).unwrap();
        again
            .set_tasks(TaskStream::errands(&grid, &shelves, &stations).unwrap())
            .unwrap();
        assert_eq!(again.tasks(), env.tasks());
    }

    #[test]
    fn a_pool_never_gives_the_cell_the_robot_stands_on() {
        use rand::SeedableRng;
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(1);
        for _ in 0..500 {
            assert_ne!(draw_other(&mut rng, &[4, 7, 9], 7), 7);
        }
        assert_eq!(draw_other(&mut rng, &[7], 7), 7);
        let mut env = corridor(
            |g| TaskStream::pool(g, &[Cell::new(0, 0), Cell::new(0, 2)]).unwrap(),
            6,
        );
        drive(&mut env);
        assert_eq!(env.metrics().goals_reached, 3);
    }

    #[test]
    fn bad_task_cells_are_refused() {
        let grid = parse_ascii(".@.\n").unwrap();
        let e = TaskStream::pool(&grid, &[Cell::new(0, 1)]).unwrap_err();
        assert!(e.to_string().contains("blocked"), "{e}");
        let e = TaskStream::errands(&grid, &[Cell::new(0, 0)], &[Cell::new(5, 0)]).unwrap_err();
        assert!(e.to_string().contains("station"), "{e}");
        assert!(TaskStream::pool(&grid, &[]).is_err());
    }
}

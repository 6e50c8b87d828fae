//! How the never-stuck fallback builds a group (see `mod.rs`): which agents are stalled, the
//! robots around them, the map they search on, and the search that group gets: LaCAM with
//! its targets and its PIBT, or the corridor puzzle of the longest stalled agent.
//!
//! A file of its own because it is the fallback's one stage that reads the whole fleet and
//! its knowledge; `mod.rs` keeps the group's life (tracking, following, releasing).

use super::puzzle::{Puzzle, Scene};
use super::{
    queued, Group, Phase, Rescue, CLUSTER, GAIN, MAX_EXPANSIONS, MAX_LEVEL, MAX_NODES, MAX_STALLED,
    PATH_CELLS, RADIUS, STALL_STEPS, STALL_STEPS_FINISH,
};
use crate::fleet::DStarFleet;
use crate::grid::{Cell, Dims, Grid, Passability, UNREACHABLE};
use crate::planners::lacam::{LacamLimits, Search, GONE};
use crate::planners::{FollowRule, Pibt};
use crate::sim::{CollisionSystem, FleetObs};

impl Rescue {
    /// This step's stalled agents, ascending: movable, off their goals, not waiting for a
    /// shared goal another robot holds ([`crate::planners::station`]: a queue, not a jam),
    /// with a known distance not bettered for the patience of their fleet, within
    /// [`CLUSTER`] of the longest stalled one; the longest stalled first when there are
    /// more than [`MAX_STALLED`].
    fn stalled(&self, obs: &FleetObs) -> Vec<usize> {
        let patience = if self.vanish {
            STALL_STEPS_FINISH
        } else {
            STALL_STEPS
        };
        let queued = queued(obs);
        let mut stalled: Vec<usize> = (0..obs.len())
            .filter(|&i| {
                obs.active[i]
                    && !obs.is_held(i)
                    && !queued[i]
                    && obs.positions[i] != obs.goals[i]
                    && self.idle.get(i).is_some_and(|&t| t >= patience)
                    && self.best[i] != u32::MAX
            })
            .collect();
        stalled.sort_by_key(|&i| (std::cmp::Reverse(self.idle[i]), i));
        if let Some(&lead) = stalled.first() {
            let p = obs.positions[lead];
            let near = |i: usize| {
                let q = obs.positions[i];
                p.row.abs_diff(q.row).max(p.col.abs_diff(q.col)) <= CLUSTER
            };
            stalled.retain(|&i| near(i));
        }
        stalled.truncate(MAX_STALLED);
        stalled.sort_unstable();
        stalled
    }

    /// What each member must reach in the search's goal configuration: each stalled agent
    /// gains [`GAIN`]; a robot that stays on its goal (`nothing`) is back on it at the end
    /// (it may step aside and come back); the others go where they must.
    fn targets(
        &self,
        members: &[usize],
        stalled: &[usize],
        starts: &[u32],
        goals: &[u32],
        pibt: &Pibt,
    ) -> Vec<Option<u32>> {
        members
            .iter()
            .zip(starts)
            .enumerate()
            .map(|(k, (i, &s))| {
                if stalled.binary_search(i).is_ok() {
                    Some(pibt.distance(k, s).saturating_sub(GAIN))
                } else if !self.vanish && s == goals[k] {
                    Some(0)
                } else {
                    None
                }
            })
            .collect()
    }

    /// The group of this step's stalled agents, with its search started; `None` when
    /// nobody is stalled. Right after LaCAM failed, the corridor puzzle of the longest
    /// stalled agent that has one; otherwise (or without one) LaCAM.
    pub(super) fn stalled_group(&mut self, obs: &FleetObs, fleet: &DStarFleet) -> Option<Group> {
        let dims = obs.dims?;
        let stalled = self.stalled(obs);
        if stalled.is_empty() {
            return None;
        }
        let mut occ = vec![u32::MAX; dims.len()];
        for i in (0..obs.len()).filter(|&i| obs.active[i]) {
            occ[dims.idx(obs.positions[i]) as usize] = i as u32;
        }
        let puzzle = (self.failures % 2 == 1 && !self.vanish)
            .then(|| self.puzzle_group(obs, fleet, &stalled, &occ))
            .flatten();
        let group = puzzle.unwrap_or_else(|| self.lacam_group(obs, fleet, &stalled, &occ));
        self.stats.searches += 1;
        Some(group)
    }

    /// LaCAM's group for `stalled`: the smallest (from the radius the last failures left)
    /// in which every stalled agent can get its gain at all with the others standing still.
    fn lacam_group(
        &self,
        obs: &FleetObs,
        fleet: &DStarFleet,
        stalled: &[usize],
        occ: &[u32],
    ) -> Group {
        let dims = obs.dims.expect("a fleet with agents has a map");
        let seed = self.seed ^ (self.stats.searches.wrapping_mul(0x9e37_79b9));
        let mut level = self.failures.min(MAX_LEVEL);
        let (members, grid, pibt, starts) = loop {
            let members = group_of(obs, fleet, stalled, occ, RADIUS << level);
            let grid = group_grid(dims, fleet, &members, occ);
            let starts: Vec<u32> = members
                .iter()
                .map(|&i| dims.idx(obs.positions[i]))
                .collect();
            let pibt = self.group_pibt(obs, &grid, &members, stalled, &starts, seed);
            let reachable = members.iter().enumerate().all(|(k, i)| {
                stalled.binary_search(i).is_err() || pibt.distance(k, starts[k]) != UNREACHABLE
            });
            if reachable || level >= MAX_LEVEL {
                break (members, grid, pibt, starts);
            }
            level += 1;
        };
        let goals: Vec<Cell> = members.iter().map(|&i| obs.goals[i]).collect();
        let goal_idx: Vec<u32> = goals.iter().map(|&c| dims.idx(c)).collect();
        let targets = self.targets(&members, stalled, &starts, &goal_idx, &pibt);
        let pibt_goals: Vec<u32> = (0..members.len())
            .map(|k| pibt.goal(k).unwrap_or(GONE))
            .collect();
        let limits = LacamLimits {
            max_nodes: MAX_NODES,
            max_expansions: MAX_EXPANSIONS,
        };
        let rank = nearness(&grid, &members, stalled, &starts);
        let search = Search::new(
            &grid,
            &starts,
            &pibt_goals,
            self.vanish,
            &pibt,
            limits,
            seed,
        )
        .with_targets(targets)
        .with_shortcuts()
        .with_focus(rank);
        Group {
            members,
            goals,
            footprint: vec![false; grid.len()],
            grid,
            phase: Phase::Searching {
                search: Box::new(search),
                pibt: Box::new(pibt),
            },
        }
    }

    /// LaCAM's generator for a group. Where arrived robots stay, only the stalled agents
    /// head for their goals: every other member heads back to where it stands, so that it
    /// steps aside when pushed and returns instead of wandering off to its own goal
    /// (which gave the search configurations without end: SR 0.86 -> 0.89 sequential,
    /// 0.95 -> 0.97 simultaneous, 128 agents, seeds 7000-7099).
    fn group_pibt(
        &self,
        obs: &FleetObs,
        grid: &Grid,
        members: &[usize],
        stalled: &[usize],
        starts: &[u32],
        seed: u64,
    ) -> Pibt {
        let dims = grid.dims();
        let goals: Vec<u32> = members
            .iter()
            .zip(starts)
            .map(
                |(&i, &s)| match self.vanish || stalled.binary_search(&i).is_ok() {
                    true => dims.idx(obs.goals[i]),
                    false => s,
                },
            )
            .collect();
        let rule = match self.collision {
            CollisionSystem::Priority => FollowRule::LowerIndexOnly,
            CollisionSystem::BlockBoth => FollowRule::Never,
            CollisionSystem::Soft | CollisionSystem::Simultaneous => FollowRule::Any,
        };
        Pibt::new(grid, &goals, seed)
            .with_cycles(self.collision == CollisionSystem::Soft)
            .with_rule(rule)
            .with_vanishing(self.vanish)
    }

    /// The corridor puzzle (`puzzle.rs`) of the longest stalled agent among `stalled` that
    /// has robots on its way, as a group; `None` when none has.
    fn puzzle_group(
        &self,
        obs: &FleetObs,
        fleet: &DStarFleet,
        stalled: &[usize],
        occ: &[u32],
    ) -> Option<Group> {
        let dims = obs.dims?;
        let known = known_grid(dims, fleet, stalled);
        let positions: Vec<u32> = obs.positions.iter().map(|&c| dims.idx(c)).collect();
        let goals: Vec<u32> = obs.goals.iter().map(|&c| dims.idx(c)).collect();
        let movable = |i: usize| obs.active[i] && !obs.is_held(i);
        let scene = Scene {
            dims,
            known: &known,
            occ,
            positions: &positions,
            goals: &goals,
            movable: &movable,
        };
        let mut order = stalled.to_vec();
        order.sort_by_key(|&i| (std::cmp::Reverse(self.idle[i]), i));
        let puzzle = order.iter().find_map(|&i| Puzzle::new(&scene, i, GAIN))?;
        let members = puzzle.agents.clone();
        Some(Group {
            goals: members.iter().map(|&i| obs.goals[i]).collect(),
            footprint: vec![false; dims.len()],
            grid: known,
            members,
            phase: Phase::Puzzling(Box::new(puzzle)),
        })
    }
}

/// Each member's distance on `grid` from the nearest stalled agent (0 for the stalled).
fn nearness(grid: &Grid, members: &[usize], stalled: &[usize], starts: &[u32]) -> Vec<u32> {
    let mut rank = vec![UNREACHABLE; members.len()];
    for (k, i) in members.iter().enumerate() {
        if stalled.binary_search(i).is_ok() {
            let d = crate::distance::bfs(grid, starts[k]);
            for (r, &s) in rank.iter_mut().zip(starts) {
                *r = (*r).min(d[s as usize]);
            }
        }
    }
    rank
}

/// The stalled agents, the movable robots within Chebyshev `radius` of one, and those on
/// a stalled agent's planned path: ascending.
fn group_of(
    obs: &FleetObs,
    fleet: &DStarFleet,
    stalled: &[usize],
    occ: &[u32],
    radius: u32,
) -> Vec<usize> {
    let Some(dims) = obs.dims else {
        return Vec::new();
    };
    let n = obs.len();
    let mut in_group = vec![false; n];
    let mut add = |c: Cell| {
        if let Some(&j) = occ.get(dims.idx(c) as usize) {
            let j = j as usize;
            if j < n && obs.active[j] && !obs.is_held(j) {
                in_group[j] = true;
            }
        }
    };
    let r = radius as i64;
    for &i in stalled {
        let p = obs.positions[i];
        for dr in -r..=r {
            for dc in -r..=r {
                let (row, col) = (p.row as i64 + dr, p.col as i64 + dc);
                if row >= 0 && col >= 0 && dims.contains(Cell::new(row as u32, col as u32)) {
                    add(Cell::new(row as u32, col as u32));
                }
            }
        }
        for c in fleet.path(i, PATH_CELLS) {
            add(c);
        }
    }
    for &i in stalled {
        in_group[i] = true;
    }
    (0..n).filter(|&i| in_group[i]).collect()
}

/// The map a group searches on: what the fleet knows blocked ([`known_grid`]), and every
/// robot outside the group as a fixed obstacle.
fn group_grid(dims: Dims, fleet: &DStarFleet, members: &[usize], occ: &[u32]) -> Grid {
    let mut grid = known_grid(dims, fleet, members);
    for c in 0..dims.len() as u32 {
        let o = occ[c as usize];
        if o != u32::MAX && members.binary_search(&(o as usize)).is_err() {
            grid.set_blocked(c, true);
        }
    }
    grid
}

/// What the fleet knows blocked (the knowledge of every agent in `who`, unknown cells
/// free), without robots.
fn known_grid(dims: Dims, fleet: &DStarFleet, who: &[usize]) -> Grid {
    let mut grid = Grid::new(dims.height, dims.width);
    let views: Vec<usize> = if fleet.knowledge.common() {
        who.first().copied().into_iter().collect()
    } else {
        who.to_vec()
    };
    for c in 0..dims.len() as u32 {
        if views.iter().any(|&i| fleet.knowledge.view(i).is_blocked(c)) {
            grid.set_blocked(c, true);
        }
    }
    grid
}

//! The corridor puzzle (beyond the paper): a complete search for one stalled agent and the
//! few robots standing on its way, moved one at a time, breadth first over their joint
//! placements on the floor around that way; every other robot is a fixed obstacle.
//!
//! It exists for the jam that LaCAM's greedy generator does not get out of within its
//! limits: a dead-end corridor whose goals are stacked in the wrong order (robots standing
//! on their goals at the mouth, the stalled agent's goal deeper). PIBT pushes the robots in
//! the way deeper in, and the way out needs the stalled agent to back off first so that
//! they come out, then to pass and let them return; LaCAM reaches that only through
//! constraint trees five times wider per agent, and failed it with 20,000 expansions
//! (40x40 / 30 % / 128 agents, arrived robots staying, seeds 7000-7099: every unsolved
//! episode ended so). A breadth-first search over a handful of robots finds the shortest
//! such sequence, or says there is none on that floor.
//!
//! The result is a plan of joint steps in which every robot that moves enters a cell that
//! was free at the start of the step, and no two enter one cell: no robot follows another,
//! so every executor carries it out as planned, `sequential` included.

use crate::grid::{Dims, Grid, Passability, UNREACHABLE};
use crate::planners::lacam::Status;
use std::collections::{HashMap, VecDeque};

/// The most robots one puzzle moves: the stalled agent and those on its way.
pub const MAX_AGENTS: usize = 4;
/// Cells within this many moves of the stalled agent's way make the puzzle's floor.
const REACH: u32 = 5;
/// The most placements one puzzle explores before it gives up (200,000 until 2026-12-24:
/// see the fallback's `MAX_NODES`).
const MAX_STATES: usize = 20_000;
/// Bits of a placement that hold one robot's cell (the floor has fewer cells).
const BITS: u32 = 12;
const NO_CELL: u16 = u16::MAX;

/// What a puzzle is built from: the fleet where it stands.
pub struct Scene<'a> {
    pub dims: Dims,
    /// The known map (unknown cells free), robots not in it.
    pub known: &'a Grid,
    /// Per cell, the robot standing there (`u32::MAX`: none).
    pub occ: &'a [u32],
    /// Per robot, its cell and its goal.
    pub positions: &'a [u32],
    pub goals: &'a [u32],
    /// Whether a robot may be moved (active, not held).
    pub movable: &'a dyn Fn(usize) -> bool,
}

/// One puzzle, resumable: its queue and the placements it reached persist between calls
/// to [`Puzzle::run`].
pub struct Puzzle {
    /// The robots moved, ascending fleet indices.
    pub agents: Vec<usize>,
    /// Floor cell -> map cell.
    cells: Vec<u32>,
    /// Per floor cell, its neighbours on the floor.
    adj: Vec<Vec<u16>>,
    /// The stalled agent's slot in `agents`.
    lead: usize,
    /// Per floor cell, the moves to the stalled agent's goal.
    lead_dist: Vec<u32>,
    /// The stalled agent is done within this distance of its goal.
    target: u32,
    /// Per slot, the floor cell it must be back on (a robot that stood on its goal).
    home: Vec<Option<u16>>,
    queue: VecDeque<u64>,
    parent: HashMap<u64, u64>,
}

impl Puzzle {
    /// The puzzle of stalled agent `lead`, which must get `gain` moves nearer its goal, the
    /// robots on its way that stand on their goals back on them at the end. `None` when
    /// nobody movable stands on its way (LaCAM's case) or its goal cannot be reached.
    pub fn new(scene: &Scene<'_>, lead: usize, gain: u32) -> Option<Puzzle> {
        let dist = crate::distance::bfs(scene.known, scene.goals[lead]);
        let start = scene.positions[lead];
        if dist[start as usize] == UNREACHABLE {
            return None;
        }
        let target = dist[start as usize].saturating_sub(gain);
        let way = way(scene, &dist, start, target);
        let mut agents: Vec<usize> = way
            .iter()
            .map(|&c| scene.occ[c as usize])
            .filter(|&o| o != u32::MAX && o as usize != lead)
            .map(|o| o as usize)
            .take(MAX_AGENTS - 1)
            .collect();
        if agents.is_empty() || !agents.iter().all(|&i| (scene.movable)(i)) {
            return None;
        }
        agents.push(lead);
        agents.sort_unstable();
        let cells = floor(scene, &way, &agents);
        Some(Puzzle::on_floor(scene, agents, lead, cells, &dist, target))
    }

    /// The puzzle on the floor `cells` (the way's cells first).
    fn on_floor(
        scene: &Scene<'_>,
        agents: Vec<usize>,
        lead: usize,
        cells: Vec<u32>,
        dist: &[u32],
        target: u32,
    ) -> Puzzle {
        let mut local = HashMap::with_capacity(cells.len());
        for (k, &c) in cells.iter().enumerate() {
            local.insert(c, k as u16);
        }
        let adj = cells
            .iter()
            .map(|&c| {
                let n = scene.dims.neighbors(c);
                n.into_iter()
                    .filter_map(|v| local.get(&v).copied())
                    .collect()
            })
            .collect();
        let at = |c: u32| local.get(&c).copied().unwrap_or(NO_CELL);
        let home = agents
            .iter()
            .map(|&i| {
                let on_goal = i != lead && scene.positions[i] == scene.goals[i];
                on_goal.then(|| at(scene.goals[i]))
            })
            .collect();
        let start = agents
            .iter()
            .enumerate()
            .fold(0u64, |s, (k, &i)| set(s, k, at(scene.positions[i])));
        let mut parent = HashMap::new();
        parent.insert(start, start);
        Puzzle {
            lead: agents.binary_search(&lead).expect("the lead is an agent"),
            agents,
            lead_dist: cells.iter().map(|&c| dist[c as usize]).collect(),
            cells,
            adj,
            target,
            home,
            queue: VecDeque::from([start]),
            parent,
        }
    }

    /// Goes on with the search while `in_time()` holds (asked every 64 placements).
    pub fn run(&mut self, in_time: impl Fn() -> bool) -> Status {
        let k = self.agents.len();
        let mut spent = 0usize;
        while let Some(s) = self.queue.pop_front() {
            if self.is_goal(s) {
                return Status::Solved(self.plan(s));
            }
            if self.parent.len() >= MAX_STATES {
                return Status::Failed;
            }
            spent += 1;
            if spent % 64 == 0 && !in_time() {
                self.queue.push_front(s);
                return Status::Running;
            }
            for slot in 0..k {
                let c = get(s, slot);
                for &v in &self.adj[c as usize] {
                    if (0..k).any(|j| get(s, j) == v) {
                        continue;
                    }
                    let t = set(s, slot, v);
                    if let std::collections::hash_map::Entry::Vacant(e) = self.parent.entry(t) {
                        e.insert(s);
                        self.queue.push_back(t);
                    }
                }
            }
        }
        Status::Failed
    }

    /// Placements reached so far.
    pub fn states(&self) -> usize {
        self.parent.len()
    }

    fn is_goal(&self, s: u64) -> bool {
        self.lead_dist[get(s, self.lead) as usize] <= self.target
            && self
                .home
                .iter()
                .enumerate()
                .all(|(k, h)| h.is_none_or(|h| get(s, k) == h))
    }

    /// The joint steps from the start to placement `s`, each a map cell per agent.
    fn plan(&self, s: u64) -> Vec<Vec<u32>> {
        let mut chain = vec![s];
        while let Some(&p) = self.parent.get(chain.last().expect("not empty")) {
            if p == *chain.last().expect("not empty") {
                break;
            }
            chain.push(p);
        }
        chain.reverse();
        let k = self.agents.len();
        let configs: Vec<Vec<u32>> = chain
            .iter()
            .map(|&s| (0..k).map(|j| self.cells[get(s, j) as usize]).collect())
            .collect();
        merge(&configs)
    }
}

/// The cells of a shortest way from `start` on `dist` until within `target` of the goal,
/// free cells preferred among equals.
fn way(scene: &Scene<'_>, dist: &[u32], start: u32, target: u32) -> Vec<u32> {
    let mut way = vec![start];
    let mut at = start;
    while dist[at as usize] > target {
        let d = dist[at as usize];
        let next = scene
            .dims
            .neighbors(at)
            .into_iter()
            .filter(|&v| dist[v as usize].checked_add(1) == Some(d))
            .min_by_key(|&v| scene.occ[v as usize] != u32::MAX);
        let Some(v) = next else { break };
        way.push(v);
        at = v;
    }
    way
}

/// The floor: the way's cells and the free cells within [`REACH`] moves of them, not
/// through a wall or a robot left out.
fn floor(scene: &Scene<'_>, way: &[u32], agents: &[usize]) -> Vec<u32> {
    let open = |c: u32| {
        let o = scene.occ[c as usize];
        !scene.known.is_blocked(c) && (o == u32::MAX || agents.binary_search(&(o as usize)).is_ok())
    };
    let mut depth: HashMap<u32, u32> = HashMap::new();
    let mut cells = Vec::new();
    let mut queue = VecDeque::new();
    for &c in way {
        if depth.insert(c, 0).is_none() {
            cells.push(c);
            queue.push_back(c);
        }
    }
    let cap = (1usize << BITS) - 1;
    while let Some(c) = queue.pop_front() {
        let d = depth[&c];
        if d >= REACH {
            continue;
        }
        for v in scene.dims.neighbors(c) {
            if cells.len() < cap && open(v) && !depth.contains_key(&v) {
                depth.insert(v, d + 1);
                cells.push(v);
                queue.push_back(v);
            }
        }
    }
    cells
}

/// Single moves merged into joint steps: a move joins the step unless its robot moved in
/// it already or it enters a cell left in it, so that every move of a step enters a cell
/// free at the step's start.
fn merge(configs: &[Vec<u32>]) -> Vec<Vec<u32>> {
    let Some(first) = configs.first() else {
        return Vec::new();
    };
    let mut out = vec![first.clone()];
    let mut latest = first.clone();
    let mut moved = vec![false; first.len()];
    let mut left: Vec<u32> = Vec::new();
    for next in &configs[1..] {
        let Some(m) = (0..next.len()).find(|&j| next[j] != latest[j]) else {
            continue;
        };
        if moved[m] || left.contains(&next[m]) {
            out.push(latest.clone());
            moved.iter_mut().for_each(|x| *x = false);
            left.clear();
        }
        moved[m] = true;
        left.push(latest[m]);
        latest = next.clone();
    }
    if out.last() != Some(&latest) {
        out.push(latest);
    }
    out
}

fn get(s: u64, slot: usize) -> u16 {
    ((s >> (slot as u32 * BITS)) & ((1 << BITS) - 1)) as u16
}

fn set(s: u64, slot: usize, cell: u16) -> u64 {
    let shift = slot as u32 * BITS;
    (s & !(((1u64 << BITS) - 1) << shift)) | ((cell as u64) << shift)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::maps::parse_ascii;

    /// A dead end `(0,0)..(0,4)`, entered from `(1,0)`: two robots on their goals at its
    /// mouth, the stalled agent's goal at its end; room to step aside below.
    #[test]
    fn backs_off_lets_the_goals_out_and_passes() {
        let grid = parse_ascii(".....\n.@@@@\n.....\n.....\n").unwrap();
        let d = grid.dims();
        let c = |r, col| d.idx(crate::grid::Cell::new(r, col));
        // Agent 0 waits outside at (1,0); 1 and 2 stand on their goals at (0,0) and (0,1);
        // agent 0's goal is the far end (0,4).
        let positions = vec![c(1, 0), c(0, 0), c(0, 1)];
        let goals = vec![c(0, 4), c(0, 0), c(0, 1)];
        let mut occ = vec![u32::MAX; d.len()];
        for (i, &p) in positions.iter().enumerate() {
            occ[p as usize] = i as u32;
        }
        let movable = |_: usize| true;
        let scene = Scene {
            dims: d,
            known: &grid,
            occ: &occ,
            positions: &positions,
            goals: &goals,
            movable: &movable,
        };
        let mut puzzle = Puzzle::new(&scene, 0, 10).expect("robots on the way");
        let Status::Solved(plan) = puzzle.run(|| true) else {
            panic!("solvable");
        };
        let last = plan.last().unwrap();
        assert_eq!(last, &goals, "on its goal, the others back on theirs");
        for w in plan.windows(2) {
            for j in 0..3 {
                if w[1][j] != w[0][j] {
                    assert_eq!(d.manhattan(w[0][j], w[1][j]), 1);
                    assert!(!w[0].contains(&w[1][j]), "enters a cell free at the start");
                }
            }
        }
    }

    #[test]
    fn merged_steps_never_follow() {
        let configs = vec![vec![1, 5], vec![2, 5], vec![2, 1], vec![3, 1]];
        // Robot 1 enters the cell robot 0 left in the same step: a new step.
        assert_eq!(merge(&configs), vec![vec![1, 5], vec![2, 5], vec![3, 1]]);
    }
}

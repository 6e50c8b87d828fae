//! The full-information PIBT (Okumura et al., 2022): the one PIBT of `mod.rs` with options
//! ranked by true distance tables.
//!
//! Centralised: one collision-free joint step for the whole fleet, computed from a BFS
//! table per goal on the true map. It is the quality reference of `chs bench`, the expert
//! that the learned policy imitates, and LaCAM's configuration generator. Following is part
//! of its output, cycles of agents only where the executor carries them out; swaps and
//! vertex conflicts never are.
//!
//! Beyond Okumura's PIBT, for executors that move agents one at a time (POGEMA's
//! `priority`): a move the executor refused is retried first at the next step; no cycle is
//! proposed; a fleet without an arrival for [`super::STALL_STEPS`] steps draws a new priority
//! order; and where arrived agents leave the map, agents nearer their goals go first. On
//! 40x40 at 30 % with 128 agents under `priority` this took PIBT from 0.23 to 0.99 SR
//! (seeds 0-99; 0.96 on seeds 100-399), see `docs/results.md`.

use super::escape::{break_cycles, Corridors, NONE};
use super::inheritance::{FollowRule, Options, PriorityInheritance, Rules, View};
use crate::grid::{Grid, Passability, UNREACHABLE};
use rand::seq::SliceRandom;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

/// Priorities drawn again are uniform in `0..RESHUFFLE_SPREAD`, which is on the scale of
/// the elapsed-step and distance terms so that the new order dominates for a while.
const RESHUFFLE_SPREAD: f64 = 100.0;

/// PIBT state for one fleet: distance tables to each goal and the agents' priorities.
pub struct Pibt {
    width: u32,
    goals: Vec<u32>,
    dist: Vec<Vec<u32>>,
    priority: Vec<f64>,
    rng: ChaCha8Rng,
    pibt: PriorityInheritance,
    swap: bool,
    retry: bool,
    reshuffle: bool,
    /// Arrived agents leave the map (`on_target = finish`).
    vanish: bool,
}

/// The options of one agent: its cell and the free cells around it, nearer its goal on
/// the true map first (random among equals, cells nobody stands on before occupied ones).
struct TrueDistances<'a> {
    grid: &'a Grid,
    goals: &'a [u32],
    dist: &'a [Vec<u32>],
    rng: &'a mut ChaCha8Rng,
    swap: bool,
    vanish: bool,
}

impl Options for TrueDistances<'_> {
    fn rank(&mut self, i: usize, view: View<'_>) -> (Vec<u32>, Option<usize>) {
        let here = view.pos[i];
        let dims = self.grid.dims();
        let mut cands: Vec<u32> = Vec::with_capacity(5);
        cands.push(here);
        for v in dims.neighbors(here) {
            if !self.grid.is_blocked(v) {
                cands.push(v);
            }
        }
        cands.shuffle(self.rng);
        let dist = &self.dist[i];
        let occ_now = view.occ_now;
        cands.sort_by_key(|&c| (dist[c as usize], occ_now[c as usize] != NONE && c != here));
        super::super::station::keep_out_of_held_goal(&mut cands, i, self.goals, occ_now);
        // The swap technique (Okumura, LaCAM3): when the agent in the way must come through
        // here and cannot step aside, move away instead and pull it along.
        let swap_with = if self.swap {
            Corridors {
                dims,
                blocked: |u| self.grid.is_blocked(u),
                dist: |k: usize, u: u32| self.dist[k][u as usize],
                occ_now: view.occ_now,
                next: view.next,
                goals: self.goals,
                vanish: self.vanish,
                occupied_dead_ends: false,
            }
            .swap_partner(view.pos, i, cands[0])
        } else {
            None
        };
        if swap_with.is_some() {
            cands.reverse();
        }
        (cands, swap_with)
    }
}

impl Pibt {
    /// Builds distance tables (one BFS per goal on the true map).
    pub fn new(grid: &Grid, goals: &[u32], seed: u64) -> Self {
        let mut rng = ChaCha8Rng::seed_from_u64(seed ^ 0x7ab7);
        let priority = (0..goals.len()).map(|_| rng.random::<f64>()).collect();
        let mut pibt = PriorityInheritance::new(Rules {
            cycles: true,
            follow: FollowRule::Any,
            push_when_refused: true,
            index_order: false,
        });
        pibt.begin(grid.len(), &[], std::iter::empty());
        Pibt {
            width: grid.dims().width,
            goals: goals.to_vec(),
            dist: goals
                .iter()
                .map(|&g| crate::distance::bfs(grid, g))
                .collect(),
            priority,
            rng,
            pibt,
            swap: true,
            retry: true,
            reshuffle: true,
            vanish: false,
        }
    }

    /// Tells PIBT that arrived agents leave the map (`on_target = finish`, off by
    /// default): agents nearer their goals then go first, and the swap technique is not
    /// used on an agent that reaches its goal along the corridor ahead.
    pub fn with_vanishing(mut self, vanish: bool) -> Self {
        self.vanish = vanish;
        self
    }

    /// Turns retrying refused moves on or off (on by default). An executor that moves
    /// agents one at a time (`priority`, `block_both`) refuses a move into a cell that is
    /// still occupied when the agent's turn comes; the occupant usually left during that
    /// step. With retry on, such an agent moves into the cell it was refused at the next
    /// step (planned first, before the priority order) when the cell is free then, so the
    /// push that the refused move was part of completes one step late instead of being
    /// planned again and refused again (a livelock under `priority`).
    pub fn with_retry(mut self, retry: bool) -> Self {
        self.retry = retry;
        self
    }

    /// Turns on or off drawing a new priority order after [`super::STALL_STEPS`] steps without an
    /// arrival (on by default).
    pub fn with_reshuffle(mut self, reshuffle: bool) -> Self {
        self.reshuffle = reshuffle;
        self
    }

    /// Turns the swap technique on or off (on by default).
    pub fn with_swap(mut self, swap: bool) -> Self {
        self.swap = swap;
        self
    }

    /// Restricts following to what the executor can carry out.
    pub fn with_rule(mut self, rule: FollowRule) -> Self {
        self.pibt.rules.follow = rule;
        self
    }

    /// Allows or forbids cycles of agents, each moving into the next one's cell:
    /// executors that move agents one at a time (`priority`, `block_both`) can never carry
    /// one out.
    pub fn with_cycles(mut self, allowed: bool) -> Self {
        self.pibt.rules.cycles = allowed;
        self
    }

    /// Agent `i`'s goal (`None` for an agent this PIBT does not know yet).
    pub fn goal(&self, i: usize) -> Option<u32> {
        self.goals.get(i).copied()
    }

    /// Gives agent `i` a new goal (agents beyond the current fleet are added).
    pub fn set_goal(&mut self, grid: &Grid, i: usize, goal: u32) {
        while self.goals.len() <= i {
            self.goals.push(goal);
            self.dist.push(Vec::new());
            let eps = self.rng.random::<f64>();
            self.priority.push(eps);
        }
        self.goals[i] = goal;
        self.dist[i] = crate::distance::bfs(grid, goal);
    }

    /// Recomputes every distance table after the true map changed.
    pub fn refresh_distances(&mut self, grid: &Grid) {
        for (d, &g) in self.dist.iter_mut().zip(&self.goals) {
            *d = crate::distance::bfs(grid, g);
        }
    }

    /// True distance from `cell` to agent `i`'s goal.
    pub fn distance(&self, i: usize, cell: u32) -> u32 {
        self.dist[i][cell as usize]
    }

    /// One joint step: `next[i]` for every active agent (inactive agents keep `pos[i]`).
    pub fn step(&mut self, grid: &Grid, pos: &[u32], active: &[bool]) -> Vec<u32> {
        let order = self.order(pos, active);
        self.pibt.begin(grid.len(), pos, order.iter().copied());
        if self.retry {
            self.pibt
                .retry_refused(grid.dims(), pos, &order, |_, want| !grid.is_blocked(want));
        }
        let (pibt, mut opts) = self.split(grid);
        for &i in &order {
            if pibt.next()[i] == NONE {
                pibt.plan(&mut opts, pos, i);
            }
        }
        let out = pibt.joint(pos, active);
        pibt.record(pos, &out);
        pibt.end(pos, order.iter().copied());
        out
    }

    /// The active agents in priority order, the priorities one step on: the time since
    /// the agent's goal (its fractional part while it stands on it), drawn again when the
    /// fleet stalls; nearer the goal first where arrived agents leave.
    fn order(&mut self, pos: &[u32], active: &[bool]) -> Vec<usize> {
        let mut order: Vec<usize> = (0..pos.len()).filter(|&i| active[i]).collect();
        for &i in &order {
            if pos[i] == self.goals[i] {
                self.priority[i] -= self.priority[i].floor();
            } else {
                self.priority[i] += 1.0;
            }
        }
        // Progress is an arrival (an agent left, or stands on its goal). A fleet without
        // any for STALL_STEPS steps is in a livelock that its fixed priority order keeps
        // repeating: draw a new order.
        let arrived = order.iter().any(|&i| pos[i] == self.goals[i]);
        if self.pibt.stalled(order.len(), arrived) && self.reshuffle {
            for &i in &order {
                self.priority[i] = self.rng.random::<f64>() * RESHUFFLE_SPREAD;
            }
        }
        if self.vanish {
            // Where arrived agents leave the map, the agent nearer its goal goes first: it
            // is soon out of everyone's way.
            let key = |i: usize| self.priority[i] - self.dist[i][pos[i] as usize] as f64;
            order.sort_by(|&a, &b| key(b).total_cmp(&key(a)));
        } else {
            order.sort_by(|&a, &b| self.priority[b].total_cmp(&self.priority[a]));
        }
        order
    }

    /// The recursion's state and this planner's options, borrowed apart.
    fn split<'a>(&'a mut self, grid: &'a Grid) -> (&'a mut PriorityInheritance, TrueDistances<'a>) {
        let opts = TrueDistances {
            grid,
            goals: &self.goals,
            dist: &self.dist,
            rng: &mut self.rng,
            swap: self.swap,
            vanish: self.vanish,
        };
        (&mut self.pibt, opts)
    }

    /// LaCAM's configuration generator: one joint step from `pos` for the `live` agents in
    /// priority `order`, with `constraints` (agent, cell) fixed first. `None` when the
    /// constraints cannot be met without a conflict.
    pub fn generate(
        &mut self,
        grid: &Grid,
        pos: &[u32],
        live: &[bool],
        order: &[usize],
        constraints: &[(usize, u32)],
    ) -> Option<Vec<u32>> {
        let n = pos.len();
        let alive = || (0..n).filter(|&i| live[i]);
        let cycles = self.pibt.rules.cycles;
        let (pibt, mut opts) = self.split(grid);
        pibt.begin(grid.len(), pos, alive());
        let mut ok = constraints
            .iter()
            .all(|&(i, v)| Self::constrain(pibt, grid, pos, i, v));
        if ok {
            for &i in order {
                if pibt.next()[i] == NONE && !pibt.plan(&mut opts, pos, i) {
                    ok = false;
                    break;
                }
            }
        }
        let out = pibt.joint(pos, live);
        pibt.end(pos, alive());
        if !ok || !conflict_free(&out, pos, live) {
            return None;
        }
        let mut out = out;
        if !cycles {
            break_cycles(&mut out, pos, live);
        }
        Some(out)
    }

    /// Fixes agent `i` into `v` for [`Pibt::generate`]; false when that is not a move it
    /// can make this step.
    fn constrain(
        pibt: &mut PriorityInheritance,
        grid: &Grid,
        pos: &[u32],
        i: usize,
        v: u32,
    ) -> bool {
        let adjacent = v == pos[i] || grid.dims().manhattan(v, pos[i]) == 1;
        let refused = match pibt.occupant(v) {
            Some(j) if j != i => pibt.next()[j] == pos[i] || !pibt.rules.follow.allows(i, j),
            _ => false,
        };
        if !adjacent || grid.is_blocked(v) || pibt.reserved(v) || refused {
            return false;
        }
        pibt.reserve(i, v);
        true
    }

    /// Whether any agent's goal is unreachable on the true map (diagnostics).
    pub fn has_unreachable_goal(&self, pos: &[u32], active: &[bool]) -> bool {
        (0..pos.len()).any(|i| active[i] && self.dist[i][pos[i] as usize] == UNREACHABLE)
    }

    pub fn width(&self) -> u32 {
        self.width
    }
}

/// Whether a joint move has every live agent planned, no two in one cell and no swap
/// (constrained agents may leave an unplanned one nowhere to go).
fn conflict_free(out: &[u32], pos: &[u32], live: &[bool]) -> bool {
    let n = pos.len();
    if out.iter().zip(live).any(|(&c, &l)| l && c == NONE) {
        return false;
    }
    let mut seen = std::collections::HashMap::with_capacity(n);
    for i in (0..n).filter(|&i| live[i]) {
        if seen.insert(out[i], i).is_some() {
            return false;
        }
    }
    (0..n)
        .filter(|&i| live[i])
        .all(|i| match seen.get(&pos[i]) {
            Some(&j) => j == i || out[i] != pos[j],
            None => true,
        })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::maps::Instance;
    use std::collections::HashSet;

    #[test]
    fn steps_are_collision_free_and_reach_goals() {
        for seed in 0..10 {
            let inst = Instance::random(20, 0.2, 32, seed).unwrap();
            let g = &inst.grid;
            let mut pos: Vec<u32> = inst.starts.iter().map(|c| g.idx(*c)).collect();
            let goals: Vec<u32> = inst.goals.iter().map(|c| g.idx(*c)).collect();
            let mut active = vec![true; pos.len()];
            let mut p = Pibt::new(g, &goals, seed);
            for _ in 0..256 {
                let next = p.step(g, &pos, &active);
                let live: Vec<usize> = (0..pos.len()).filter(|&i| active[i]).collect();
                let cells: HashSet<u32> = live.iter().map(|&i| next[i]).collect();
                assert_eq!(cells.len(), live.len(), "vertex conflict");
                for &a in &live {
                    assert!(g.dims().manhattan(pos[a], next[a]) <= 1);
                    for &b in &live {
                        assert!(a == b || !(next[a] == pos[b] && next[b] == pos[a]), "swap");
                    }
                }
                pos = next;
                for i in 0..pos.len() {
                    if pos[i] == goals[i] {
                        active[i] = false;
                    }
                }
                if active.iter().all(|a| !a) {
                    break;
                }
            }
            assert!(
                active.iter().all(|a| !a),
                "seed {seed}: PIBT left agents behind"
            );
        }
    }

    #[test]
    fn proposes_no_cycle_when_the_executor_forbids_them() {
        for seed in 0..6 {
            let inst = Instance::random(16, 0.1, 120, seed).unwrap();
            let g = &inst.grid;
            let mut pos: Vec<u32> = inst.starts.iter().map(|c| g.idx(*c)).collect();
            let goals: Vec<u32> = inst.goals.iter().map(|c| g.idx(*c)).collect();
            let active = vec![true; pos.len()];
            let mut p = Pibt::new(g, &goals, seed).with_cycles(false);
            for t in 0..40 {
                let mut next = p.step(g, &pos, &active);
                assert!(
                    !break_cycles(&mut next, &pos, &active),
                    "seed {seed}, step {t}: a cycle"
                );
                pos = next;
            }
        }
    }
}

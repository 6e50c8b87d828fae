//! PIBT: Priority Inheritance with Backtracking (Okumura et al., 2022).
//!
//! Full-information and centralised: one collision-free joint step for the whole fleet,
//! computed from true distance tables. It is the quality reference of `chs bench` and the
//! expert that the learned policy imitates. Following is part of its output, rotations
//! only where the executor carries them out; swaps and vertex conflicts never are.
//!
//! Beyond Okumura's PIBT, for executors that move agents one at a time (POGEMA's
//! `priority`): a move the executor refused is retried first at the next step; no
//! rotation is proposed; a fleet without an arrival for [`STALL_STEPS`] steps draws a new
//! priority order; and where arrived agents leave the map, agents nearer their goals go
//! first. On 40x40 at 30 % with 128 agents under `priority` this took PIBT from 0.23 to
//! 0.99 SR (seeds 0-99; 0.96 on seeds 100-399), see `docs/results.md`.

use super::escape::{
    break_rotations, closes_cycle, Corridors, RefusedMoves, StallClock, NONE, PHANTOM,
};
use crate::grid::{Grid, Passability, UNREACHABLE};
use rand::seq::SliceRandom;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

/// Steps without an arrival after which the priorities are drawn again.
pub const STALL_STEPS: u32 = 16;
/// Priorities drawn again are uniform in `0..RESHUFFLE_SPREAD`, which is on the scale of
/// the elapsed-step and distance terms so that the new order dominates for a while.
const RESHUFFLE_SPREAD: f64 = 100.0;

/// Which moves into a currently occupied cell the executor can carry out, so that PIBT
/// proposes only joint moves that the collision system will not refuse.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Default)]
pub enum FollowRule {
    /// Following and rotations (the `soft` collision system; a real fleet's controller).
    #[default]
    Any,
    /// Only behind a lower index (the `priority` collision system moves agents in index
    /// order, so a higher index has not moved yet when a lower one wants its cell).
    LowerIndexOnly,
    /// Never into an occupied cell (`block_both`).
    Never,
}

impl FollowRule {
    #[inline]
    fn allows(self, mover: usize, occupant: usize) -> bool {
        match self {
            FollowRule::Any => true,
            FollowRule::LowerIndexOnly => occupant < mover,
            FollowRule::Never => false,
        }
    }
}

/// PIBT state for one fleet: distance tables to each goal and the agents' priorities.
pub struct Pibt {
    width: u32,
    goals: Vec<u32>,
    dist: Vec<Vec<u32>>,
    priority: Vec<f64>,
    occ_now: Vec<u32>,
    occ_next: Vec<u32>,
    next: Vec<u32>,
    rng: ChaCha8Rng,
    rule: FollowRule,
    swap: bool,
    rotations: bool,
    phantoms: Vec<u32>,
    retry: bool,
    reshuffle: bool,
    stall: StallClock,
    /// Arrived agents leave the map (`on_target = finish`).
    vanish: bool,
    refused: RefusedMoves,
}

impl Pibt {
    /// Builds distance tables (one BFS per goal on the true map).
    pub fn new(grid: &Grid, goals: &[u32], seed: u64) -> Self {
        let mut rng = ChaCha8Rng::seed_from_u64(seed ^ 0x7ab7);
        let priority = (0..goals.len()).map(|_| rng.random::<f64>()).collect();
        Pibt {
            width: grid.dims().width,
            goals: goals.to_vec(),
            dist: goals.iter().map(|&g| grid.bfs_distances(g)).collect(),
            priority,
            occ_now: vec![NONE; grid.len()],
            occ_next: vec![NONE; grid.len()],
            next: vec![NONE; goals.len()],
            rng,
            rule: FollowRule::Any,
            swap: true,
            rotations: true,
            phantoms: Vec::new(),
            retry: true,
            reshuffle: true,
            stall: StallClock::default(),
            vanish: false,
            refused: RefusedMoves::default(),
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

    /// Turns on or off drawing a new priority order after [`STALL_STEPS`] steps without an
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
        self.rule = rule;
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
            self.next.push(NONE);
        }
        self.goals[i] = goal;
        self.dist[i] = grid.bfs_distances(goal);
    }

    /// Recomputes every distance table after the true map changed.
    pub fn refresh_distances(&mut self, grid: &Grid) {
        for (d, &g) in self.dist.iter_mut().zip(&self.goals) {
            *d = grid.bfs_distances(g);
        }
    }

    /// True distance from `cell` to agent `i`'s goal.
    pub fn distance(&self, i: usize, cell: u32) -> u32 {
        self.dist[i][cell as usize]
    }

    /// One joint step: `next[i]` for every active agent (inactive agents keep `pos[i]`).
    pub fn step(&mut self, grid: &Grid, pos: &[u32], active: &[bool]) -> Vec<u32> {
        let n = pos.len();
        let mut order: Vec<usize> = (0..n).filter(|&i| active[i]).collect();
        for &i in &order {
            if pos[i] == self.goals[i] {
                self.priority[i] -= self.priority[i].floor();
            } else {
                self.priority[i] += 1.0;
            }
            self.occ_now[pos[i] as usize] = i as u32;
            self.next[i] = NONE;
        }
        // Progress is an arrival (an agent left, or stands on its goal). A fleet without
        // any for STALL_STEPS steps is in a livelock that its fixed priority order keeps
        // repeating: draw a new order.
        let arrived = order.iter().any(|&i| pos[i] == self.goals[i]);
        if self.stall.due(order.len(), arrived) && self.reshuffle {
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
        if self.retry {
            for &i in &order {
                let Some(want) = self.refused.refused(grid.dims(), n, i, pos[i]) else {
                    continue;
                };
                if !grid.is_blocked(want)
                    && self.occ_now[want as usize] == NONE
                    && self.occ_next[want as usize] == NONE
                {
                    self.occ_next[want as usize] = i as u32;
                    self.next[i] = want;
                }
            }
        }
        for &i in &order {
            if self.next[i] == NONE {
                self.plan(grid, pos, i);
            }
        }
        let out: Vec<u32> = (0..n)
            .map(|i| if active[i] { self.next[i] } else { pos[i] })
            .collect();
        self.refused.record(pos, &out);
        for &i in &order {
            self.occ_now[pos[i] as usize] = NONE;
            self.occ_next[self.next[i] as usize] = NONE;
        }
        for c in self.phantoms.drain(..) {
            self.occ_next[c as usize] = NONE;
        }
        out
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
        for i in (0..n).filter(|&i| live[i]) {
            self.occ_now[pos[i] as usize] = i as u32;
            self.next[i] = NONE;
        }
        let mut ok = true;
        for &(i, v) in constraints {
            let j = self.occ_now[v as usize];
            let adjacent = v == pos[i] || grid.dims().manhattan(v, pos[i]) == 1;
            if !adjacent
                || grid.is_blocked(v)
                || self.occ_next[v as usize] != NONE
                || (j != NONE
                    && j as usize != i
                    && (self.next[j as usize] == pos[i] || !self.rule.allows(i, j as usize)))
            {
                ok = false;
                break;
            }
            self.occ_next[v as usize] = i as u32;
            self.next[i] = v;
        }
        if ok {
            for &i in order {
                if self.next[i] == NONE && !self.plan(grid, pos, i) {
                    ok = false;
                    break;
                }
            }
        }
        let out: Vec<u32> = (0..n)
            .map(|i| if live[i] { self.next[i] } else { pos[i] })
            .collect();
        for i in (0..n).filter(|&i| live[i]) {
            self.occ_now[pos[i] as usize] = NONE;
            if self.next[i] != NONE {
                self.occ_next[self.next[i] as usize] = NONE;
            }
        }
        for c in self.phantoms.drain(..) {
            self.occ_next[c as usize] = NONE;
        }
        if !ok || out.iter().zip(live).any(|(&c, &l)| l && c == NONE) {
            return None;
        }
        // Constrained agents may leave an unplanned agent nowhere to go: check the result.
        let mut seen = std::collections::HashMap::with_capacity(n);
        for i in (0..n).filter(|&i| live[i]) {
            if seen.insert(out[i], i).is_some() {
                return None;
            }
        }
        for i in (0..n).filter(|&i| live[i]) {
            if let Some(&j) = seen.get(&pos[i]) {
                if j != i && out[i] == pos[j] {
                    return None;
                }
            }
        }
        let mut out = out;
        if !self.rotations {
            break_rotations(&mut out, pos, live);
        }
        Some(out)
    }

    /// Allows or forbids rotations (cycles of agents each moving into the next one's cell)
    /// in [`Pibt::generate`]: executors that move agents one at a time (`priority`,
    /// `block_both`) can never carry one out.
    pub fn with_rotations(mut self, allowed: bool) -> Self {
        self.rotations = allowed;
        self
    }

    fn plan(&mut self, grid: &Grid, pos: &[u32], i: usize) -> bool {
        let here = pos[i];
        let dims = grid.dims();
        let mut cands: Vec<u32> = Vec::with_capacity(5);
        cands.push(here);
        for v in dims.neighbors(here) {
            if !grid.is_blocked(v) {
                cands.push(v);
            }
        }
        cands.shuffle(&mut self.rng);
        let dist = &self.dist[i];
        let occ_now = &self.occ_now;
        // Closer to the goal first; among equals, prefer cells nobody stands on.
        cands.sort_by_key(|&c| (dist[c as usize], occ_now[c as usize] != NONE && c != here));
        // The swap technique (Okumura, LaCAM3): when the agent in the way must come through
        // here and cannot step aside, move away instead and pull it along.
        let swap_with = if self.swap {
            self.swap_partner(grid, pos, i, cands[0])
        } else {
            None
        };
        if swap_with.is_some() {
            cands.reverse();
        }
        for (k, &c) in cands.iter().enumerate() {
            if self.occ_next[c as usize] != NONE {
                continue;
            }
            let j = self.occ_now[c as usize];
            if j != NONE && j as usize != i {
                if self.next[j as usize] == here {
                    continue; // a swap conflict
                }
                if !self.rotations && closes_cycle(&self.next, &self.occ_now, j as usize, here) {
                    continue; // a rotation the executor cannot carry out
                }
                if !self.rule.allows(i, j as usize) {
                    // The executor would refuse to let i follow j this step. If nobody needs
                    // i's cell, i waits and pushes j away now, keeping c free so that i can
                    // move in at the next step.
                    if self.occ_next[here as usize] == NONE && self.next[j as usize] == NONE {
                        self.occ_next[here as usize] = i as u32;
                        self.next[i] = here;
                        self.occ_next[c as usize] = PHANTOM;
                        self.phantoms.push(c);
                        self.plan(grid, pos, j as usize);
                        return true;
                    }
                    continue;
                }
            }
            self.occ_next[c as usize] = i as u32;
            self.next[i] = c;
            if j != NONE
                && c != here
                && self.next[j as usize] == NONE
                && !self.plan(grid, pos, j as usize)
            {
                continue;
            }
            if let Some(j) = swap_with {
                if k == 0
                    && self.next[j] == NONE
                    && self.occ_next[here as usize] == NONE
                    && self.rule.allows(j, i)
                {
                    self.occ_next[here as usize] = j as u32;
                    self.next[j] = here;
                }
            }
            return true;
        }
        self.occ_next[here as usize] = i as u32;
        self.next[i] = here;
        false
    }

    fn swap_partner(&self, grid: &Grid, pos: &[u32], i: usize, best: u32) -> Option<usize> {
        Corridors {
            dims: grid.dims(),
            blocked: |u| grid.is_blocked(u),
            dist: |k: usize, u: u32| self.dist[k][u as usize],
            occ_now: &self.occ_now,
            next: &self.next,
            goals: &self.goals,
            vanish: self.vanish,
            occupied_dead_ends: false,
        }
        .swap_partner(pos, i, best)
    }

    /// Whether any agent's goal is unreachable on the true map (diagnostics).
    pub fn has_unreachable_goal(&self, pos: &[u32], active: &[bool]) -> bool {
        (0..pos.len()).any(|i| active[i] && self.dist[i][pos[i] as usize] == UNREACHABLE)
    }

    pub fn width(&self) -> u32 {
        self.width
    }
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
    fn proposes_no_rotation_when_the_executor_forbids_them() {
        for seed in 0..6 {
            let inst = Instance::random(16, 0.1, 120, seed).unwrap();
            let g = &inst.grid;
            let mut pos: Vec<u32> = inst.starts.iter().map(|c| g.idx(*c)).collect();
            let goals: Vec<u32> = inst.goals.iter().map(|c| g.idx(*c)).collect();
            let active = vec![true; pos.len()];
            let mut p = Pibt::new(g, &goals, seed).with_rotations(false);
            for t in 0..40 {
                let mut next = p.step(g, &pos, &active);
                assert!(
                    !break_rotations(&mut next, &pos, &active),
                    "seed {seed}, step {t}: a rotation"
                );
                pos = next;
            }
        }
    }
}

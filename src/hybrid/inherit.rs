//! Priority inheritance among neighbours (beyond the paper): the joint action of a step is
//! resolved by PIBT over each agent's own ranking of its five options, instead of turning
//! every conflicting move into a wait.
//!
//! The rankings come from the caller (the hybrid's [`super::Ranking`]: by default progress
//! on the agent's plan with the network's or uniform random ties, as PIBT ranks; or the
//! agent's own choice first). Priorities are PIBT's: the time since the agent got its
//! current goal (0 while it stands on it, so that a robot parked on its goal yields to
//! those still on their way), ties broken by a fixed random draw per agent, so the order
//! is stable from step to step (two agents in a corridor do not take turns pushing each
//! other back) and an agent's priority only grows until it reaches its goal, so nobody
//! waits forever. When
//! an agent wants a cell that another occupies, that agent inherits the priority and must
//! move out of the way (or the first agent tries its next option). The result has no
//! vertex or swap conflict and never enters a cell that the mover knows blocked (the
//! learned-policy variant of this is CS-PIBT, Veerapaneni et al. 2024). Following a leader
//! that moves away is allowed.
//!
//! For executors that move agents one at a time (POGEMA's `priority`), the same escapes as
//! the engine's PIBT, each switchable: no rotation is planned (a move that would close one
//! is skipped); a move the executor refused is retried first at the next step when its
//! cell is free (`retry`); after [`crate::planners::STALL_STEPS`] steps without an arrival
//! the priorities are drawn again (`reshuffle`); and where arrived agents leave the map,
//! the priority is the time since the goal minus the distance to it (`vanish`), so the
//! agent nearer its goal decides first. An agent that does not arrive still has a priority
//! of at least its time since the goal minus the longest distance on the map, which grows
//! every step, so nobody waits forever.
//!
//! With a [`Terrain`] (each agent's map and distances), the engine's swap technique too
//! (`swap`): an agent whose way ahead is a corridor that the agent in it must come out of
//! backs off to a branch behind and pulls that agent along, instead of pushing it back in
//! every step (a livelock when, say, the goal is at the end of a dead end that another
//! agent must leave first).

use crate::grid::{Action, Cell, Dims};
use crate::planners::{Corridors, RefusedMoves, StallClock};

const NONE: u32 = u32::MAX;

/// What the swap technique reads beyond the ranked options: each agent's map and its
/// distances to its goal on that map.
pub trait Terrain {
    /// Whether `cell` is blocked on the map that `agent` plans on.
    fn blocked(&self, agent: usize, cell: u32) -> bool;
    /// The agent's distance from `cell` to its goal on its map (`u32::MAX`: unreachable).
    fn distance(&self, agent: usize, cell: u32) -> u32;
    /// Whether there is time left for a swap test (the step budget, see
    /// [`super::budget`]); asked before each one.
    fn in_time(&self) -> bool {
        true
    }
}

/// Reusable state: occupancy, reservations and how long each agent has been held back.
#[derive(Clone, Debug, Default)]
pub struct Inheritance {
    occ_now: Vec<u32>,
    occ_next: Vec<u32>,
    /// Scratch occupancy for carrying the plan out in index order.
    exec: Vec<u32>,
    next: Vec<u32>,
    held: Vec<u32>,
    age: Vec<u32>,
    goals: Vec<Cell>,
    goal_idx: Vec<u32>,
    tie: Vec<u64>,
    round: u64,
    /// Whether the executor carries out rotations (only `soft` does).
    pub rotations: bool,
    /// Whether the executor moves agents one at a time in index order (POGEMA's
    /// `priority`): then an agent can follow only a lower-index agent out of its cell,
    /// and a move into a higher-index agent's cell is refused. The plan is made as if
    /// following were free (so a robot of high priority still pushes a later robot out
    /// of its way), then carried out in index order here: a move the order refuses is
    /// answered as a wait, so every announced move is executed, and it is retried first
    /// at the next step (`retry`), when the cell has been vacated.
    pub index_order: bool,
    /// Whether the executor refuses every move into a cell occupied at the start of the
    /// step (`block_both`): then no agent is planned into one.
    pub never_follow: bool,
    /// Arrived agents leave the map (`on_target = finish`): the agent nearer its goal
    /// decides first, since it is soon out of everyone's way.
    pub vanish: bool,
    /// Retry first a move the executor refused at the previous step (see
    /// [`crate::planners::Pibt::with_retry`]).
    pub retry: bool,
    /// Draw new priorities after [`crate::planners::STALL_STEPS`] steps without an arrival.
    pub reshuffle: bool,
    /// The swap technique (as in the engine's PIBT, Okumura's LaCAM3): an agent whose way
    /// ahead is a corridor that the agent in it must come through backs off to a branch
    /// behind and lets it pass. Needs a [`Terrain`].
    pub swap: bool,
    refused: RefusedMoves,
    stall: StallClock,
    /// Agents resolved before the priority order, neither retried nor swapped: those the
    /// never-stuck fallback drives (their one option is the plan's next cell). Set by the
    /// caller before [`Inheritance::resolve`]; shorter than the fleet means `false`.
    pub urgent: Vec<bool>,

    /// Agents whose first choice was overridden, over the lifetime.
    pub interventions: u64,
}

impl Inheritance {
    /// A resolver for an executor that does (`soft`) or does not (`priority`,
    /// `block_both`, `simultaneous`) carry out rotations.
    pub fn new(rotations: bool) -> Self {
        Inheritance {
            rotations,
            retry: true,
            reshuffle: true,
            swap: true,
            ..Default::default()
        }
    }

    /// Resolves one step. `ranked[i]` lists agent `i`'s options best first (cells it may
    /// enter, its own cell included; blocked cells already removed); `dist[i]` is its
    /// estimated distance to its goal (`u32::MAX` when unknown); `terrain`, when given,
    /// enables the swap technique. Returns the actions and, per agent, whether its first
    /// choice was overridden.
    #[allow(clippy::too_many_arguments)]
    pub fn resolve(
        &mut self,
        dims: Dims,
        positions: &[Cell],
        goals: &[Cell],
        active: &[bool],
        ranked: &[Vec<Cell>],
        dist: &[u32],
        terrain: Option<&dyn Terrain>,
    ) -> (Vec<Action>, Vec<bool>) {
        let n = positions.len();
        if self.occ_now.len() != dims.len() {
            self.occ_now = vec![NONE; dims.len()];
            self.occ_next = vec![NONE; dims.len()];
        }
        self.held.resize(n, 0);
        while self.age.len() < n {
            let k = self.tie.len() as u64;
            // A fixed pseudo-random tie-break per agent (splitmix64 of its index).
            let mut z = k.wrapping_add(0x9e37_79b9_7f4a_7c15);
            z = (z ^ (z >> 30)).wrapping_mul(0xbf58_476d_1ce4_e5b9);
            z = (z ^ (z >> 27)).wrapping_mul(0x94d0_49bb_1331_11eb);
            self.tie.push(z ^ (z >> 31));
            self.age.push(0);
            self.goals.push(goals[self.goals.len()]);
        }
        self.goal_idx.clear();
        self.goal_idx.extend(goals.iter().map(|g| dims.idx(*g)));
        for i in 0..n {
            if !active[i] || self.goals[i] != goals[i] || positions[i] == goals[i] {
                // A new goal, or standing on it: PIBT's priority starts again (an agent
                // parked on its goal yields to everyone still on the way, who may push it
                // aside; it gains priority again once it is off its goal).
                self.age[i] = 0;
                self.goals[i] = goals[i];
            } else {
                self.age[i] += 1;
            }
        }
        self.next.clear();
        self.next.resize(n, NONE);
        self.round += 1;
        let pos: Vec<u32> = positions.iter().map(|c| dims.idx(*c)).collect();
        let ranked: Vec<Vec<u32>> = ranked
            .iter()
            .map(|r| r.iter().map(|c| dims.idx(*c)).collect())
            .collect();
        let mut order: Vec<usize> = (0..n).filter(|&i| active[i]).collect();
        for &i in &order {
            self.occ_now[pos[i] as usize] = i as u32;
        }
        // Progress is an arrival; a fleet without one for STALL_STEPS steps repeats a
        // livelock that its fixed order keeps alive: draw new priorities.
        let arrived = order.iter().any(|&i| positions[i] == goals[i]);
        if self.stall.due(order.len(), arrived) && self.reshuffle {
            for &i in &order {
                let mut z = self.tie[i] ^ self.round.wrapping_mul(0x9e37_79b9_7f4a_7c15);
                z = (z ^ (z >> 30)).wrapping_mul(0xbf58_476d_1ce4_e5b9);
                z = (z ^ (z >> 27)).wrapping_mul(0x94d0_49bb_1331_11eb);
                self.tie[i] = z ^ (z >> 31);
                self.age[i] = (self.tie[i] % 100) as u32;
            }
        }
        let (age, tie, vanish, urgent) = (&self.age, &self.tie, self.vanish, &self.urgent);
        let key = |i: usize| {
            let d = if vanish && dist[i] != u32::MAX {
                dist[i] as i64
            } else {
                0
            };
            (
                urgent.get(i).copied().unwrap_or(false),
                age[i] as i64 - d,
                tie[i],
            )
        };
        order.sort_by_key(|&i| std::cmp::Reverse(key(i)));
        if self.retry {
            for &i in &order {
                if self.is_urgent(i) {
                    continue;
                }
                let Some(want) = self.refused.refused(dims, n, i, pos[i]) else {
                    continue;
                };
                if self.occ_now[want as usize] == NONE
                    && self.occ_next[want as usize] == NONE
                    && ranked[i].contains(&want)
                {
                    self.occ_next[want as usize] = i as u32;
                    self.next[i] = want;
                }
            }
        }
        for &i in &order {
            if self.next[i] == NONE {
                self.plan(dims, &pos, &ranked, terrain, i);
            }
        }
        if !self.rotations {
            let live: Vec<bool> = (0..n).map(|i| active[i]).collect();
            let mut next = self.next.clone();
            for i in 0..n {
                if !live[i] {
                    next[i] = pos[i];
                }
            }
            crate::planners::break_rotations(&mut next, &pos, &live);
            for i in (0..n).filter(|&i| live[i]) {
                self.occ_next[self.next[i] as usize] = NONE;
                self.next[i] = next[i];
            }
            for i in (0..n).filter(|&i| live[i]) {
                self.occ_next[self.next[i] as usize] = i as u32;
            }
        }
        let sent: Vec<u32> = (0..n)
            .map(|i| if active[i] { self.next[i] } else { pos[i] })
            .collect();
        self.refused.record(&pos, &sent);
        if self.index_order {
            self.carry_out_in_index_order(&pos, active);
        }
        let mut actions = vec![Action::Wait; n];
        let mut overridden = vec![false; n];
        for &i in &order {
            self.occ_now[pos[i] as usize] = NONE;
            self.occ_next[self.next[i] as usize] = NONE;
            actions[i] =
                Action::between(positions[i], dims.cell(self.next[i])).unwrap_or(Action::Wait);
            let first = ranked[i].first().copied().unwrap_or(pos[i]);
            if self.next[i] != first {
                overridden[i] = true;
                self.interventions += 1;
                self.held[i] += 1;
            } else if self.next[i] != pos[i] {
                self.held[i] = 0;
            }
        }
        (actions, overridden)
    }

    fn is_urgent(&self, i: usize) -> bool {
        self.urgent.get(i).copied().unwrap_or(false)
    }

    /// Carries the plan out as an executor that moves agents one at a time in index order
    /// does: a move succeeds only into a cell empty at that moment. A refused move becomes
    /// a wait (and so does a move behind it); its reservation is dropped.
    fn carry_out_in_index_order(&mut self, pos: &[u32], active: &[bool]) {
        if self.exec.len() != self.occ_now.len() {
            self.exec = vec![NONE; self.occ_now.len()];
        }
        let live = || (0..pos.len()).filter(|&i| active[i]);
        for i in live() {
            self.exec[pos[i] as usize] = i as u32;
        }
        for i in live() {
            let (from, to) = (pos[i], self.next[i]);
            if to == from {
                continue;
            }
            if self.exec[to as usize] == NONE {
                self.exec[from as usize] = NONE;
                self.exec[to as usize] = i as u32;
            } else {
                if self.occ_next[to as usize] == i as u32 {
                    self.occ_next[to as usize] = NONE;
                }
                self.next[i] = from;
            }
        }
        for i in live() {
            self.exec[self.next[i] as usize] = NONE;
        }
    }

    fn plan(
        &mut self,
        dims: Dims,
        pos: &[u32],
        ranked: &[Vec<u32>],
        terrain: Option<&dyn Terrain>,
        i: usize,
    ) -> bool {
        let here = pos[i];
        let mut options = ranked[i].clone();
        if !options.contains(&here) {
            options.push(here);
        }
        let swap_with = match terrain {
            Some(t) if self.swap && !self.is_urgent(i) && t.in_time() => {
                let partner = Corridors {
                    dims,
                    blocked: |u| t.blocked(i, u),
                    dist: |k: usize, u: u32| t.distance(k, u),
                    occ_now: &self.occ_now,
                    next: &self.next,
                    goals: &self.goal_idx,
                    vanish: self.vanish,
                    occupied_dead_ends: true,
                }
                .swap_partner(pos, i, options[0]);
                if partner.is_some() {
                    // Back off: the farthest from the goal first (unreachable cells last),
                    // the reverse of a ranking by distance, as in the engine's PIBT.
                    options.sort_by_key(|&c| t.distance(i, c).wrapping_add(1));
                    options.reverse();
                }
                partner
            }
            _ => None,
        };
        for (k, &c) in options.iter().enumerate() {
            if self.occ_next[c as usize] != NONE {
                continue;
            }
            let j = self.occ_now[c as usize];
            if j != NONE && j as usize != i && self.next[j as usize] == here {
                continue;
            }
            if self.never_follow && j != NONE && j as usize != i {
                continue; // the executor refuses every move into an occupied cell
            }
            if !self.rotations
                && j != NONE
                && j as usize != i
                && crate::planners::closes_cycle(&self.next, &self.occ_now, j as usize, here)
            {
                continue; // a rotation the executor cannot carry out
            }
            self.occ_next[c as usize] = i as u32;
            self.next[i] = c;
            if j != NONE
                && j as usize != i
                && self.next[j as usize] == NONE
                && !self.plan(dims, pos, ranked, terrain, j as usize)
            {
                continue;
            }
            if let Some(j) = swap_with {
                // The agent in the corridor comes through into the cell this one leaves.
                if k == 0
                    && c != here
                    && self.next[j] == NONE
                    && self.occ_next[here as usize] == NONE
                    && !self.never_follow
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
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::sim::CollisionSystem;
    use std::collections::HashSet;

    #[test]
    fn the_occupant_steps_aside_instead_of_a_deadlock() {
        // A corridor with a side pocket at (0, 2): agent 0 at (1, 1) wants (1, 2), where
        // agent 1 stands wanting to stay. With inheritance agent 1 moves out of the way.
        let d = Dims {
            width: 4,
            height: 2,
        };
        let pos = [Cell::new(1, 1), Cell::new(1, 2)];
        let ranked = vec![
            vec![Cell::new(1, 2), Cell::new(1, 1)],
            vec![Cell::new(1, 2), Cell::new(0, 2), Cell::new(1, 3)],
        ];
        let mut inh = Inheritance::default();
        let goals = [Cell::new(1, 3), Cell::new(1, 2)];
        // Agent 0 has had its goal longer, so it decides first.
        let step = |inh: &mut Inheritance, goals: &[Cell]| {
            inh.resolve(d, &pos, goals, &[true, true], &ranked, &[u32::MAX; 2], None)
        };
        step(&mut inh, &[Cell::new(0, 0), goals[1]]);
        step(&mut inh, &goals);
        inh.age[0] = 5;
        let (a, over) = step(&mut inh, &goals);
        assert_eq!(a[0], Action::Right);
        assert_ne!(a[1], Action::Wait);
        assert_eq!(over, vec![false, true]);
    }

    #[test]
    fn a_refused_move_is_retried_first() {
        // Agent 0 follows agent 1 along a row; a one-at-a-time executor refuses agent 0's
        // move (agent 1 had not left yet). At the next step agent 0 ranks a move down
        // first, but the push it was part of completes: it moves into the freed cell.
        let d = Dims {
            width: 4,
            height: 2,
        };
        let goals = [Cell::new(0, 3), Cell::new(0, 3)];
        let ranked = vec![
            vec![Cell::new(0, 1), Cell::new(0, 0)],
            vec![Cell::new(0, 2), Cell::new(0, 1)],
        ];
        let far = [u32::MAX; 2];
        let run = |retry: bool| {
            let mut inh = Inheritance::new(false);
            inh.retry = retry;
            let pos = [Cell::new(0, 0), Cell::new(0, 1)];
            let (a, _) = inh.resolve(d, &pos, &goals, &[true, true], &ranked, &far, None);
            assert_eq!(a, vec![Action::Right, Action::Right]);
            // The executor refused agent 0 and moved agent 1.
            let pos = [Cell::new(0, 0), Cell::new(0, 2)];
            let ranked = vec![
                vec![Cell::new(1, 0), Cell::new(0, 1), Cell::new(0, 0)],
                vec![Cell::new(0, 3), Cell::new(0, 2)],
            ];
            inh.resolve(d, &pos, &goals, &[true, true], &ranked, &far, None)
                .0[0]
        };
        assert_eq!(run(true), Action::Right);
        assert_eq!(run(false), Action::Down);
    }

    /// Distances on a known grid, for tests.
    struct GridTerrain {
        grid: crate::grid::Grid,
        dist: Vec<Vec<u32>>,
    }

    impl Terrain for GridTerrain {
        fn blocked(&self, _agent: usize, cell: u32) -> bool {
            crate::grid::Passability::is_blocked(&self.grid, cell)
        }
        fn distance(&self, agent: usize, cell: u32) -> u32 {
            self.dist[agent][cell as usize]
        }
    }

    /// Runs agents that rank their options by distance to the goal, ties in random order
    /// (as the hybrid ranks), and leave the map on arrival; returns how many arrived
    /// within `steps`.
    fn corridor_run(swap: bool, steps: usize) -> usize {
        // A dead-end corridor off a junction at (1, 0). Agent 0 is one step from its goal
        // at the far end, where agent 1 stands, which must come out past agent 0.
        let grid = crate::maps::parse_ascii(".@@@\n....\n.@@@").unwrap();
        let d = grid.dims();
        let goals = [Cell::new(1, 3), Cell::new(0, 0)];
        let dist: Vec<Vec<u32>> = goals
            .iter()
            .map(|g| grid.bfs_distances(d.idx(*g)))
            .collect();
        let terrain = GridTerrain { grid, dist };
        let mut inh = Inheritance::new(true);
        inh.vanish = true;
        inh.reshuffle = false;
        inh.swap = swap;
        let mut pos = [Cell::new(1, 2), Cell::new(1, 3)];
        let mut active = [true, true];
        use rand::seq::SliceRandom;
        use rand::SeedableRng;
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(1);
        for _ in 0..steps {
            let ranked: Vec<Vec<Cell>> = (0..2)
                .map(|i| {
                    let here = d.idx(pos[i]);
                    let mut o: Vec<u32> = std::iter::once(here)
                        .chain(d.neighbors(here))
                        .filter(|&c| !terrain.blocked(i, c))
                        .collect();
                    o.shuffle(&mut rng);
                    o.sort_by_key(|&c| terrain.distance(i, c));
                    o.into_iter().map(|c| d.cell(c)).collect()
                })
                .collect();
            let dist: Vec<u32> = (0..2).map(|i| terrain.distance(i, d.idx(pos[i]))).collect();
            let (a, _) = inh.resolve(d, &pos, &goals, &active, &ranked, &dist, Some(&terrain));
            for i in 0..2 {
                if active[i] {
                    pos[i] = d.cell(d.step(d.idx(pos[i]), a[i]).unwrap());
                }
            }
            assert!(
                !(active[0] && active[1] && pos[0] == pos[1]),
                "vertex conflict"
            );
            for i in 0..2 {
                active[i] &= pos[i] != goals[i];
            }
        }
        active.iter().filter(|a| !**a).count()
    }

    #[test]
    fn the_swap_lets_an_agent_out_of_a_dead_end() {
        assert_eq!(corridor_run(false, 30), 0, "without the swap: a deadlock");
        assert_eq!(corridor_run(true, 30), 2, "with the swap both arrive");
    }

    /// Two agents in a row heading right, the leader (index 1) ahead of the follower
    /// (index 0): an executor that moves agents in index order would refuse the follower,
    /// so it is told to wait while the leader moves, and it moves at the next step.
    #[test]
    fn under_index_order_a_follower_behind_a_later_robot_waits_one_step() {
        let d = Dims {
            width: 4,
            height: 1,
        };
        let goals = [Cell::new(0, 2), Cell::new(0, 3)];
        let far = [u32::MAX; 2];
        let mut inh = Inheritance::new(false);
        inh.index_order = true;
        let pos = [Cell::new(0, 0), Cell::new(0, 1)];
        let ranked = vec![
            vec![Cell::new(0, 1), Cell::new(0, 0)],
            vec![Cell::new(0, 2), Cell::new(0, 1), Cell::new(0, 0)],
        ];
        let (a, _) = inh.resolve(d, &pos, &goals, &[true, true], &ranked, &far, None);
        assert_eq!(a, vec![Action::Wait, Action::Right]);
        let pos = [Cell::new(0, 0), Cell::new(0, 2)];
        let ranked = vec![
            vec![Cell::new(0, 1), Cell::new(0, 0)],
            vec![Cell::new(0, 3), Cell::new(0, 2), Cell::new(0, 1)],
        ];
        let (a, _) = inh.resolve(d, &pos, &goals, &[true, true], &ranked, &far, None);
        assert_eq!(a, vec![Action::Right, Action::Right]);
    }

    /// A robot of high priority whose way is held by a later robot that wants to stay
    /// still pushes it aside under index order (refusing to plan into a later robot's
    /// cell, the old rule, left both standing for good).
    #[test]
    fn under_index_order_a_later_robot_in_the_way_is_still_pushed_aside() {
        let d = Dims {
            width: 3,
            height: 2,
        };
        // Agent 0 at (0, 0) wants (0, 1), where agent 1 (its goal reached) stands; (1, 1)
        // is a pocket below it.
        let goals = [Cell::new(0, 2), Cell::new(0, 1)];
        let far = [u32::MAX; 2];
        let mut inh = Inheritance::new(false);
        inh.index_order = true;
        let mut pos = [Cell::new(0, 0), Cell::new(0, 1)];
        let mut moved = false;
        for _ in 0..3 {
            let ranked = vec![
                if pos[0] == Cell::new(0, 0) {
                    vec![Cell::new(0, 1), Cell::new(0, 0)]
                } else {
                    vec![Cell::new(0, 2), pos[0]]
                },
                vec![pos[1], Cell::new(1, 1), Cell::new(0, 1)],
            ];
            let (a, _) = inh.resolve(d, &pos, &goals, &[true, true], &ranked, &far, None);
            for i in 0..2 {
                pos[i] = d.cell(d.step(d.idx(pos[i]), a[i]).unwrap());
            }
            assert_ne!(pos[0], pos[1]);
            moved |= pos[0] == Cell::new(0, 1);
        }
        assert!(moved, "agent 0 never got past: {pos:?}");
    }

    /// Up to `max - 1` agents (at least 2) on distinct random cells of `d`, each ranking
    /// its own cell and its neighbours in random order.
    fn random_fleet(
        rng: &mut rand_chacha::ChaCha8Rng,
        d: Dims,
        max: usize,
    ) -> (Vec<Cell>, Vec<Vec<Cell>>) {
        use rand::seq::SliceRandom;
        use rand::Rng;
        let mut cells: Vec<u32> = (0..d.len() as u32).collect();
        cells.shuffle(rng);
        let n = rng.random_range(2..max);
        let pos: Vec<Cell> = cells[..n].iter().map(|&c| d.cell(c)).collect();
        let ranked = pos
            .iter()
            .map(|&p| {
                let i = d.idx(p);
                let mut o: Vec<Cell> = std::iter::once(i)
                    .chain(d.neighbors(i))
                    .map(|c| d.cell(c))
                    .collect();
                o.shuffle(rng);
                o
            })
            .collect();
        (pos, ranked)
    }

    /// Under index order, whatever the rankings, an executor that moves agents one at a
    /// time in index order carries out every announced move (none is refused).
    #[test]
    fn under_index_order_every_announced_move_is_carried_out() {
        use rand::{Rng, SeedableRng};
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(5);
        let d = Dims {
            width: 6,
            height: 6,
        };
        let mut inh = Inheritance::new(false);
        inh.index_order = true;
        let mut resolver = crate::sim::Resolver::new(d.len());
        let mut executed_moves = 0;
        for _ in 0..300 {
            let (pos, ranked) = random_fleet(&mut rng, d, 30);
            let n = pos.len();
            let goals: Vec<Cell> = (0..n).map(|_| d.cell(rng.random_range(0..36))).collect();
            let active = vec![true; n];
            let far = vec![u32::MAX; n];
            let (a, _) = inh.resolve(d, &pos, &goals, &active, &ranked, &far, None);
            let from: Vec<u32> = pos.iter().map(|&p| d.idx(p)).collect();
            let want: Vec<u32> = (0..n).map(|i| d.step(from[i], a[i]).unwrap()).collect();
            let agents: Vec<u32> = (0..n as u32).collect();
            let mut out = vec![0; n];
            resolver.resolve(CollisionSystem::Priority, &agents, &from, &want, &mut out);
            assert_eq!(out, want, "a move the index order refuses was announced");
            executed_moves += (0..n).filter(|&i| want[i] != from[i]).count();
        }
        assert!(executed_moves > 1000, "only {executed_moves} moves");
    }

    #[test]
    fn random_rankings_give_safe_joint_actions() {
        use rand::SeedableRng;
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(3);
        let d = Dims {
            width: 6,
            height: 6,
        };
        let mut inh = Inheritance::default();
        for _ in 0..300 {
            let (pos, ranked) = random_fleet(&mut rng, d, 24);
            let n = pos.len();
            let (a, _) = inh.resolve(
                d,
                &pos,
                &pos,
                &vec![true; n],
                &ranked,
                &vec![u32::MAX; n],
                None,
            );
            let next: Vec<u32> = (0..n)
                .map(|i| d.step(d.idx(pos[i]), a[i]).unwrap())
                .collect();
            assert_eq!(
                next.iter().collect::<HashSet<_>>().len(),
                n,
                "vertex conflict"
            );
            for i in 0..n {
                assert!(
                    ranked[i].contains(&d.cell(next[i])) || next[i] == d.idx(pos[i]),
                    "only ranked options"
                );
                for j in 0..n {
                    assert!(
                        i == j || !(next[i] == d.idx(pos[j]) && next[j] == d.idx(pos[i])),
                        "swap"
                    );
                }
            }
        }
    }
}

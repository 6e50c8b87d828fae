//! The livelock escapes that PIBT's two users (the full-information planner, the hybrid's
//! inheritance) share: breaking cycles of agents an executor cannot carry out, the test
//! behind them, the stall clock that draws
//! new priorities, the memory of refused moves, and the swap technique's corridor test.
//! Written once here so that the planner and the inheritance cannot drift apart.

use crate::grid::Dims;

/// Steps without an arrival after which PIBT draws its priorities again.
pub const STALL_STEPS: u32 = 16;

/// No agent / no cell.
pub(crate) const NONE: u32 = u32::MAX;
/// Marks a cell kept free for one step (an agent pushed its occupant away to move in later).
pub(crate) const PHANTOM: u32 = u32::MAX - 1;

/// Turns every cycle in the joint move `pos -> next` (a cycle of agents, each moving
/// into the cell that the next one leaves) into waits. That stays conflict-free: a cell of
/// the cycle was wanted only by its predecessor in the cycle. Returns whether any was found.
pub(crate) fn break_cycles(next: &mut [u32], pos: &[u32], live: &[bool]) -> bool {
    let n = pos.len();
    let at: std::collections::HashMap<u32, usize> =
        (0..n).filter(|&i| live[i]).map(|i| (pos[i], i)).collect();
    // 0 unvisited, 1 on the current walk, 2 done.
    let mut state = vec![0u8; n];
    let mut found = false;
    for s in (0..n).filter(|&i| live[i]) {
        let mut walk = Vec::new();
        let mut i = s;
        loop {
            if state[i] == 2 {
                break;
            }
            if state[i] == 1 {
                let from = walk.iter().position(|&k| k == i).expect("on the walk");
                for &k in &walk[from..] {
                    next[k] = pos[k];
                }
                found = true;
                break;
            }
            state[i] = 1;
            walk.push(i);
            match at.get(&next[i]) {
                Some(&j) if j != i && next[i] != pos[i] => i = j,
                _ => break,
            }
        }
        for k in walk {
            state[k] = 2;
        }
    }
    found
}

/// Whether an agent at `here` following agent `j` would close a cycle: the chain of
/// planned moves that starts at `j` (each agent moving into a cell whose occupant also
/// moves; `next` and `occ_now` hold `u32::MAX` for none) comes back to `here`.
pub(crate) fn closes_cycle(next: &[u32], occ_now: &[u32], j: usize, here: u32) -> bool {
    let mut k = j;
    for _ in 0..next.len() {
        let t = next[k];
        if t == NONE || t == PHANTOM {
            return false;
        }
        if t == here {
            return true;
        }
        let o = occ_now[t as usize];
        if o == NONE || o as usize == k {
            return false;
        }
        k = o as usize;
    }
    false
}

/// Counts the steps a fleet goes without an arrival, for drawing new priorities after
/// [`STALL_STEPS`] of them (PIBT here, the hybrid's inheritance too).
#[derive(Clone, Debug, Default)]
pub(crate) struct StallClock {
    stall: u32,
    last_active: usize,
}

impl StallClock {
    /// One step with `active` agents, `arrived` when one of them stands on its goal (an
    /// agent that left changes the count). True when [`STALL_STEPS`] steps have gone by
    /// without an arrival; the count then starts again.
    pub(crate) fn due(&mut self, active: usize, arrived: bool) -> bool {
        if active != self.last_active || arrived {
            self.stall = 0;
            self.last_active = active;
            return false;
        }
        self.stall += 1;
        if self.stall >= STALL_STEPS {
            self.stall = 0;
            return true;
        }
        false
    }
}

/// The previous step's positions and proposed cells, to find the moves an executor that
/// moves agents one at a time refused (PIBT here, the hybrid's inheritance too).
#[derive(Clone, Debug, Default)]
pub(crate) struct RefusedMoves {
    pos: Vec<u32>,
    next: Vec<u32>,
}

impl RefusedMoves {
    /// Remembers a step: where the `n` agents were and where each was sent.
    pub(crate) fn record(&mut self, pos: &[u32], next: &[u32]) {
        self.pos.clear();
        self.pos.extend_from_slice(pos);
        self.next.clear();
        self.next.extend_from_slice(next);
    }

    /// The adjacent cell agent `i` (now at `now`, one of `n` agents) was sent to at the
    /// previous step and did not reach; `None` when it was not sent anywhere, moved, or
    /// the fleet changed size since.
    pub(crate) fn refused(&self, dims: Dims, n: usize, i: usize, now: u32) -> Option<u32> {
        if self.pos.len() != n {
            return None;
        }
        let (was, want) = (self.pos[i], self.next[i]);
        (was == now && want != was && want != NONE && dims.manhattan(was, want) == 1)
            .then_some(want)
    }
}

/// What the swap technique reads: the map, every agent's distance to its goal, where the
/// agents stand and who has planned already. PIBT reads its true distance tables; the
/// hybrid's inheritance reads each agent's own knowledge.
pub(crate) struct Corridors<'a, B, D> {
    pub dims: Dims,
    /// Whether a cell is blocked (on the map the pair plans on).
    pub blocked: B,
    /// `dist(agent, cell)`: the agent's distance from the cell to its goal.
    pub dist: D,
    pub occ_now: &'a [u32],
    pub next: &'a [u32],
    pub goals: &'a [u32],
    /// Arrived agents leave the map.
    pub vanish: bool,
    /// A dead end with anybody in it is no passing place (its occupant can only come out
    /// through the corridor); otherwise only one whose occupant is parked on its goal is
    /// left out (Okumura's rule, which the engine's PIBT and so the training expert keep).
    pub occupied_dead_ends: bool,
}

impl<B: Fn(u32) -> bool, D: Fn(usize, u32) -> u32> Corridors<'_, B, D> {
    fn degree(&self, v: u32) -> usize {
        self.dims
            .neighbors(v)
            .into_iter()
            .filter(|&u| !(self.blocked)(u))
            .count()
    }

    /// Walks a corridor from `puller` away from `pusher` while it has no branch. Returns
    /// `Some(true)` when a branch (two or more ways on) is found, `Some(false)` at a dead
    /// end, and `None` when `keep_going(pusher, puller)` stops the walk first.
    fn corridor_walk(
        &self,
        mut pusher: u32,
        mut puller: u32,
        mut keep_going: impl FnMut(u32, u32) -> bool,
    ) -> Option<bool> {
        let mut guard = 0;
        while keep_going(pusher, puller) {
            guard += 1;
            if guard > self.dims.len() {
                return None;
            }
            let mut n = 0;
            let mut tmp = puller;
            for u in self.dims.neighbors(puller) {
                if (self.blocked)(u) || u == pusher {
                    continue;
                }
                let k = self.occ_now[u as usize];
                if k != NONE
                    && (self.goals[k as usize] == u || self.occupied_dead_ends)
                    && self.degree(u) == 1
                {
                    continue;
                }
                n += 1;
                tmp = u;
            }
            if n >= 2 {
                return Some(true);
            }
            if n == 0 {
                return Some(false);
            }
            pusher = puller;
            puller = tmp;
        }
        None
    }

    /// The swap technique's test (Okumura, LaCAM3): agent `i` wants `best`, where an agent
    /// `j` that has not planned yet stands; returns `j` when along the corridor ahead `j`
    /// cannot get out of `i`'s way (swap required) and behind `i` there is a branch where
    /// the pair can pass (swap possible).
    pub(crate) fn swap_partner(&self, pos: &[u32], i: usize, best: u32) -> Option<usize> {
        let j = self.occ_now[best as usize];
        if j == NONE || j as usize == i || self.next[j as usize] != NONE {
            return None;
        }
        let j = j as usize;
        let (di, dj) = (|u: u32| (self.dist)(i, u), |u: u32| (self.dist)(j, u));
        // Required: along the corridor ahead, j cannot get out of i's way. Where arrived
        // agents leave the map, j reaching its goal on the way ahead clears the way too.
        let goal_j = self.goals[j];
        let mut clears = false;
        let required = {
            let (mut vp, mut vq) = (pos[i], pos[j]);
            let mut last = (vp, vq);
            let r = self.corridor_walk(vp, vq, |a, b| {
                last = (a, b);
                clears |= b == goal_j;
                di(b) < di(a)
            });
            if r == Some(true) || (self.vanish && clears) {
                false
            } else {
                (vp, vq) = last;
                dj(vp) < dj(vq) && (di(vp) == 0 || di(vq) < di(vp))
            }
        };
        if !required {
            return None;
        }
        // Possible: behind i there is a branch where the pair can pass.
        let origin = pos[i];
        let possible = self.corridor_walk(pos[j], origin, |_, b| b != pos[j]) == Some(true);
        possible.then_some(j)
    }
}

//! The collision shield: the last word on every joint action the service returns.
//!
//! Real robots must not crash, whatever a planner or a network proposed. The shield turns
//! into waits every move that would enter a known obstacle or leave the map, every vertex
//! conflict (two agents into one cell, or into a cell whose occupant stays) and every swap.
//! Following into a cell that its occupant is leaving stays allowed, since the leader is
//! checked first (repeatedly, until nothing changes). Among agents that want one cell, the
//! one that has been held back longest wins (ties by a rotating index), so no agent can be
//! starved by the shield.

use crate::grid::{Action, Cell, Dims};

/// Shield state: how long each agent has been held back.
#[derive(Clone, Debug, Default)]
pub struct Shield {
    held: Vec<u32>,
    claim: Vec<u32>,
    touched: Vec<u32>,
    occ: Vec<u32>,
    /// Actions changed over the shield's lifetime.
    pub interventions: u64,
    round: u64,
}

const NONE: u32 = u32::MAX;

impl Shield {
    /// Makes `actions` safe. `blocked(i, cell)` says whether agent `i` knows `cell` blocked.
    /// Returns, per agent, whether its action was changed.
    pub fn apply(
        &mut self,
        dims: Dims,
        positions: &[Cell],
        active: &[bool],
        actions: &mut [Action],
        blocked: impl Fn(usize, u32) -> bool,
    ) -> Vec<bool> {
        let n = positions.len();
        if self.held.len() < n {
            self.held.resize(n, 0);
        }
        if self.claim.len() != dims.len() {
            self.claim = vec![NONE; dims.len()];
            self.occ = vec![NONE; dims.len()];
        }
        self.round += 1;
        let pos: Vec<u32> = positions.iter().map(|c| dims.idx(*c)).collect();
        let mut want: Vec<u32> = pos.clone();
        let mut changed = vec![false; n];
        let live: Vec<usize> = (0..n).filter(|&i| active[i]).collect();
        for &i in &live {
            self.occ[pos[i] as usize] = i as u32;
            match dims.step(pos[i], actions[i]) {
                Some(t) if !blocked(i, t) => want[i] = t,
                _ => {
                    if actions[i] != Action::Wait {
                        changed[i] = true;
                    }
                }
            }
        }
        // Until nothing changes: a wait can make a follower's move a conflict.
        while self.vertex_pass(&live, &pos, &mut want, &mut changed)
            | self.swap_pass(&live, &pos, &mut want, &mut changed)
        {}
        for &i in &live {
            self.occ[pos[i] as usize] = NONE;
            let new = Action::between(positions[i], dims.cell(want[i])).unwrap_or(Action::Wait);
            if new != actions[i] {
                changed[i] = true;
                actions[i] = new;
            }
            if changed[i] {
                self.interventions += 1;
                self.held[i] += 1;
            } else if new != Action::Wait {
                self.held[i] = 0;
            }
        }
        changed
    }

    /// Vertex conflicts: an agent that stays keeps its cell; between two movers the
    /// higher-ranked one wins (held back longest, ties by a rotating index). Whether any
    /// move became a wait.
    fn vertex_pass(
        &mut self,
        live: &[usize],
        pos: &[u32],
        want: &mut [u32],
        changed: &mut [bool],
    ) -> bool {
        let n = pos.len();
        let rank = |i: usize, held: &[u32], round: u64| -> (u32, u64) {
            (held[i], (i as u64 + round) % n.max(1) as u64)
        };
        let mut again = false;
        for &i in live {
            let t = want[i] as usize;
            let cur = self.claim[t];
            if cur == NONE {
                self.claim[t] = i as u32;
                self.touched.push(t as u32);
                continue;
            }
            let j = cur as usize;
            let i_stays = want[i] == pos[i];
            let j_stays = want[j] == pos[j];
            let i_wins = !j_stays
                && (i_stays || rank(i, &self.held, self.round) > rank(j, &self.held, self.round));
            let loser = if i_wins { j } else { i };
            want[loser] = pos[loser];
            changed[loser] = true;
            if loser == j {
                self.claim[t] = i as u32;
            }
            again = true;
        }
        for t in self.touched.drain(..) {
            self.claim[t as usize] = NONE;
        }
        again
    }

    /// Swaps: both stay. Whether any was found.
    fn swap_pass(
        &mut self,
        live: &[usize],
        pos: &[u32],
        want: &mut [u32],
        changed: &mut [bool],
    ) -> bool {
        let mut again = false;
        for &i in live {
            if want[i] == pos[i] {
                continue;
            }
            let j = self.occ[want[i] as usize];
            if j != NONE && j as usize != i && want[j as usize] == pos[i] {
                let j = j as usize;
                want[i] = pos[i];
                want[j] = pos[j];
                changed[i] = true;
                changed[j] = true;
                again = true;
            }
        }
        again
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::collections::HashSet;

    fn dims() -> Dims {
        Dims {
            width: 5,
            height: 5,
        }
    }

    fn run(pos: &[(u32, u32)], acts: &[Action], walls: &[(u32, u32)]) -> (Vec<Action>, Vec<bool>) {
        let d = dims();
        let positions: Vec<Cell> = pos.iter().map(|&(r, c)| Cell::new(r, c)).collect();
        let walls: HashSet<u32> = walls.iter().map(|&(r, c)| d.idx(Cell::new(r, c))).collect();
        let mut a = acts.to_vec();
        let mut s = Shield::default();
        let ch = s.apply(d, &positions, &vec![true; pos.len()], &mut a, |_, c| {
            walls.contains(&c)
        });
        (a, ch)
    }

    use Action::*;

    #[test]
    fn obstacles_and_the_border_become_waits() {
        let (a, ch) = run(&[(0, 0), (2, 2)], &[Up, Right], &[(2, 3)]);
        assert_eq!(a, vec![Wait, Wait]);
        assert_eq!(ch, vec![true, true]);
    }

    #[test]
    fn vertex_conflicts_keep_one_mover_and_respect_stayers() {
        let (a, _) = run(&[(1, 1), (1, 3)], &[Right, Left], &[]);
        assert_eq!(
            a.iter().filter(|x| **x == Wait).count(),
            1,
            "exactly one enters (1,2)"
        );
        let (a, _) = run(&[(1, 1), (1, 2)], &[Right, Wait], &[]);
        assert_eq!(a, vec![Wait, Wait], "nobody moves into a staying agent");
    }

    #[test]
    fn swaps_are_refused_and_following_allowed() {
        let (a, _) = run(&[(1, 1), (1, 2)], &[Right, Left], &[]);
        assert_eq!(a, vec![Wait, Wait]);
        let (a, ch) = run(&[(1, 1), (1, 2)], &[Right, Right], &[]);
        assert_eq!(a, vec![Right, Right], "following a leader that leaves");
        assert_eq!(ch, vec![false, false]);
        // The leader is blocked by a wall, so the follower must wait too.
        let (a, _) = run(&[(1, 1), (1, 2)], &[Right, Right], &[(1, 3)]);
        assert_eq!(a, vec![Wait, Wait]);
    }

    #[test]
    fn nobody_starves() {
        // Two agents want the same cell at every step; each must win within a few rounds.
        let d = dims();
        let positions = vec![Cell::new(1, 1), Cell::new(1, 3)];
        let mut s = Shield::default();
        let mut wins = [0, 0];
        for _ in 0..10 {
            let mut a = vec![Right, Left];
            s.apply(d, &positions, &[true, true], &mut a, |_, _| false);
            for i in 0..2 {
                if a[i] != Wait {
                    wins[i] += 1;
                }
            }
        }
        assert!(wins[0] >= 4 && wins[1] >= 4, "{wins:?}");
    }

    #[test]
    fn random_joint_actions_are_always_safe() {
        use rand::{Rng, SeedableRng};
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(9);
        let d = Dims {
            width: 6,
            height: 6,
        };
        let mut s = Shield::default();
        for _ in 0..500 {
            let mut cells: Vec<u32> = (0..36).collect();
            let n = rng.random_range(2..20);
            let mut pos = Vec::new();
            for _ in 0..n {
                let k = rng.random_range(0..cells.len());
                pos.push(d.cell(cells.swap_remove(k)));
            }
            let walls: HashSet<u32> = cells
                .iter()
                .copied()
                .filter(|_| rng.random_bool(0.3))
                .collect();
            let mut a: Vec<Action> = (0..n)
                .map(|_| Action::ALL[rng.random_range(0..5)])
                .collect();
            s.apply(d, &pos, &vec![true; n], &mut a, |_, c| walls.contains(&c));
            let next: Vec<u32> = (0..n)
                .map(|i| d.step(d.idx(pos[i]), a[i]).expect("in bounds"))
                .collect();
            let uniq: HashSet<u32> = next.iter().copied().collect();
            assert_eq!(uniq.len(), n, "vertex conflict");
            for i in 0..n {
                assert!(!walls.contains(&next[i]) || next[i] == d.idx(pos[i]));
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

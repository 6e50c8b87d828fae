//! How a joint move is carried out: POGEMA's three collision systems, and the
//! simultaneous execution of real robots, applied to the moves the agents asked for.
//!
//! Input: current cells and intended cells of the active agents (moves into obstacles or
//! off the map, and the moves of agents that failed to move this step, are already turned
//! into waits). Output: the cells they end up in.

use serde::{Deserialize, Serialize};

/// How conflicting moves are resolved.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Default, Serialize, Deserialize)]
#[cfg_attr(feature = "clap", derive(clap::ValueEnum))]
#[serde(rename_all = "snake_case")]
pub enum CollisionSystem {
    /// Agents move one by one in index order; a move succeeds only if the target cell is
    /// empty at that moment. Vertex conflict: lower index wins; swap: both stay; following
    /// works only behind a lower index. POGEMA's default, used by the CHS code.
    #[default]
    Priority,
    /// A target cell that is occupied (at the start of the step) or wanted by two or more
    /// agents is refused for all of them.
    BlockBoth,
    /// Following and cycles are allowed; vertex and swap conflicts revert the movers to
    /// waits, repeated until no conflict is left.
    Soft,
    /// Real robots: all move at once, and any of them may fail to move in a step. A move
    /// into a cell occupied at the start of the step carries an action dependency on its
    /// occupant (Hönig et al. 2019): it is carried out only when the occupant leaves, so a
    /// robot that fails to move holds up the train behind it instead of being driven into.
    /// Swaps and cycles of agents never execute (their dependencies form a loop). Two robots
    /// moving into one cell collide: they are counted (a planner for this system must never
    /// propose it) and both stay.
    Simultaneous,
}

const NONE: u32 = u32::MAX;

/// Scratch space reused across steps so that resolving allocates nothing.
#[derive(Clone, Debug, Default)]
pub struct Resolver {
    occ: Vec<u32>,
    claims: Vec<u32>,
    touched: Vec<u32>,
    /// `simultaneous`: per agent, 0 undecided, 1 on the current dependency walk, 2 moves,
    /// 3 stays; 4 marks a mover pulled back from a collision.
    state: Vec<u8>,
    walk: Vec<u32>,
}

impl Resolver {
    pub fn new(cells: usize) -> Self {
        Resolver {
            occ: vec![NONE; cells],
            claims: vec![0; cells],
            touched: Vec::new(),
            state: Vec::new(),
            walk: Vec::new(),
        }
    }

    /// Resolves the joint move. `pos[i]` and `want[i]` are flat cell indices for the agents
    /// listed in `agents` (the active ones); `out[i]` receives the resulting cell. Returns
    /// the collisions (pairs of agents that moved into one cell): always 0 but under
    /// `simultaneous`, where the others' rules stop the movers first.
    pub fn resolve(
        &mut self,
        system: CollisionSystem,
        agents: &[u32],
        pos: &[u32],
        want: &[u32],
        out: &mut [u32],
    ) -> u64 {
        for &a in agents {
            out[a as usize] = pos[a as usize];
        }
        match system {
            CollisionSystem::Priority => self.priority(agents, pos, want, out),
            CollisionSystem::BlockBoth => self.block_both(agents, pos, want, out),
            CollisionSystem::Soft => self.soft(agents, pos, want, out),
            CollisionSystem::Simultaneous => return self.simultaneous(agents, pos, want, out),
        }
        0
    }

    fn simultaneous(&mut self, agents: &[u32], pos: &[u32], want: &[u32], out: &mut [u32]) -> u64 {
        let n = agents.iter().map(|&a| a as usize + 1).max().unwrap_or(0);
        if self.state.len() < n {
            self.state.resize(n, 0);
        }
        for &a in agents {
            self.occ[pos[a as usize] as usize] = a;
            self.state[a as usize] = 0;
        }
        let mut collisions = 0;
        loop {
            for &a in agents {
                self.decide(a, pos, want);
            }
            // Movers that would meet in one cell collide, and stay.
            for &a in agents {
                if self.state[a as usize] == 2 {
                    let t = want[a as usize] as usize;
                    if self.claims[t] == 0 {
                        self.touched.push(t as u32);
                    }
                    self.claims[t] += 1;
                }
            }
            let mut pulled = false;
            for &a in agents {
                let t = want[a as usize] as usize;
                if self.state[a as usize] == 2 && self.claims[t] > 1 {
                    self.state[a as usize] = 4;
                    pulled = true;
                }
            }
            for &t in &self.touched {
                let k = self.claims[t as usize] as u64;
                collisions += k * k.saturating_sub(1) / 2;
                self.claims[t as usize] = 0;
            }
            self.touched.clear();
            if !pulled {
                break;
            }
            // Whoever queued behind a pulled-back mover now stays too: decide again.
            for &a in agents {
                if self.state[a as usize] != 4 {
                    self.state[a as usize] = 0;
                }
            }
        }
        for &a in agents {
            let a = a as usize;
            if self.state[a] == 2 {
                out[a] = want[a];
            }
            self.occ[pos[a] as usize] = NONE;
        }
        collisions
    }

    /// Whether agent `a` moves under `simultaneous`: it wants another cell, was not pulled
    /// back, and that cell is free at the start of the step or its occupant moves. Walks
    /// the chain of dependencies once (no recursion: a train can be as long as the fleet);
    /// a chain that comes back on itself (a swap or a cycle) stays.
    fn decide(&mut self, a: u32, pos: &[u32], want: &[u32]) {
        self.walk.clear();
        let mut k = a as usize;
        let moves = loop {
            match self.state[k] {
                2 => break true,
                3 | 4 => break false,
                1 => break false,
                _ => {}
            }
            if want[k] == pos[k] {
                self.state[k] = 3;
                break false;
            }
            self.state[k] = 1;
            self.walk.push(k as u32);
            let o = self.occ[want[k] as usize];
            if o == NONE {
                break true;
            }
            k = o as usize;
        };
        for &w in &self.walk {
            self.state[w as usize] = if moves { 2 } else { 3 };
        }
    }

    fn priority(&mut self, agents: &[u32], pos: &[u32], want: &[u32], out: &mut [u32]) {
        for &a in agents {
            self.occ[pos[a as usize] as usize] = a;
        }
        for &a in agents {
            let (p, t) = (pos[a as usize], want[a as usize]);
            if t != p && self.occ[t as usize] == NONE {
                self.occ[p as usize] = NONE;
                self.occ[t as usize] = a;
                out[a as usize] = t;
            }
        }
        for &a in agents {
            self.occ[out[a as usize] as usize] = NONE;
        }
    }

    fn block_both(&mut self, agents: &[u32], pos: &[u32], want: &[u32], out: &mut [u32]) {
        for &a in agents {
            self.occ[pos[a as usize] as usize] = a;
            let t = want[a as usize];
            if t != pos[a as usize] {
                self.claims[t as usize] += 1;
            }
        }
        for &a in agents {
            let (p, t) = (pos[a as usize], want[a as usize]);
            if t != p && self.occ[t as usize] == NONE && self.claims[t as usize] == 1 {
                out[a as usize] = t;
            }
        }
        for &a in agents {
            self.occ[pos[a as usize] as usize] = NONE;
            self.claims[want[a as usize] as usize] = 0;
        }
    }

    fn soft(&mut self, agents: &[u32], pos: &[u32], want: &[u32], out: &mut [u32]) {
        for &a in agents {
            out[a as usize] = want[a as usize];
            self.occ[pos[a as usize] as usize] = a;
        }
        loop {
            let mut changed = false;
            // Vertex conflicts: count claims on every target.
            for &a in agents {
                let t = out[a as usize];
                if self.claims[t as usize] == 0 {
                    self.touched.push(t);
                }
                self.claims[t as usize] += 1;
            }
            for &a in agents {
                let (p, t) = (pos[a as usize], out[a as usize]);
                if t != p && self.claims[t as usize] > 1 {
                    out[a as usize] = p;
                    changed = true;
                }
            }
            for t in self.touched.drain(..) {
                self.claims[t as usize] = 0;
            }
            // Swap conflicts: a goes to b's cell while b goes to a's.
            for &a in agents {
                let (p, t) = (pos[a as usize], out[a as usize]);
                if t == p {
                    continue;
                }
                let b = self.occ[t as usize];
                if b != NONE && b != a && out[b as usize] == p {
                    out[a as usize] = p;
                    out[b as usize] = pos[b as usize];
                    changed = true;
                }
            }
            if !changed {
                break;
            }
        }
        for &a in agents {
            self.occ[pos[a as usize] as usize] = NONE;
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Cells on a 1x10 corridor: index = column.
    fn run(system: CollisionSystem, pos: &[u32], want: &[u32]) -> Vec<u32> {
        let n = pos.len();
        let agents: Vec<u32> = (0..n as u32).collect();
        let mut out = vec![0; n];
        Resolver::new(10).resolve(system, &agents, pos, want, &mut out);
        out
    }

    use CollisionSystem::*;

    #[test]
    fn vertex_conflict() {
        // Agents 0 and 1 both want cell 2.
        assert_eq!(
            run(Priority, &[1, 3], &[2, 2]),
            vec![2, 3],
            "lower index wins"
        );
        assert_eq!(run(BlockBoth, &[1, 3], &[2, 2]), vec![1, 3]);
        assert_eq!(run(Soft, &[1, 3], &[2, 2]), vec![1, 3]);
    }

    #[test]
    fn swap_conflict_everyone_stays() {
        for s in [Priority, BlockBoth, Soft] {
            assert_eq!(run(s, &[1, 2], &[2, 1]), vec![1, 2], "{s:?}");
        }
    }

    #[test]
    fn following_depends_on_index_order() {
        // Agent 0 at 2 moves right to 3; agent 1 at 1 follows into 2.
        assert_eq!(
            run(Priority, &[2, 1], &[3, 2]),
            vec![3, 2],
            "behind a lower index: ok"
        );
        // Agent 1 leads, agent 0 follows: under priority agent 0 moves first and is blocked.
        assert_eq!(run(Priority, &[1, 2], &[2, 3]), vec![1, 3]);
        assert_eq!(
            run(BlockBoth, &[1, 2], &[2, 3]),
            vec![1, 3],
            "occupied cell refused"
        );
        assert_eq!(
            run(Soft, &[1, 2], &[2, 3]),
            vec![2, 3],
            "soft allows following"
        );
    }

    #[test]
    fn soft_reverts_recursively() {
        // 0 at 1 follows 1 at 2; 1 is in a vertex conflict over 3 with 2 at 4, so 1 and 2
        // revert, then 0 conflicts with the reverted 1 and reverts too.
        assert_eq!(run(Soft, &[1, 2, 4], &[2, 3, 3]), vec![1, 2, 4]);
        // Moving into a waiting agent's cell is refused.
        assert_eq!(run(Soft, &[1, 2], &[2, 2]), vec![1, 2]);
    }

    #[test]
    fn soft_allows_rotations() {
        // A 2x2 square on a 10-cell row-major 2x5 grid: cells 0,1 (top) and 5,6 (bottom).
        // Cycle 0->1->6->5->0.
        let out = run(Soft, &[0, 1, 6, 5], &[1, 6, 5, 0]);
        assert_eq!(out, vec![1, 6, 5, 0]);
        let out = run(Priority, &[0, 1, 6, 5], &[1, 6, 5, 0]);
        assert_eq!(
            out,
            vec![0, 1, 6, 5],
            "priority: every target occupied when its turn comes"
        );
    }

    fn collisions(pos: &[u32], want: &[u32]) -> (Vec<u32>, u64) {
        let agents: Vec<u32> = (0..pos.len() as u32).collect();
        let mut out = vec![0; pos.len()];
        let c = Resolver::new(10).resolve(Simultaneous, &agents, pos, want, &mut out);
        (out, c)
    }

    #[test]
    fn simultaneous_trains_move_behind_their_leader_in_any_index_order() {
        // 0 at 1 follows 1 at 2 follows 2 at 3 into the free cell 4.
        assert_eq!(collisions(&[1, 2, 3], &[2, 3, 4]), (vec![2, 3, 4], 0));
        assert_eq!(collisions(&[3, 2, 1], &[4, 3, 2]), (vec![4, 3, 2], 0));
    }

    #[test]
    fn simultaneous_a_robot_that_stays_holds_up_its_train() {
        // The leader (agent 2) waits: nobody behind it moves, and nobody collides.
        assert_eq!(collisions(&[1, 2, 3], &[2, 3, 3]), (vec![1, 2, 3], 0));
    }

    #[test]
    fn simultaneous_swaps_and_rotations_never_execute() {
        assert_eq!(collisions(&[1, 2], &[2, 1]), (vec![1, 2], 0));
        assert_eq!(
            collisions(&[0, 1, 6, 5], &[1, 6, 5, 0]),
            (vec![0, 1, 6, 5], 0)
        );
    }

    #[test]
    fn simultaneous_counts_movers_that_meet_and_holds_them_and_their_trains() {
        // 0 and 1 both move into the free cell 2; 2 at 0 follows 0.
        let (out, c) = collisions(&[1, 3, 0], &[2, 2, 1]);
        assert_eq!(c, 1);
        assert_eq!(out, vec![1, 3, 0]);
    }

    #[test]
    fn block_both_refuses_a_cell_wanted_twice_even_if_one_is_lower() {
        assert_eq!(run(BlockBoth, &[0, 4, 6], &[1, 5, 5]), vec![1, 4, 6]);
    }
}

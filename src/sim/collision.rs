//! POGEMA's three collision systems, applied to the moves the agents asked for.
//!
//! Input: current cells and intended cells of the active agents (moves into obstacles or
//! off the map are already turned into waits). Output: the cells they end up in.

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
    /// Following and rotations are allowed; vertex and swap conflicts revert the movers to
    /// waits, repeated until no conflict is left.
    Soft,
}

const NONE: u32 = u32::MAX;

/// Scratch space reused across steps so that resolving allocates nothing.
#[derive(Clone, Debug, Default)]
pub struct Resolver {
    occ: Vec<u32>,
    claims: Vec<u32>,
    touched: Vec<u32>,
}

impl Resolver {
    pub fn new(cells: usize) -> Self {
        Resolver {
            occ: vec![NONE; cells],
            claims: vec![0; cells],
            touched: Vec::new(),
        }
    }

    /// Resolves the joint move. `pos[i]` and `want[i]` are flat cell indices for the agents
    /// listed in `agents` (the active ones); `out[i]` receives the resulting cell.
    pub fn resolve(
        &mut self,
        system: CollisionSystem,
        agents: &[u32],
        pos: &[u32],
        want: &[u32],
        out: &mut [u32],
    ) {
        for &a in agents {
            out[a as usize] = pos[a as usize];
        }
        match system {
            CollisionSystem::Priority => self.priority(agents, pos, want, out),
            CollisionSystem::BlockBoth => self.block_both(agents, pos, want, out),
            CollisionSystem::Soft => self.soft(agents, pos, want, out),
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
        // Rotation 0->1->6->5->0.
        let out = run(Soft, &[0, 1, 6, 5], &[1, 6, 5, 0]);
        assert_eq!(out, vec![1, 6, 5, 0]);
        let out = run(Priority, &[0, 1, 6, 5], &[1, 6, 5, 0]);
        assert_eq!(
            out,
            vec![0, 1, 6, 5],
            "priority: every target occupied when its turn comes"
        );
    }

    #[test]
    fn block_both_refuses_a_cell_wanted_twice_even_if_one_is_lower() {
        assert_eq!(run(BlockBoth, &[0, 4, 6], &[1, 5, 5]), vec![1, 4, 6]);
    }
}

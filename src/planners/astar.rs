//! A* with a Manhattan heuristic and buffers reused across searches.

use super::cost::INF;
use crate::grid::{Dims, Passability};
use std::cmp::Reverse;
use std::collections::BinaryHeap;

/// The result of one A* search.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct AStarResult {
    /// Path length in moves.
    pub cost: u32,
    /// Cells from start to goal, both included.
    pub path: Vec<u32>,
}

/// A reusable A* searcher: its scratch arrays are sized once per map and reset lazily with
/// a generation counter, so repeated searches (one per agent per step in `astar-replan`)
/// allocate nothing.
///
/// ```
/// use chs::grid::Passability;
/// let g = chs::maps::parse_ascii("...\n.@.\n...\n").unwrap();
/// let mut a = chs::planners::AStar::default();
/// let r = a.search(&g, 0, 8).unwrap();
/// assert_eq!(r.cost, 4);
/// assert!(r.path.iter().all(|&c| !g.is_blocked(c)));
/// ```
#[derive(Debug, Default)]
pub struct AStar {
    g: Vec<u32>,
    parent: Vec<u32>,
    stamp: Vec<u32>,
    closed: Vec<u32>,
    generation: u32,
    heap: BinaryHeap<Reverse<(u32, u32, u32)>>,
    /// Nodes expanded over the searcher's lifetime.
    pub expansions: u64,
}

impl AStar {
    fn prepare(&mut self, n: usize) {
        if self.g.len() != n {
            self.g = vec![INF; n];
            self.parent = vec![u32::MAX; n];
            self.stamp = vec![0; n];
            self.closed = vec![0; n];
            self.generation = 0;
        }
        self.generation = self.generation.wrapping_add(1);
        if self.generation == 0 {
            self.stamp.iter_mut().for_each(|s| *s = 0);
            self.closed.iter_mut().for_each(|s| *s = 0);
            self.generation = 1;
        }
        self.heap.clear();
    }

    #[inline]
    fn g_of(&self, v: u32) -> u32 {
        if self.stamp[v as usize] == self.generation {
            self.g[v as usize]
        } else {
            INF
        }
    }

    /// Shortest path from `start` to `goal`, or `None` when the goal cannot be reached.
    /// A blocked start or goal has no path.
    pub fn search<P: Passability + ?Sized>(
        &mut self,
        map: &P,
        start: u32,
        goal: u32,
    ) -> Option<AStarResult> {
        let cost = self.cost_only(map, start, goal)?;
        let mut path = vec![goal];
        let mut v = goal;
        while v != start {
            v = self.parent[v as usize];
            path.push(v);
        }
        path.reverse();
        Some(AStarResult { cost, path })
    }

    /// Like [`AStar::search`] but returns only the length, and the first move via
    /// [`AStar::first_step`] afterwards.
    pub fn cost_only<P: Passability + ?Sized>(
        &mut self,
        map: &P,
        start: u32,
        goal: u32,
    ) -> Option<u32> {
        let dims = Dims {
            width: map.width(),
            height: map.height(),
        };
        self.prepare(dims.len());
        if map.is_blocked(start) || map.is_blocked(goal) {
            return None;
        }
        let gen = self.generation;
        self.stamp[start as usize] = gen;
        self.g[start as usize] = 0;
        self.parent[start as usize] = start;
        // Ties on f are broken towards larger g (deeper nodes), which expands fewer nodes.
        self.heap
            .push(Reverse((dims.manhattan(start, goal), INF, start)));
        while let Some(Reverse((_, neg_g, u))) = self.heap.pop() {
            let gu = INF - neg_g;
            if self.closed[u as usize] == gen || gu != self.g_of(u) {
                continue;
            }
            self.closed[u as usize] = gen;
            self.expansions += 1;
            if u == goal {
                return Some(gu);
            }
            for v in dims.neighbors(u) {
                if map.is_blocked(v) || self.closed[v as usize] == gen {
                    continue;
                }
                let gv = gu + 1;
                if gv < self.g_of(v) {
                    self.stamp[v as usize] = gen;
                    self.g[v as usize] = gv;
                    self.parent[v as usize] = u;
                    self.heap
                        .push(Reverse((gv + dims.manhattan(v, goal), INF - gv, v)));
                }
            }
        }
        None
    }

    /// After a successful search from `start` to `goal`, the cell after `start` on the path
    /// (`start` itself when start == goal).
    pub fn first_step(&self, start: u32, goal: u32) -> u32 {
        let mut v = goal;
        while self.parent[v as usize] != start && v != start {
            v = self.parent[v as usize];
        }
        v
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::distance::bfs as bfs_distances;
    use crate::grid::Passability;
    use crate::grid::{Grid, UNREACHABLE};
    use crate::maps::random_grid;

    #[test]
    fn matches_bfs_on_random_maps() {
        let mut a = AStar::default();
        for seed in 0..30 {
            let g: Grid = random_grid(16, 16, 0.3, seed).unwrap();
            let goal = (seed as u32 * 37) % 256;
            let d = bfs_distances(&g, goal);
            for start in (0..256).step_by(7) {
                let r = a.cost_only(&g, start, goal);
                let want = (d[start as usize] != UNREACHABLE && !g.is_blocked(start))
                    .then_some(d[start as usize]);
                assert_eq!(r, want, "seed {seed} start {start}");
                if let Some(c) = r {
                    let s = a.first_step(start, goal);
                    if c > 0 {
                        assert_eq!(d[s as usize] + 1, c);
                    }
                }
            }
        }
    }
}

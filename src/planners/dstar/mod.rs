//! Incremental D* Lite (Koenig and Likhachev 2002, the optimized version with `k_m`).
//!
//! One instance per agent. It searches backwards from the goal on the agent's knowledge
//! (unknown cells read as free), then after each move and each batch of changed cells it
//! repairs only what the change invalidated instead of searching again.
//!
//! Per-agent memory is sized to what the search touches: node state lives in 8x8 tiles
//! allocated on first touch, so an agent whose search stays in a corridor of a 512x512 map
//! pays for the corridor, not the map (a 16 KiB tile table plus 1 KiB per touched tile).

use super::cost::INF;
use crate::grid::{Dims, FastDiv, Neighbors, Passability};
use std::cmp::Reverse;
use std::collections::BinaryHeap;

const NOT_OPEN: u32 = u32::MAX;
const TILE_BITS: u32 = 3;
const TILE: usize = 1 << (2 * TILE_BITS);
const NO_TILE: u32 = u32::MAX;

#[derive(Clone, Copy, Debug)]
struct Node {
    g: u32,
    rhs: u32,
    /// First key component while the node is in the open list, `NOT_OPEN` otherwise.
    k1: u32,
    k2: u32,
}

const FRESH: Node = Node {
    g: INF,
    rhs: INF,
    k1: NOT_OPEN,
    k2: 0,
};

/// Node state in lazily allocated 8x8 tiles.
#[derive(Clone, Debug)]
struct TileStore {
    /// Division by the width (a node's row and column at every access).
    div: FastDiv,
    width: u32,
    height: u32,
    tiles_w: u32,
    table: Vec<u32>,
    pool: Vec<[Node; TILE]>,
}

impl TileStore {
    fn new(dims: Dims) -> Self {
        let tiles_w = dims.width.div_ceil(1 << TILE_BITS);
        let tiles_h = dims.height.div_ceil(1 << TILE_BITS);
        TileStore {
            div: FastDiv::new(dims.width.max(1)),
            width: dims.width,
            height: dims.height,
            tiles_w,
            table: vec![NO_TILE; (tiles_w * tiles_h) as usize],
            pool: Vec::new(),
        }
    }

    /// Forgets every node and hands the tiles' memory back (a new goal's search touches
    /// other tiles; a fleet of planners that kept every tile they ever touched would
    /// grow towards one whole map per agent).
    fn clear(&mut self) {
        self.table.iter_mut().for_each(|t| *t = NO_TILE);
        self.pool = Vec::new();
    }

    #[inline]
    fn slot(&self, idx: u32) -> (usize, usize) {
        let (r, c) = self.div.div_rem(idx);
        let tile = (r >> TILE_BITS) * self.tiles_w + (c >> TILE_BITS);
        let mask = (1 << TILE_BITS) - 1;
        let off = ((r & mask) << TILE_BITS) | (c & mask);
        (tile as usize, off as usize)
    }

    #[inline]
    fn get(&self, idx: u32) -> Node {
        let (t, o) = self.slot(idx);
        match self.table[t] {
            NO_TILE => FRESH,
            p => self.pool[p as usize][o],
        }
    }

    #[inline]
    fn get_mut(&mut self, idx: u32) -> &mut Node {
        let (t, o) = self.slot(idx);
        if self.table[t] == NO_TILE {
            self.table[t] = self.pool.len() as u32;
            self.pool.push([FRESH; TILE]);
        }
        &mut self.pool[self.table[t] as usize][o]
    }

    /// Whether no node within two moves of `idx` was ever written: every node there is
    /// [`FRESH`], so a change at `idx` cannot alter any of them (see
    /// [`DStarLite::notify_changed`]). The cells within two moves lie in the 5 x 5 square
    /// round `idx`, which spans at most 2 x 2 tiles.
    #[inline]
    fn untouched_near(&self, idx: u32) -> bool {
        let (r, c) = self.div.div_rem(idx);
        let tile_rows =
            (r.saturating_sub(2) >> TILE_BITS)..=((r + 2).min(self.height - 1) >> TILE_BITS);
        let (c0, c1) = (
            c.saturating_sub(2) >> TILE_BITS,
            (c + 2).min(self.width - 1) >> TILE_BITS,
        );
        for tr in tile_rows {
            for tc in c0..=c1 {
                if self.table[(tr * self.tiles_w + tc) as usize] != NO_TILE {
                    return false;
                }
            }
        }
        true
    }

    fn bytes(&self) -> usize {
        self.table.capacity() * 4 + self.pool.capacity() * std::mem::size_of::<[Node; TILE]>()
    }
}

#[inline]
fn add(a: u32, b: u32) -> u32 {
    (a + b).min(INF)
}

/// Incremental D* Lite for one agent.
///
/// ```
/// use chs::grid::{Cell, Passability};
/// use chs::planners::DStarLite;
/// let mut map = chs::maps::parse_ascii("....\n....\n....\n").unwrap();
/// let d = map.dims();
/// let mut p = DStarLite::new(d, d.idx(Cell::new(0, 0)), d.idx(Cell::new(0, 3)));
/// assert_eq!(p.compute(&map), Some(3));
/// // A wall appears on the path: only the affected part is repaired.
/// let wall = d.idx(Cell::new(0, 2));
/// map.set_blocked(wall, true);
/// p.notify_changed(&map, &[wall]);
/// assert_eq!(p.compute(&map), Some(5));
/// ```
#[derive(Clone, Debug)]
pub struct DStarLite {
    dims: Dims,
    /// Division by the width: every expansion turns several indices into rows and
    /// columns, and this keeps the divide instruction out of them.
    div: FastDiv,
    start: u32,
    last: u32,
    goal: u32,
    km: u32,
    store: TileStore,
    heap: BinaryHeap<Reverse<(u32, u32, u32)>>,
    open: usize,
    expansions: u64,
    initialized: bool,
    /// The last [`DStarLite::compute_until`] ran out of time before the search finished:
    /// the costs are partial until a later call completes it.
    unfinished: bool,
}

impl DStarLite {
    /// A planner for an agent at `start` heading to `goal`. Nothing is searched until
    /// [`DStarLite::compute`].
    pub fn new(dims: Dims, start: u32, goal: u32) -> Self {
        DStarLite {
            dims,
            div: FastDiv::new(dims.width.max(1)),
            start,
            last: start,
            goal,
            km: 0,
            store: TileStore::new(dims),
            heap: BinaryHeap::new(),
            open: 0,
            expansions: 0,
            initialized: false,
            unfinished: false,
        }
    }

    pub fn goal(&self) -> u32 {
        self.goal
    }
    pub fn start(&self) -> u32 {
        self.start
    }
    /// Whether a search has run to its end for the current goal (its costs mean something).
    pub fn initialized(&self) -> bool {
        self.initialized && !self.unfinished
    }

    /// Nodes expanded (made consistent) over this planner's lifetime.
    pub fn expansions(&self) -> u64 {
        self.expansions
    }

    /// Bytes held by this planner's search state.
    pub fn memory_bytes(&self) -> usize {
        self.store.bytes() + self.heap.capacity() * 12
    }

    /// A new goal: the search tree is rooted at the goal, so it starts over.
    pub fn set_goal(&mut self, goal: u32) {
        self.goal = goal;
        self.initialized = false;
    }

    /// The agent moved: `k_m` grows by the heuristic distance travelled, keeping the
    /// queued keys valid lower bounds without reordering the queue.
    pub fn move_to(&mut self, start: u32) {
        if start != self.start {
            self.km += self.manhattan(self.last, start);
            self.last = start;
            self.start = start;
        }
    }

    /// Cells whose passability changed in `map` since the previous call. Only these cells
    /// and their neighbours are touched; the repair happens in the next [`DStarLite::compute`].
    ///
    /// A change far from everything this search has touched is skipped: the cell and its
    /// neighbours would get `rhs` from nodes within two moves of the change, and when all
    /// of those are untouched (infinite, not queued) nothing changes. In a fleet sharing
    /// one map every agent hears of every agent's discoveries, most of them far from its
    /// own search; refreshing each one read 25 nodes and was most of the step after the
    /// first on a map being discovered.
    pub fn notify_changed<P: Passability + ?Sized>(&mut self, map: &P, cells: &[u32]) {
        if !self.initialized {
            return;
        }
        for &x in cells {
            if self.store.untouched_near(x) {
                continue;
            }
            self.refresh(map, x);
            for s in self.neighbors(x) {
                self.refresh(map, s);
            }
        }
    }

    /// Brings the search up to date and returns the cost from the agent to its goal, or
    /// `None` when the goal is unreachable on `map`.
    pub fn compute<P: Passability + ?Sized>(&mut self, map: &P) -> Option<u32> {
        self.compute_until(map, None)
            .expect("a search without a deadline finishes")
    }

    /// [`DStarLite::compute`] that stops at `deadline` (checked every few dozen
    /// expansions): `None` when it did, and a later call goes on where this one stopped
    /// (the search's queue stays consistent, so changes and moves in between are fine).
    pub fn compute_until<P: Passability + ?Sized>(
        &mut self,
        map: &P,
        deadline: Option<std::time::Instant>,
    ) -> Option<Option<u32>> {
        if !self.initialized {
            self.initialize();
        }
        self.unfinished = !self.compute_shortest_path(map, deadline);
        if self.unfinished {
            return None;
        }
        let n = self.store.get(self.start);
        let cost = n.rhs.min(n.g);
        Some((cost < INF && !map.is_blocked(self.start)).then_some(cost))
    }

    /// The current estimate of the cost from `cell` to the goal (`INF` when unknown or
    /// unreachable). Exact for the cells next to the agent after [`DStarLite::compute`]
    /// when they lie on a shortest path; an upper bound of the truth elsewhere it searched.
    pub fn cost_to_goal(&self, cell: u32) -> u32 {
        if cell == self.goal {
            return 0;
        }
        let n = self.store.get(cell);
        n.g.min(n.rhs)
    }

    /// The next cell on a shortest path from the agent (the agent's own cell at the goal),
    /// after [`DStarLite::compute`]. `None` when there is no path.
    pub fn next_step<P: Passability + ?Sized>(&self, map: &P) -> Option<u32> {
        self.successor(map, self.start)
    }

    /// The whole current path from the agent, at most `max_len` cells after the start.
    pub fn path<P: Passability + ?Sized>(&self, map: &P, max_len: usize) -> Vec<u32> {
        let mut path = vec![self.start];
        let mut u = self.start;
        while u != self.goal && path.len() <= max_len {
            match self.successor(map, u) {
                Some(v) if v != u => {
                    path.push(v);
                    u = v;
                }
                _ => break,
            }
        }
        path
    }

    fn successor<P: Passability + ?Sized>(&self, map: &P, u: u32) -> Option<u32> {
        if u == self.goal {
            return Some(u);
        }
        if map.is_blocked(u) {
            return None;
        }
        let mut best = (INF, u);
        for v in self.neighbors(u) {
            if map.is_blocked(v) {
                continue;
            }
            let c = add(1, self.store.get(v).g);
            if c < best.0 {
                best = (c, v);
            }
        }
        (best.0 < INF).then_some(best.1)
    }

    fn initialize(&mut self) {
        self.store.clear();
        self.heap = BinaryHeap::new();
        self.open = 0;
        self.km = 0;
        self.last = self.start;
        self.initialized = true;
        self.store.get_mut(self.goal).rhs = 0;
        self.update_vertex(self.goal);
    }

    /// [`Dims::neighbors`] without dividing.
    #[inline]
    fn neighbors(&self, u: u32) -> Neighbors {
        let (r, c) = self.div.div_rem(u);
        self.dims.neighbors_at(u, r, c)
    }

    /// [`Dims::manhattan`] without dividing.
    #[inline]
    fn manhattan(&self, a: u32, b: u32) -> u32 {
        let ((ar, ac), (br, bc)) = (self.div.div_rem(a), self.div.div_rem(b));
        ar.abs_diff(br) + ac.abs_diff(bc)
    }

    #[inline]
    fn key(&self, s: u32, n: Node) -> (u32, u32) {
        let m = n.g.min(n.rhs);
        (add(add(m, self.manhattan(self.start, s)), self.km), m)
    }

    #[inline]
    fn cost<P: Passability + ?Sized>(map: &P, u: u32, v: u32) -> u32 {
        if map.is_blocked(u) || map.is_blocked(v) {
            INF
        } else {
            1
        }
    }

    /// rhs(s) = min over successors s' of c(s, s') + g(s'), then UpdateVertex(s).
    fn refresh<P: Passability + ?Sized>(&mut self, map: &P, s: u32) {
        if s == self.goal {
            return;
        }
        let mut rhs = INF;
        if !map.is_blocked(s) {
            for v in self.neighbors(s) {
                if !map.is_blocked(v) {
                    rhs = rhs.min(add(1, self.store.get(v).g));
                }
            }
        }
        let cur = self.store.get(s);
        if cur.rhs != rhs || (cur.g != cur.rhs) != (cur.k1 != NOT_OPEN) {
            self.store.get_mut(s).rhs = rhs;
            self.update_vertex(s);
        }
    }

    fn update_vertex(&mut self, u: u32) {
        let n = self.store.get(u);
        if n.g != n.rhs {
            let (k1, k2) = self.key(u, n);
            if n.k1 == NOT_OPEN {
                self.open += 1;
            } else if (n.k1, n.k2) == (k1, k2) {
                return;
            }
            let node = self.store.get_mut(u);
            node.k1 = k1;
            node.k2 = k2;
            self.heap.push(Reverse((k1, k2, u)));
        } else if n.k1 != NOT_OPEN {
            self.store.get_mut(u).k1 = NOT_OPEN;
            self.open -= 1;
        }
    }

    /// The valid top of the lazy-deletion heap.
    fn top(&mut self) -> Option<((u32, u32), u32)> {
        while let Some(&Reverse((k1, k2, u))) = self.heap.peek() {
            let n = self.store.get(u);
            if n.k1 == k1 && n.k2 == k2 {
                return Some(((k1, k2), u));
            }
            self.heap.pop();
        }
        None
    }

    fn compact_heap(&mut self) {
        if self.heap.len() > 4 * self.open + 256 {
            let store = &self.store;
            let live: Vec<_> = self
                .heap
                .drain()
                .filter(|Reverse((k1, k2, u))| {
                    let n = store.get(*u);
                    n.k1 == *k1 && n.k2 == *k2
                })
                .collect();
            self.heap = BinaryHeap::from(live);
        }
    }

    /// Returns whether the search finished (`false`: `deadline` passed first).
    fn compute_shortest_path<P: Passability + ?Sized>(
        &mut self,
        map: &P,
        deadline: Option<std::time::Instant>,
    ) -> bool {
        let mut rounds = 0u32;
        while let Some((k_old, u)) = self.top() {
            rounds = rounds.wrapping_add(1);
            if rounds % 64 == 0 && deadline.is_some_and(|d| std::time::Instant::now() >= d) {
                return false;
            }
            let s = self.store.get(self.start);
            if k_old >= self.key(self.start, s) && s.rhs <= s.g {
                break;
            }
            let n = self.store.get(u);
            let k_new = self.key(u, n);
            if k_old < k_new {
                let node = self.store.get_mut(u);
                node.k1 = k_new.0;
                node.k2 = k_new.1;
                self.heap.push(Reverse((k_new.0, k_new.1, u)));
            } else if n.g > n.rhs {
                self.expansions += 1;
                let node = self.store.get_mut(u);
                node.g = n.rhs;
                node.k1 = NOT_OPEN;
                self.open -= 1;
                self.heap.pop();
                let gu = n.rhs;
                for s in self.neighbors(u) {
                    if s == self.goal {
                        continue;
                    }
                    let via = add(Self::cost(map, s, u), gu);
                    let cur = self.store.get(s);
                    if via < cur.rhs {
                        self.store.get_mut(s).rhs = via;
                        self.update_vertex(s);
                    }
                }
            } else {
                self.expansions += 1;
                let g_old = n.g;
                self.store.get_mut(u).g = INF;
                self.refresh_if(map, u, u, g_old);
                for s in self.neighbors(u) {
                    self.refresh_if(map, s, u, g_old);
                }
            }
            self.compact_heap();
        }
        true
    }

    /// Part of the underconsistent case: s's rhs may have depended on u's old g value.
    fn refresh_if<P: Passability + ?Sized>(&mut self, map: &P, s: u32, u: u32, g_old: u32) {
        let cur = self.store.get(s);
        if s == u || cur.rhs == add(Self::cost(map, s, u), g_old) {
            self.refresh(map, s);
        }
    }
}

#[cfg(test)]
mod tests;

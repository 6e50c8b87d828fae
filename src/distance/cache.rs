//! Distance tables kept between steps: per agent on views of their own, and per goal on a
//! map every agent shares, bounded in memory by [`MAX_CELLS`]. What fills them is the
//! caller's search (a BFS table, [`super::bfs`]).

use crate::grid::{Dims, UNREACHABLE};
use std::collections::VecDeque;

/// The most BFS table cells kept at once (4 bytes each: 32 MiB). Beyond it the oldest table is dropped and rebuilt when asked for again.
pub const MAX_CELLS: usize = 8 << 20;

/// One table: for which goal and view epoch it was built.
#[derive(Clone, Debug)]
pub struct Table<V> {
    pub goal: u32,
    pub epoch: u64,
    pub values: Vec<V>,
}

/// Tables per agent (each on a view of its own), with the build order for eviction: at
/// most [`MAX_CELLS`] cells in all.
#[derive(Clone, Debug)]
pub struct AgentTables<V> {
    tables: Vec<Option<Table<V>>>,
    order: VecDeque<usize>,
}

impl<V> Default for AgentTables<V> {
    fn default() -> Self {
        AgentTables {
            tables: Vec::new(),
            order: VecDeque::new(),
        }
    }
}

impl<V> AgentTables<V> {
    /// How many tables of a map of `dims` fit in [`MAX_CELLS`] (at least 2).
    pub fn capacity(dims: Dims) -> usize {
        (MAX_CELLS / dims.len().max(1)).max(2)
    }

    /// Agent `i`'s table if it was built for `goal` on view `epoch`.
    pub fn current(&self, i: usize, goal: u32, epoch: u64) -> Option<&Table<V>> {
        self.tables
            .get(i)?
            .as_ref()
            .filter(|t| t.goal == goal && t.epoch == epoch)
    }

    /// Keeps agent `i`'s table, dropping the oldest one when full.
    pub fn store(&mut self, i: usize, dims: Dims, table: Table<V>) {
        if self.tables.len() <= i {
            self.tables.resize_with(i + 1, || None);
        }
        if self.tables[i].is_none() {
            while self.order.len() >= Self::capacity(dims) {
                if let Some(old) = self.order.pop_front() {
                    self.tables[old] = None;
                }
            }
            self.order.push_back(i);
        }
        self.tables[i] = Some(table);
    }

    /// Removes agent `i`'s table, handing back its memory for reuse.
    pub fn take(&mut self, i: usize) -> Option<Vec<V>> {
        let table = self.tables.get_mut(i)?.take()?;
        self.order.retain(|&k| k != i);
        Some(table.values)
    }

    /// Drops agent `i`'s table.
    pub fn forget(&mut self, i: usize) {
        self.take(i);
    }
}

/// BFS tables by goal on a map every agent shares, with their build order for eviction:
/// agents heading to one goal (a warehouse's few stations) share its table, and it
/// follows the map's flips instead of being dropped at each one ([`GoalTables::follow`]).
#[derive(Clone, Debug, Default)]
pub struct GoalTables {
    /// Each goal's table and the bound below which its values are still exact.
    tables: std::collections::HashMap<u32, (Table<u32>, u32)>,
    order: VecDeque<u32>,
    /// The common map's version the tables have followed up to.
    seen: u64,
}

impl GoalTables {
    /// `goal`'s distance from `cell` if its table knows it exactly on the common map.
    pub fn exact(&self, goal: u32, cell: u32) -> Option<u32> {
        let (t, below) = self.tables.get(&goal)?;
        let d = t.values[cell as usize];
        // Walls that appeared never connect what was unreachable.
        (d < *below || d == UNREACHABLE).then_some(d)
    }

    /// Keeps `table` (exact everywhere), dropping the oldest one when full.
    pub fn store(&mut self, dims: Dims, table: Table<u32>) {
        let goal = table.goal;
        if !self.tables.contains_key(&goal) {
            while self.order.len() >= AgentTables::<u32>::capacity(dims) {
                if let Some(old) = self.order.pop_front() {
                    self.tables.remove(&old);
                }
            }
            self.order.push_back(goal);
        }
        self.tables.insert(goal, (table, UNREACHABLE));
    }

    /// The map's version the tables have followed up to.
    pub fn seen(&self) -> u64 {
        self.seen
    }

    /// Brings the tables up to the map's `version`, given the cells that flipped since
    /// [`GoalTables::seen`] (`None`: not known any more, every table is dropped) and
    /// whether a cell is blocked now. A cell that became blocked at distance `d` from a
    /// goal changes no distance below `d` (a shortest path from a nearer cell only crosses
    /// nearer cells, and walls only make paths longer), so the table stays exact below
    /// the nearest such cell and is rebuilt only when asked about a cell beyond it. A cell
    /// that became free can shorten paths anywhere: the table is dropped. Exactly the
    /// values a fresh search would give, at the cost of reading each flip once per table.
    pub fn follow(&mut self, version: u64, flips: Option<&[u32]>, blocked: impl Fn(u32) -> bool) {
        match flips {
            Some(flips) => {
                let mut freed = Vec::new();
                for (&goal, (t, below)) in self.tables.iter_mut() {
                    for &x in flips {
                        if blocked(x) {
                            *below = (*below).min(t.values[x as usize]);
                        } else {
                            freed.push(goal);
                            break;
                        }
                    }
                }
                for goal in freed {
                    self.tables.remove(&goal);
                    self.order.retain(|&g| g != goal);
                }
            }
            None => {
                self.tables.clear();
                self.order.clear();
            }
        }
        self.seen = version;
    }
}

//! One agent's grid memory and planning view ([`Knowledge`]): what it knows of each cell,
//! where the knowledge came from, and the blocked bits its planner reads.

use crate::grid::{Dims, Grid, Passability};
use serde::{Deserialize, Serialize};

/// What an agent knows about one cell.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum CellState {
    Unknown,
    Free,
    Blocked,
}

/// The effect of learning a cell's state.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Learned {
    /// Already known with this state.
    Nothing,
    /// Unknown became free: new information, but planning (optimistic) is unaffected.
    Confirmed,
    /// Passability flipped (unknown or free became blocked, or blocked became free):
    /// a planner on this knowledge must repair.
    Flipped,
}

/// Partial knowledge of a map at two bits per cell. Unknown cells read as free for
/// planning (the optimistic assumption of D* Lite).
#[derive(Clone, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub struct Knowledge {
    dims: Dims,
    known: Vec<u64>,
    blocked: Vec<u64>,
}

impl Knowledge {
    /// Nothing known.
    pub fn unknown(dims: Dims) -> Self {
        let words = dims.len().div_ceil(64);
        Knowledge {
            dims,
            known: vec![0; words],
            blocked: vec![0; words],
        }
    }

    /// Everything known, as in `grid`.
    pub fn from_grid(grid: &Grid) -> Self {
        let mut k = Knowledge::unknown(grid.dims());
        for i in 0..grid.len() as u32 {
            k.learn(i, grid.is_blocked(i));
        }
        k
    }

    pub fn dims(&self) -> Dims {
        self.dims
    }

    pub fn state(&self, idx: u32) -> CellState {
        let (w, b) = (idx as usize / 64, 1u64 << (idx % 64));
        if self.known[w] & b == 0 {
            CellState::Unknown
        } else if self.blocked[w] & b != 0 {
            CellState::Blocked
        } else {
            CellState::Free
        }
    }

    /// Records that `idx` is blocked or free and says what changed.
    #[inline]
    pub fn learn(&mut self, idx: u32, blocked: bool) -> Learned {
        let (w, b) = (idx as usize / 64, 1u64 << (idx % 64));
        let was_known = self.known[w] & b != 0;
        let was_blocked = self.blocked[w] & b != 0;
        self.known[w] |= b;
        if blocked {
            self.blocked[w] |= b;
        } else {
            self.blocked[w] &= !b;
        }
        if was_blocked != blocked {
            Learned::Flipped
        } else if !was_known {
            Learned::Confirmed
        } else {
            Learned::Nothing
        }
    }

    /// What [`Knowledge::learn`] would say, without learning it.
    #[inline]
    pub fn would_learn(&self, idx: u32, blocked: bool) -> Learned {
        let (w, b) = (idx as usize / 64, 1u64 << (idx % 64));
        if (self.blocked[w] & b != 0) != blocked {
            Learned::Flipped
        } else if self.known[w] & b == 0 {
            Learned::Confirmed
        } else {
            Learned::Nothing
        }
    }

    /// Number of known cells.
    pub fn known_count(&self) -> usize {
        self.known.iter().map(|w| w.count_ones() as usize).sum()
    }

    /// Bytes held.
    pub fn bytes(&self) -> usize {
        (self.known.capacity() + self.blocked.capacity()) * 8
    }
}

impl Passability for Knowledge {
    fn width(&self) -> u32 {
        self.dims.width
    }
    fn height(&self) -> u32 {
        self.dims.height
    }
    #[inline]
    fn is_blocked(&self, idx: u32) -> bool {
        self.blocked[idx as usize / 64] & (1u64 << (idx % 64)) != 0
    }
}

/// The value of an obstacle-window cell that the agent did not sense (windows reported by
/// outside controllers may be partial; the simulator always senses everything).
pub const NOT_SENSED: u8 = 2;

//! What the agents know of the map: per-agent grid memory, the shared exploration map
//! built from small deltas, and the three knowledge modes of the paper's ablation.
//!
//! Each agent's newly observed cells form a delta `(cell, blocked)`. Deltas are fused into
//! a versioned [`SharedMap`] with a log; every agent consumes the log since its own cursor
//! (hearing only teammates within the communication range, when one is set), and the cells
//! whose passability flipped in its view are exactly what its D* Lite repairs.

mod fleet_knowledge;
mod flips;
mod shared;

pub use fleet_knowledge::{log_limit, FleetKnowledge, LOG_TAIL};
pub use shared::{Batch, Delta, SharedMap};

use crate::grid::{Dims, Grid, Passability};
use serde::{Deserialize, Serialize};

/// Bytes one delta costs on the wire: a 4-byte cell index and a 1-byte state.
pub const DELTA_BYTES: u64 = 5;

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

/// A knowledge set-up that cannot work.
#[derive(Clone, Copy, Debug, PartialEq, Eq, thiserror::Error)]
pub enum KnowledgeError {
    #[error("share period must be at least 1")]
    ZeroSharePeriod,
    /// `full` mode plans on the true map, which was not given.
    #[error("full knowledge mode needs the map")]
    FullNeedsMap,
}

/// Where an agent's planning knowledge comes from (the paper's ablation).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Default, Serialize, Deserialize)]
#[cfg_attr(feature = "clap", derive(clap::ValueEnum))]
#[serde(rename_all = "lowercase")]
pub enum KnowledgeMode {
    /// The true map is known from the start.
    Full,
    /// Own observations plus teammates' deltas through the shared map.
    #[default]
    Shared,
    /// Own observations only.
    Local,
}

/// How knowledge is shared.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub struct ShareConfig {
    pub mode: KnowledgeMode,
    /// Deltas are exchanged every `period` steps (1 = every step).
    pub period: u32,
    /// Agents hear only teammates within this Chebyshev distance (`None` = everyone).
    pub range: Option<u32>,
}

impl Default for ShareConfig {
    fn default() -> Self {
        ShareConfig {
            mode: KnowledgeMode::Shared,
            period: 1,
            range: None,
        }
    }
}

/// Communication counters of one episode or session.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
pub struct Traffic {
    /// Deltas sent by agents (each sent once, by broadcast).
    pub cells_sent: u64,
    /// `cells_sent * DELTA_BYTES`.
    pub bytes_sent: u64,
    /// Deltas received and applied by teammates.
    pub cells_delivered: u64,
    /// What sending every agent the whole map (2 bits a cell) at every share round would cost.
    pub full_sync_bytes: u64,
    pub share_rounds: u64,
}

//! The versioned shared exploration map: the deltas agents send, grouped in batches, fused
//! into one map whose version is the length of its log, so that anyone can catch up from a
//! version with the deltas since.

use super::Knowledge;
use crate::grid::{Cell, Dims};
use serde::{Deserialize, Serialize};

/// One observed cell, as sent between agents.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub struct Delta {
    pub cell: u32,
    pub blocked: bool,
}

/// One agent's contribution to the shared map in one share round.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub struct Batch {
    /// Sending agent, or `None` for a report that did not come from an agent's sensor
    /// (an operator's map change), which every agent hears.
    pub sender: Option<u32>,
    /// Where the sender stood when it sent (for the communication range).
    pub origin: Cell,
    pub step: u32,
    /// Range of this batch's deltas in [`SharedMap::log`].
    pub start: usize,
    pub end: usize,
}

/// The versioned shared exploration map: its current state and the log of every delta
/// fused into it. The version is the number of deltas in the log.
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct SharedMap {
    state: Knowledge,
    log: Vec<Delta>,
    batches: Vec<Batch>,
}

impl SharedMap {
    pub fn new(dims: Dims) -> Self {
        SharedMap {
            state: Knowledge::unknown(dims),
            log: Vec::new(),
            batches: Vec::new(),
        }
    }

    /// Fuse(M, Δ): the latest report of a cell wins. Returns the new version.
    pub fn fuse(&mut self, sender: Option<u32>, origin: Cell, step: u32, deltas: &[Delta]) -> u64 {
        if !deltas.is_empty() {
            let start = self.log.len();
            for d in deltas {
                self.state.learn(d.cell, d.blocked);
            }
            self.log.extend_from_slice(deltas);
            self.batches.push(Batch {
                sender,
                origin,
                step,
                start,
                end: self.log.len(),
            });
        }
        self.version()
    }

    pub fn version(&self) -> u64 {
        self.log.len() as u64
    }
    pub fn state(&self) -> &Knowledge {
        &self.state
    }
    /// Every delta fused after `version`.
    pub fn deltas_since(&self, version: u64) -> &[Delta] {
        &self.log[(version as usize).min(self.log.len())..]
    }
    pub fn batches(&self) -> &[Batch] {
        &self.batches
    }
    pub fn log(&self) -> &[Delta] {
        &self.log
    }
    /// Bytes the log holds (its capacity).
    pub(super) fn log_bytes(&self) -> usize {
        self.log.capacity() * std::mem::size_of::<Delta>()
    }
}

//! The versioned shared exploration map: the deltas agents send, grouped in batches, fused
//! into one map whose version is the number of deltas ever fused, so that anyone can catch
//! up from a version with the deltas since. The log is compacted ([`SharedMap::compact`]):
//! deltas every agent has heard are dropped, so a map whose cells keep changing holds a
//! bounded log; a reader asking for deltas older than the log gets `None` and takes the
//! whole map instead.

use super::view::{Knowledge, Learned};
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
    /// Range of this batch's deltas, as versions (delta `v` is the one fused as the
    /// `v`-th): see [`SharedMap::deltas_of`].
    pub start: usize,
    pub end: usize,
}

/// The versioned shared exploration map: its current state and the log of the deltas fused
/// into it since the last compaction. The version is the number of deltas ever fused.
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct SharedMap {
    state: Knowledge,
    /// Deltas from version `log_base` on.
    log: Vec<Delta>,
    log_base: usize,
    /// Batches from number `batch_base` on.
    batches: Vec<Batch>,
    batch_base: usize,
}

impl SharedMap {
    pub fn new(dims: Dims) -> Self {
        SharedMap {
            state: Knowledge::unknown(dims),
            log: Vec::new(),
            log_base: 0,
            batches: Vec::new(),
            batch_base: 0,
        }
    }

    /// Fuse(M, Δ): the latest report of a cell wins. Returns the new version.
    pub fn fuse(&mut self, sender: Option<u32>, origin: Cell, step: u32, deltas: &[Delta]) -> u64 {
        self.fuse_noting(sender, origin, step, deltas, |_, _| {})
    }

    /// [`SharedMap::fuse`], telling `noted` what each delta taught the map.
    pub fn fuse_noting(
        &mut self,
        sender: Option<u32>,
        origin: Cell,
        step: u32,
        deltas: &[Delta],
        mut noted: impl FnMut(u32, Learned),
    ) -> u64 {
        if !deltas.is_empty() {
            let start = self.version() as usize;
            for d in deltas {
                noted(d.cell, self.state.learn(d.cell, d.blocked));
            }
            self.log.extend_from_slice(deltas);
            self.batches.push(Batch {
                sender,
                origin,
                step,
                start,
                end: self.version() as usize,
            });
        }
        self.version()
    }

    pub fn version(&self) -> u64 {
        (self.log_base + self.log.len()) as u64
    }
    pub fn state(&self) -> &Knowledge {
        &self.state
    }
    /// Every delta fused after `version`, or `None` when some of them were compacted away.
    pub fn deltas_since(&self, version: u64) -> Option<&[Delta]> {
        let from = (version as usize).checked_sub(self.log_base)?;
        Some(&self.log[from.min(self.log.len())..])
    }
    /// The number of batches ever fused (the next batch's number).
    pub fn batch_count(&self) -> usize {
        self.batch_base + self.batches.len()
    }
    /// Batch number `b` (held: `b` is at least the last compaction's point).
    pub fn batch(&self, b: usize) -> Batch {
        self.batches[b - self.batch_base]
    }
    /// The deltas of a held batch.
    pub fn deltas_of(&self, b: &Batch) -> &[Delta] {
        &self.log[b.start - self.log_base..b.end - self.log_base]
    }
    /// Deltas held (fused and not compacted away).
    pub fn held(&self) -> usize {
        self.log.len()
    }
    /// Drops the batches before number `upto` and their deltas, keeping at least the last
    /// `tail` deltas (for readers that catch up by version).
    pub fn compact(&mut self, upto: usize, tail: usize) {
        let keep_from = (self.version() as usize).saturating_sub(tail);
        let mut drop = upto.saturating_sub(self.batch_base).min(self.batches.len());
        while drop > 0 && self.batches[drop - 1].end > keep_from {
            drop -= 1;
        }
        // Amortized: only once the droppable part is at least half of what is held.
        let deltas = match self.batches.get(drop) {
            Some(b) => b.start - self.log_base,
            None => self.log.len(),
        };
        if drop == 0 || 2 * deltas < self.log.len() {
            return;
        }
        self.batches.drain(..drop);
        self.batch_base += drop;
        self.log.drain(..deltas);
        self.log_base += deltas;
    }
    /// Bytes the log and batches hold (their capacity).
    pub(super) fn log_bytes(&self) -> usize {
        self.log.capacity() * std::mem::size_of::<Delta>()
            + self.batches.capacity() * std::mem::size_of::<Batch>()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Compaction drops only what every reader past `upto` has, keeps the tail, and says
    /// `None` to a reader asking for deltas it no longer holds.
    #[test]
    fn compaction_keeps_versions_and_the_tail() {
        let mut m = SharedMap::new(Dims {
            width: 4,
            height: 4,
        });
        for k in 0..100u32 {
            m.fuse(
                Some(0),
                Cell::new(0, 0),
                k,
                &[Delta {
                    cell: k % 16,
                    blocked: k % 2 == 0,
                }],
            );
        }
        assert_eq!((m.version(), m.held(), m.batch_count()), (100, 100, 100));
        m.compact(90, 20);
        // Versions and batch numbers do not change; 80 deltas (those before the tail) went.
        assert_eq!((m.version(), m.held(), m.batch_count()), (100, 20, 100));
        assert!(m.deltas_since(79).is_none());
        assert_eq!(m.deltas_since(80).map(<[_]>::len), Some(20));
        assert_eq!(
            m.deltas_of(&m.batch(95)),
            &[Delta {
                cell: 95 % 16,
                blocked: false
            }]
        );
        // Nobody has read past batch 10: nothing goes.
        let mut n = SharedMap::new(Dims {
            width: 4,
            height: 4,
        });
        for k in 0..100u32 {
            n.fuse(
                None,
                Cell::new(0, 0),
                k,
                &[Delta {
                    cell: 1,
                    blocked: true,
                }],
            );
        }
        n.compact(10, 0);
        assert_eq!(
            n.held(),
            100,
            "under half droppable: kept until it is worth a move"
        );
        n.compact(100, 0);
        assert_eq!(n.held(), 0);
        assert_eq!(n.version(), 100);
    }
}

//! The knowledge side of a fleet: each agent's grid memory and planning view, the share
//! rounds through the shared map (with the communication range and period), and the cells
//! each agent's planner has yet to repair.
//!
//! Where every agent hears everything at every step (shared mode, period 1, no range:
//! the default), every agent's view after the share round is the shared map itself, so the
//! agents plan on that one map (the common map) instead of a copy each: fusing a delta
//! costs once, not once per agent, and the cells whose passability flipped are one log
//! that each planner reads from its own cursor. The only difference from copies: where two
//! robots report one cell differently in the same step, every agent takes the shared map's
//! answer (the later report in agent order) instead of its own.

use super::flips::FlipLog;
use super::shared::{Delta, SharedMap};
use super::sharing::{KnowledgeError, KnowledgeMode, ShareConfig, Traffic, DELTA_BYTES};
use super::view::{Knowledge, Learned, NOT_SENSED};
use crate::grid::{Cell, Dims, Grid};
use crate::sim::FleetObs;
use serde::{Deserialize, Serialize};

/// Deltas the shared map's log keeps behind its version for readers catching up by version
/// (`GET .../map?since=`, the step's `map_delta` event): 128 KiB.
pub const LOG_TAIL: usize = 16_384;

/// Deltas pending for agents that do not listen, beyond which they are brought up to date:
/// four per cell of the map, at least 65,536 (512 KiB).
pub fn log_limit(cells: usize) -> usize {
    (4 * cells).max(65_536)
}

/// The largest change buffer kept for reuse, in cells.
const KEPT_BUFFER: usize = 4096;

/// A change list longer than the map (an agent that does not plan while a cell keeps
/// flipping) is reduced to each cell once: the planner only needs which cells changed.
fn dedup_if_long(changes: &mut Vec<u32>, cells: usize) {
    if changes.len() > cells.max(64) {
        changes.sort_unstable();
        changes.dedup();
    }
}

/// The knowledge side of a fleet: one grid memory per agent, one planning view per agent,
/// the shared map, and the changed cells each agent's planner has yet to consume.
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct FleetKnowledge {
    cfg: ShareConfig,
    dims: Dims,
    /// Full mode: the map everyone plans on.
    truth: Option<Knowledge>,
    memories: Vec<Knowledge>,
    /// Shared mode: each agent's own copy (own observations + what it heard).
    views: Vec<Knowledge>,
    shared: SharedMap,
    cursors: Vec<usize>,
    outbox: Vec<Vec<Delta>>,
    changes: Vec<Vec<u32>>,
    traffic: Traffic,
    /// The common map's flips and each planner's place in them (not stored: a restored
    /// fleet's planners start afresh).
    #[serde(skip)]
    flips: FlipLog,
    /// Keep a copy per agent even where the common map would do
    /// ([`FleetKnowledge::keep_copies`]).
    #[serde(skip)]
    copies: bool,
}

impl FleetKnowledge {
    /// Knowledge for `agents` agents on a `dims` map. `known` is the map given up front:
    /// required for `full` mode, ignored otherwise.
    pub fn new(
        cfg: ShareConfig,
        dims: Dims,
        agents: usize,
        known: Option<&Grid>,
    ) -> Result<Self, KnowledgeError> {
        if cfg.period == 0 {
            return Err(KnowledgeError::ZeroSharePeriod);
        }
        let truth = match cfg.mode {
            KnowledgeMode::Full => Some(Knowledge::from_grid(
                known.ok_or(KnowledgeError::FullNeedsMap)?,
            )),
            _ => None,
        };
        let mut fk = FleetKnowledge {
            cfg,
            dims,
            truth,
            memories: Vec::new(),
            views: Vec::new(),
            shared: SharedMap::new(dims),
            cursors: Vec::new(),
            outbox: Vec::new(),
            changes: Vec::new(),
            traffic: Traffic::default(),
            flips: FlipLog::default(),
            copies: false,
        };
        for _ in 0..agents {
            fk.add_agent();
        }
        Ok(fk)
    }

    /// Adds an agent (returns its index). A newcomer starts with what the shared map holds.
    pub fn add_agent(&mut self) -> usize {
        self.memories.push(Knowledge::unknown(self.dims));
        if self.cfg.mode == KnowledgeMode::Shared && !self.common() {
            self.views.push(self.shared.state().clone());
        }
        if self.common() {
            self.flips.grow(self.memories.len());
        }
        self.cursors.push(self.shared.batch_count());
        self.outbox.push(Vec::new());
        self.changes.push(Vec::new());
        self.memories.len() - 1
    }

    pub fn config(&self) -> ShareConfig {
        self.cfg
    }

    /// Whether the agents plan on the common map (see the module's notes).
    pub fn common(&self) -> bool {
        self.cfg.mode == KnowledgeMode::Shared
            && self.cfg.period == 1
            && self.cfg.range.is_none()
            && !self.copies
    }

    /// On the common map, a number that changes whenever a cell of it flips passability
    /// (every agent's view is that map, so what was computed on it with the same number
    /// still holds for any agent); `None` where agents plan on views of their own.
    pub fn common_version(&self) -> Option<u64> {
        self.common().then(|| self.flips.end() as u64)
    }

    /// On the common map, the cells that flipped since [`FleetKnowledge::common_version`]
    /// was `version`, in order; `None` off the common map or when the log no longer holds
    /// them all (it keeps them until every agent's planner has read them, at least until
    /// the next step's observation).
    pub fn common_flips_since(&self, version: u64) -> Option<&[u32]> {
        if !self.common() {
            return None;
        }
        self.flips.since(usize::try_from(version).ok()?)
    }

    /// Keeps one copy of the map per agent where the common map would do: the reference
    /// the common map is tested against (and measured against). Call it before the first
    /// observation.
    pub fn keep_copies(&mut self) {
        if self.cfg.mode == KnowledgeMode::Shared && !self.copies {
            self.copies = true;
            self.views = vec![self.shared.state().clone(); self.agents()];
            self.flips = FlipLog::default();
        }
    }

    /// Settles knowledge read back from a snapshot: on the common map, the per-agent
    /// copies an earlier version stored are dropped and every agent's cursor starts at the
    /// flip log's end (planners are rebuilt after a restore).
    pub fn restored(&mut self) {
        if self.common() {
            self.views = Vec::new();
            self.flips.reset(self.agents());
        }
    }
    pub fn agents(&self) -> usize {
        self.memories.len()
    }
    pub fn traffic(&self) -> Traffic {
        self.traffic
    }
    pub fn shared(&self) -> &SharedMap {
        &self.shared
    }

    /// Agent `i`'s own grid memory: every cell it has seen itself.
    pub fn memory(&self, i: usize) -> &Knowledge {
        &self.memories[i]
    }

    /// The knowledge agent `i` plans on.
    pub fn view(&self, i: usize) -> &Knowledge {
        match self.cfg.mode {
            KnowledgeMode::Full => self.truth.as_ref().expect("full mode has a map"),
            KnowledgeMode::Shared if self.common() => self.shared.state(),
            KnowledgeMode::Shared => &self.views[i],
            KnowledgeMode::Local => &self.memories[i],
        }
    }

    /// Cells whose passability flipped in agent `i`'s view since the last call.
    pub fn take_changes(&mut self, i: usize) -> Vec<u32> {
        let mut out = std::mem::take(&mut self.changes[i]);
        if self.common() {
            self.flips.take(i, &mut out);
            dedup_if_long(&mut out, self.dims.len());
        }
        out
    }

    /// Whether some of agent `i`'s changes were dropped before it took them (an agent that
    /// did not plan for long on the common map): its planner must start over. Asking
    /// clears it.
    pub fn changes_lost(&mut self, i: usize) -> bool {
        self.flips.take_lost(i)
    }

    /// Hands back a drained change buffer so its allocation is reused.
    /// A buffer grown past [`KEPT_BUFFER`] is dropped instead (one agent's first plan on
    /// a big discovered floor takes tens of thousands of changes; 10,000 agents keeping
    /// such buffers held most of a gigabyte).
    pub fn return_buffer(&mut self, i: usize, mut buf: Vec<u32>) {
        if self.changes[i].is_empty() && buf.capacity() <= KEPT_BUFFER {
            buf.clear();
            self.changes[i] = buf;
        }
    }

    /// Records one agent's sensing of one cell.
    pub fn sense(&mut self, i: usize, cell: u32, blocked: bool) {
        let mem = self.memories[i].learn(cell, blocked);
        match self.cfg.mode {
            KnowledgeMode::Local => {
                if mem == Learned::Flipped {
                    self.changes[i].push(cell);
                }
            }
            // The common map learns it at the share round, which comes before any planning.
            KnowledgeMode::Shared if self.common() => {
                if self.shared.state().would_learn(cell, blocked) != Learned::Nothing {
                    self.outbox[i].push(Delta { cell, blocked });
                }
            }
            KnowledgeMode::Shared => match self.views[i].learn(cell, blocked) {
                Learned::Nothing => {}
                l => {
                    self.outbox[i].push(Delta { cell, blocked });
                    if l == Learned::Flipped {
                        self.changes[i].push(cell);
                    }
                }
            },
            KnowledgeMode::Full => {
                // The sensor contradicts the given map (a dynamic change): the full-information
                // oracle tells everyone at once.
                if self.truth.as_mut().expect("full").learn(cell, blocked) == Learned::Flipped {
                    for c in &mut self.changes {
                        c.push(cell);
                    }
                }
            }
        }
    }

    /// Reads every active agent's obstacle window into its memory and view. Cells marked
    /// [`NOT_SENSED`] (an outside robot that did not sense them) teach nothing. It starts a
    /// step, so it first compacts the shared map's log ([`FleetKnowledge::compact`]).
    pub fn observe(&mut self, obs: &FleetObs) {
        self.compact(&obs.positions);
        let r = obs.radius as i64;
        let side = obs.side();
        for i in 0..obs.len() {
            if !obs.active[i] {
                continue;
            }
            let p = obs.positions[i];
            let window = &obs.obstacles[i * side * side..(i + 1) * side * side];
            for dr in -r..=r {
                let row = p.row as i64 + dr;
                if row < 0 || row >= self.dims.height as i64 {
                    continue;
                }
                for dc in -r..=r {
                    let col = p.col as i64 + dc;
                    if col < 0 || col >= self.dims.width as i64 {
                        continue;
                    }
                    let k = ((dr + r) as usize) * side + (dc + r) as usize;
                    if window[k] == NOT_SENSED {
                        continue;
                    }
                    let cell = row as u32 * self.dims.width + col as u32;
                    self.sense(i, cell, window[k] != 0);
                }
            }
        }
    }

    /// A map change reported from outside the agents' sensors (an operator, a scripted
    /// event): every agent hears it, in every mode.
    pub fn report(&mut self, step: u32, cells: &[Delta]) {
        for d in cells {
            match self.cfg.mode {
                KnowledgeMode::Full => {
                    let t = self.truth.as_mut().expect("full mode has a map");
                    if t.learn(d.cell, d.blocked) == Learned::Flipped {
                        self.changes.iter_mut().for_each(|c| c.push(d.cell));
                    }
                }
                KnowledgeMode::Shared if self.common() => {}
                KnowledgeMode::Shared | KnowledgeMode::Local => {
                    let views = if self.cfg.mode == KnowledgeMode::Shared {
                        &mut self.views
                    } else {
                        &mut self.memories
                    };
                    for (v, c) in views.iter_mut().zip(&mut self.changes) {
                        if v.learn(d.cell, d.blocked) == Learned::Flipped {
                            c.push(d.cell);
                        }
                    }
                }
            }
        }
        if self.common() {
            let flips = &mut self.flips;
            self.shared
                .fuse_noting(None, Cell::new(0, 0), step, cells, |c, l| {
                    if l == Learned::Flipped {
                        flips.push(c);
                    }
                });
        } else if self.cfg.mode == KnowledgeMode::Shared {
            self.shared.fuse(None, Cell::new(0, 0), step, cells);
        }
    }

    /// At share rounds (every `period` steps) agents broadcast their outboxes to the shared
    /// map and then consume every batch since their cursor that they can hear.
    // Agent indices address several parallel arrays here; iterators would obscure that.
    #[allow(clippy::needless_range_loop)]
    pub fn share(&mut self, step: u32, positions: &[Cell], active: &[bool]) {
        if self.cfg.mode != KnowledgeMode::Shared || step % self.cfg.period != 0 {
            return;
        }
        self.traffic.share_rounds += 1;
        let listeners = active.iter().filter(|a| **a).count() as u64;
        self.traffic.full_sync_bytes += listeners * (self.dims.len() as u64).div_ceil(4);
        let common = self.common();
        for i in 0..self.outbox.len() {
            if self.outbox[i].is_empty() {
                continue;
            }
            let out = std::mem::take(&mut self.outbox[i]);
            self.traffic.cells_sent += out.len() as u64;
            self.traffic.bytes_sent += out.len() as u64 * DELTA_BYTES;
            if common {
                // Each delta that taught the common map reaches every listening teammate.
                let teammates = listeners - active.get(i).copied().unwrap_or(false) as u64;
                let (flips, delivered) = (&mut self.flips, &mut self.traffic.cells_delivered);
                self.shared
                    .fuse_noting(Some(i as u32), positions[i], step, &out, |c, l| {
                        if l != Learned::Nothing {
                            *delivered += teammates;
                        }
                        if l == Learned::Flipped {
                            flips.push(c);
                        }
                    });
            } else {
                self.shared.fuse(Some(i as u32), positions[i], step, &out);
            }
            let mut out = out;
            out.clear();
            self.outbox[i] = out;
        }
        if common {
            let end = self.shared.batch_count();
            self.cursors.iter_mut().for_each(|c| *c = end);
            return;
        }
        for i in 0..self.views.len() {
            if active.get(i).copied().unwrap_or(false) {
                self.hear(i, positions[i]);
            }
        }
    }

    /// Agent `i`, standing at `at`, hears every batch since its cursor that reaches it.
    fn hear(&mut self, i: usize, at: Cell) {
        let batches = self.shared.batch_count();
        for b in self.cursors[i]..batches {
            let batch = self.shared.batch(b);
            // Its own, or a report from outside, which every view learnt when it came
            // (hearing it again would undo what the agent has seen since).
            if batch.sender == Some(i as u32) || batch.sender.is_none() {
                continue;
            }
            if let (Some(range), Some(_)) = (self.cfg.range, batch.sender) {
                if batch.origin.chebyshev(at) > range {
                    continue;
                }
            }
            for d in self.shared.deltas_of(&batch) {
                let l = self.views[i].learn(d.cell, d.blocked);
                if l != Learned::Nothing {
                    self.traffic.cells_delivered += 1;
                }
                if l == Learned::Flipped {
                    self.changes[i].push(d.cell);
                }
            }
        }
        self.cursors[i] = batches;
        dedup_if_long(&mut self.changes[i], self.dims.len());
    }

    /// Drops what every agent has heard from the shared map's log, keeping the last
    /// [`LOG_TAIL`] deltas for readers that catch up by version. Agents that do not listen
    /// (arrived, removed) would otherwise hold the log forever: once it holds more than
    /// [`log_limit`] deltas, they hear what is pending now, from where they stand (`at`,
    /// their last positions), and the log is dropped up to there. Called at the start of a
    /// step, before anything of the step is fused.
    /// Change lists of agents that do not plan are bounded here too ([`dedup_if_long`]).
    pub fn compact(&mut self, at: &[Cell]) {
        let cells = self.dims.len();
        self.changes
            .iter_mut()
            .for_each(|c| dedup_if_long(c, cells));
        if self.cfg.mode != KnowledgeMode::Shared {
            return;
        }
        if self.common() {
            self.flips.compact(log_limit(self.dims.len()));
        }
        if self.shared.held() > log_limit(self.dims.len()) + LOG_TAIL {
            let end = self.shared.batch_count();
            for i in 0..self.views.len() {
                if self.cursors[i] < end {
                    if let Some(&p) = at.get(i) {
                        self.hear(i, p);
                    } else {
                        self.cursors[i] = end;
                    }
                }
            }
        }
        let upto = self
            .cursors
            .iter()
            .copied()
            .min()
            .unwrap_or(self.shared.batch_count());
        self.shared.compact(upto, LOG_TAIL);
    }

    /// Bytes held by all agents' knowledge, the shared map's log and the pending changes.
    pub fn bytes(&self) -> usize {
        self.memories
            .iter()
            .chain(&self.views)
            .map(|k| k.bytes())
            .sum::<usize>()
            + self.shared.log_bytes()
            + self.flips.bytes()
            + self.changes.iter().map(|c| c.capacity() * 4).sum::<usize>()
            + self
                .outbox
                .iter()
                .map(|o| o.capacity() * std::mem::size_of::<Delta>())
                .sum::<usize>()
    }
}

#[cfg(test)]
mod tests;

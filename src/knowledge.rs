//! What the agents know of the map: per-agent grid memory, the shared exploration map
//! built from small deltas, and the three knowledge modes of the paper's ablation.
//!
//! Each agent's newly observed cells form a delta `(cell, blocked)`. Deltas are fused into
//! a versioned [`SharedMap`] with a log; every agent consumes the log since its own cursor
//! (hearing only teammates within the communication range, when one is set), and the cells
//! whose passability flipped in its view are exactly what its D* Lite repairs.

use crate::grid::{Cell, Dims, Grid, Passability};
use crate::sim::FleetObs;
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
}

/// The value of an obstacle-window cell that the agent did not sense (windows reported by
/// outside controllers may be partial; the simulator always senses everything).
pub const NOT_SENSED: u8 = 2;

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
}

impl FleetKnowledge {
    /// Knowledge for `agents` agents on a `dims` map. `known` is the map given up front:
    /// required for `full` mode, ignored otherwise.
    pub fn new(
        cfg: ShareConfig,
        dims: Dims,
        agents: usize,
        known: Option<&Grid>,
    ) -> Result<Self, String> {
        if cfg.period == 0 {
            return Err("share period must be at least 1".into());
        }
        let truth = match cfg.mode {
            KnowledgeMode::Full => Some(Knowledge::from_grid(
                known.ok_or("full knowledge mode needs the map")?,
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
        };
        for _ in 0..agents {
            fk.add_agent();
        }
        Ok(fk)
    }

    /// Adds an agent (returns its index). A newcomer starts with what the shared map holds.
    pub fn add_agent(&mut self) -> usize {
        self.memories.push(Knowledge::unknown(self.dims));
        if self.cfg.mode == KnowledgeMode::Shared {
            self.views.push(self.shared.state().clone());
        }
        self.cursors.push(self.shared.batches().len());
        self.outbox.push(Vec::new());
        self.changes.push(Vec::new());
        self.memories.len() - 1
    }

    pub fn config(&self) -> ShareConfig {
        self.cfg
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
            KnowledgeMode::Shared => &self.views[i],
            KnowledgeMode::Local => &self.memories[i],
        }
    }

    /// Cells whose passability flipped in agent `i`'s view since the last call.
    pub fn take_changes(&mut self, i: usize) -> Vec<u32> {
        std::mem::take(&mut self.changes[i])
    }

    /// Hands back a drained change buffer so its allocation is reused.
    pub fn return_buffer(&mut self, i: usize, mut buf: Vec<u32>) {
        if self.changes[i].is_empty() {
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
    /// [`NOT_SENSED`] (an outside robot that did not sense them) teach nothing.
    pub fn observe(&mut self, obs: &FleetObs) {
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
        if self.cfg.mode == KnowledgeMode::Shared {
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
        for i in 0..self.outbox.len() {
            if self.outbox[i].is_empty() {
                continue;
            }
            let out = std::mem::take(&mut self.outbox[i]);
            self.traffic.cells_sent += out.len() as u64;
            self.traffic.bytes_sent += out.len() as u64 * DELTA_BYTES;
            self.shared.fuse(Some(i as u32), positions[i], step, &out);
            let mut out = out;
            out.clear();
            self.outbox[i] = out;
        }
        let batches = self.shared.batches().len();
        for i in 0..self.views.len() {
            if !active.get(i).copied().unwrap_or(false) {
                continue;
            }
            for b in self.cursors[i]..batches {
                let batch = self.shared.batches()[b];
                if batch.sender == Some(i as u32) {
                    continue;
                }
                if let (Some(range), Some(_)) = (self.cfg.range, batch.sender) {
                    if batch.origin.chebyshev(positions[i]) > range {
                        continue;
                    }
                }
                for d in &self.shared.log()[batch.start..batch.end] {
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
        }
    }

    /// Bytes held by all agents' knowledge.
    pub fn bytes(&self) -> usize {
        self.memories
            .iter()
            .chain(&self.views)
            .map(|k| k.bytes())
            .sum::<usize>()
            + self.shared.log.capacity() * std::mem::size_of::<Delta>()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::maps::{parse_ascii, Instance};
    use crate::sim::{Env, SimConfig};

    #[test]
    fn learn_reports_flips_only_for_passability() {
        let mut k = Knowledge::unknown(Dims {
            width: 4,
            height: 1,
        });
        assert_eq!(k.learn(1, false), Learned::Confirmed);
        assert_eq!(k.learn(1, false), Learned::Nothing);
        assert_eq!(k.learn(2, true), Learned::Flipped);
        assert_eq!(k.learn(2, false), Learned::Flipped);
        assert_eq!(k.state(3), CellState::Unknown);
        assert!(!k.is_blocked(3), "unknown reads free");
    }

    fn fleet(mode: KnowledgeMode, range: Option<u32>) -> (Env, FleetKnowledge) {
        // Two agents far apart on a 1x20 corridor with walls at both ends of their views.
        let inst = Instance {
            grid: parse_ascii("@..................@\n").unwrap(),
            starts: vec![Cell::new(0, 2), Cell::new(0, 17)],
            goals: vec![Cell::new(0, 3), Cell::new(0, 16)],
        };
        let env = Env::new(
            &inst,
            SimConfig {
                obs_radius: 2,
                ..Default::default()
            },
        )
        .unwrap();
        let cfg = ShareConfig {
            mode,
            period: 1,
            range,
        };
        let fk = FleetKnowledge::new(cfg, inst.grid.dims(), 2, Some(&inst.grid)).unwrap();
        (env, fk)
    }

    #[test]
    fn shared_mode_delivers_teammates_deltas() {
        let (env, mut fk) = fleet(KnowledgeMode::Shared, None);
        let mut obs = FleetObs::default();
        env.observe(&mut obs);
        fk.observe(&obs);
        // Own view has the own wall at col 0 immediately, not the other's at col 19.
        assert_eq!(fk.take_changes(0), vec![0]);
        assert_eq!(fk.view(0).state(19), CellState::Unknown);
        fk.share(0, &obs.positions, &obs.active);
        assert_eq!(fk.view(0).state(19), CellState::Blocked);
        assert_eq!(fk.take_changes(0), vec![19]);
        assert_eq!(
            fk.memory(0).state(19),
            CellState::Unknown,
            "memory holds own sightings only"
        );
        let t = fk.traffic();
        // Each agent sees 5 cells (window of radius 2, one row, all inside the map).
        assert_eq!(t.cells_sent, 10);
        assert_eq!(t.bytes_sent, 50);
        assert_eq!(t.cells_delivered, 10);
        assert_eq!(t.full_sync_bytes, 2 * 5);
        assert_eq!(fk.shared().version(), 10);
        assert_eq!(fk.shared().deltas_since(5).len(), 5);
    }

    #[test]
    fn range_limits_who_hears() {
        let (env, mut fk) = fleet(KnowledgeMode::Shared, Some(5));
        let mut obs = FleetObs::default();
        env.observe(&mut obs);
        fk.observe(&obs);
        fk.share(0, &obs.positions, &obs.active);
        assert_eq!(fk.view(0).state(19), CellState::Unknown, "out of range");
        assert_eq!(fk.traffic().cells_delivered, 0);
    }

    #[test]
    fn local_and_full_modes() {
        let (env, mut fk) = fleet(KnowledgeMode::Local, None);
        let mut obs = FleetObs::default();
        env.observe(&mut obs);
        fk.observe(&obs);
        fk.share(0, &obs.positions, &obs.active);
        assert_eq!(fk.view(0).state(19), CellState::Unknown);
        assert_eq!(fk.traffic(), Traffic::default());
        let (_, mut full) = fleet(KnowledgeMode::Full, None);
        assert_eq!(full.view(1).state(0), CellState::Blocked);
        full.report(
            3,
            &[Delta {
                cell: 5,
                blocked: true,
            }],
        );
        assert_eq!(full.take_changes(0), vec![5]);
        assert_eq!(full.take_changes(1), vec![5]);
    }
}

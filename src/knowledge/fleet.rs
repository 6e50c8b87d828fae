//! The knowledge side of a fleet: each agent's grid memory and planning view, the share
//! rounds through the shared map (with the communication range and period), and the cells
//! each agent's planner has yet to repair.

use super::{
    Delta, Knowledge, KnowledgeError, KnowledgeMode, Learned, ShareConfig, SharedMap, Traffic,
    DELTA_BYTES, NOT_SENSED,
};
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
        self.cursors.push(self.shared.batch_count());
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
            if batch.sender == Some(i as u32) {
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
            + self.changes.iter().map(|c| c.capacity() * 4).sum::<usize>()
            + self
                .outbox
                .iter()
                .map(|o| o.capacity() * std::mem::size_of::<Delta>())
                .sum::<usize>()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::grid::Passability;
    use crate::knowledge::CellState;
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
        assert_eq!(fk.shared().deltas_since(5).map(<[_]>::len), Some(5));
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

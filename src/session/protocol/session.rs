//! What a session is: its fields (the world, the hybrid controller, the agents' ids, the
//! last step, the counters, the event channel) and the few reads every operation needs.
//!
//! Exists apart from the operations (each in a file of its own beside this one) so that
//! they all depend on this file and it depends on none of them: `create`, `step`,
//! `changes`, `view`, `subscribers` and `snapshot` each add an `impl Session` block, and
//! the fields are `pub(super)` for them.

use super::event::Event;
use super::world::World;
use crate::grid::Action;
use crate::hybrid::{Decision, Hybrid};
use crate::motion::{Command, Heading};
use crate::sim::FleetObs;
use chs_api as api;
use std::collections::{HashMap, VecDeque};
use std::sync::Arc;
use tokio::sync::broadcast;
use uuid::Uuid;

/// The longest planned path reported per agent.
pub const PATH_CELLS: usize = 32;
/// Step results kept for WebSocket clients that reconnect (`subscribe` with `since_seq`).
pub const REPLAY_STEPS: usize = 64;
/// Of those, the last this many are kept in a snapshot (with the results replayed from the
/// log after it, what a subscriber reconnecting after a restart is sent).
pub const SNAPSHOT_RESULTS: usize = 16;
/// About the most memory those results may hold: a big fleet's results are large, so it
/// keeps fewer steps (at least the last one).
pub const REPLAY_BYTES: usize = 8 << 20;
/// The default clock interval of a simulated world.
pub const DEFAULT_INTERVAL_MS: u64 = 200;

/// The last accepted step, kept to answer a retry with the same response.
pub(super) struct LastStep {
    pub(super) seq: u64,
    pub(super) request: api::StepRequest,
    pub(super) response: Arc<api::StepResponse>,
}

/// Running counters behind `GET .../metrics`.
#[derive(Default, Clone, Copy, serde::Serialize, serde::Deserialize)]
pub(in crate::session) struct Counters {
    pub(super) arrivals: u64,
    pub(super) step_ms_sum: f64,
    pub(super) step_ms_max: f64,
}
/// One session: its world, its hybrid controller and everything it has promised.
pub struct Session {
    pub id: Uuid,
    /// The key of the token that created it (authentication); `None` when auth is off.
    pub owner: Option<String>,
    pub(super) name: Option<String>,
    pub created_at: u64,
    pub(super) config: api::SessionConfig,
    pub(super) world: World,
    pub(super) hybrid: Hybrid,
    /// Agent id per slot (slots are never reused; removed agents keep theirs).
    pub(super) ids: Vec<String>,
    /// The slot of each live agent.
    pub(super) index: HashMap<String, usize>,
    pub(super) last: Option<LastStep>,
    /// `(previous seq, seq, step_result)` of the last steps.
    pub(super) recent: VecDeque<(u64, u64, Arc<Event>)>,
    /// What `recent` holds, about ([`Event::held_bytes`]).
    pub(super) recent_bytes: usize,
    pub(super) decisions: Vec<Option<Decision>>,
    pub(super) events: broadcast::Sender<Arc<Event>>,
    pub(super) running: bool,
    pub(super) interval_ms: u64,
    pub(super) counters: Counters,
    pub(super) max_agents: usize,
    pub(super) max_agent_cells: u64,
    pub(super) obs: FleetObs,
    pub(super) actions: Vec<Action>,
    /// Where each robot faces (`config.motion: rotate`; empty under grid motion).
    pub(super) headings: Vec<Heading>,
    /// The last step's commands (`config.motion: rotate`), what its answer and log hold.
    pub(super) commands: Vec<Command>,
    /// While a change is being committed: its events, sent once the store has it
    /// (`None`: events go out at once, for a session without a store's commit around it).
    pub(super) held: std::cell::RefCell<Option<Vec<Arc<Event>>>>,
    /// Log entries stored for this session.
    pub logged: u64,
}
impl Session {
    /// From now on, fleet changes are checked against `limits` (a recovered session was
    /// rebuilt under the limits it was accepted with, which may have been higher).
    pub fn apply_limits(&mut self, limits: &chs_api::limits::Limits) {
        self.max_agents = limits.max_agents as usize;
        self.max_agent_cells = limits.max_agent_cells;
    }

    pub fn is_simulated(&self) -> bool {
        self.world.is_simulated()
    }
    /// The last accepted `seq` (0 before the first step).
    pub fn seq(&self) -> u64 {
        self.last.as_ref().map(|l| l.seq).unwrap_or(0)
    }
    pub fn running(&self) -> bool {
        self.running
    }
    pub fn interval_ms(&self) -> u64 {
        self.interval_ms
    }
    pub fn is_done(&self) -> bool {
        self.world.is_done()
    }

    /// The request of the last accepted step.
    pub fn last_request(&self) -> Option<&api::StepRequest> {
        self.last.as_ref().map(|l| &l.request)
    }

    /// The joint action of the last step, POGEMA indices (what the log records).
    pub fn last_actions(&self) -> Vec<u8> {
        if self.config.motion == api::Motion::Rotate {
            return self.commands.iter().map(|c| c.index()).collect();
        }
        self.actions.iter().map(|a| a.index()).collect()
    }

    /// Policy inference time so far (milliseconds), for the server's metrics.
    pub fn inference_ms(&self) -> f64 {
        self.hybrid.brain_ms()
    }
    /// What the never-stuck fallback did in this session (searches since it was created or
    /// recovered; driven agent-steps since it was created).
    pub fn stall_stats(&self) -> crate::fleet::StallStats {
        self.hybrid.stall_stats()
    }

    pub(super) fn live_agents(&self) -> usize {
        (0..self.ids.len())
            .filter(|&i| !self.world.is_removed(i))
            .count()
    }

    pub(super) fn map_version(&self) -> u64 {
        self.hybrid.fleet().knowledge.shared().version()
    }
}

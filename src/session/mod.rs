//! Sessions: one shared map and one fleet of hybrid agents each, driven step by step by an
//! outside controller or by the engine's simulator.
//!
//! A [`Session`] speaks the wire protocol of `chs-api` (it is the protocol's
//! implementation) but knows nothing of HTTP: the HTTP layer finds the session, locks it,
//! calls one method and translates the [`SessionError`]. Every method validates its whole
//! input before it changes anything, so a refused request leaves the session as it was.
//!
//! Events (step results, map deltas, arrivals, mode switches) go out on a bounded
//! broadcast channel: a slow subscriber loses events (and is told how many), it never slows
//! the session down.
//!
//! This file holds what a session is (its fields, its durable snapshot, its counters);
//! each operation on it has a file of its own:
//!
//! - `error`: [`SessionError`], the one refusal type;
//! - `convert`: the mappings between `chs-api`'s types and the engine's;
//! - `validate` and `reports`: the checks of requests, pure and tested on their own;
//! - `create`: a new session from its request;
//! - `step`: a controller's step (check seq, validate, apply, respond, emit) and the clock;
//! - `fleet`: agents added and removed, goals, cells and the clock changed;
//! - `view`: what a client reads (summary, state, map, deltas, metrics);
//! - `events`: what subscribers are sent and what reconnecting ones are replayed.

mod convert;
mod create;
mod error;
mod events;
mod fleet;
mod reports;
mod snapshot_codec;
mod step;
mod validate;
mod view;
mod world;

mod backend;
mod group;
mod handle;
pub mod lease;
mod migrations;
mod postgres;
pub mod registry;
mod snapshots;
pub mod store;

#[cfg(test)]
mod tests;

use crate::grid::Action;
use crate::hybrid::{Decision, Hybrid};
use crate::sim::{Env, FleetObs};
use chs_api as api;
use std::collections::{HashMap, VecDeque};
use std::sync::Arc;
use tokio::sync::broadcast;
use uuid::Uuid;

pub use error::SessionError;
pub use events::Event;
pub use validate::build_map;
pub use world::{apply_response, reports_of, External, World};

use error::Result;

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
struct LastStep {
    seq: u64,
    request: api::StepRequest,
    response: Arc<api::StepResponse>,
}

/// Running counters behind `GET .../metrics`.
#[derive(Default, Clone, Copy, serde::Serialize, serde::Deserialize)]
struct Counters {
    arrivals: u64,
    step_ms_sum: f64,
    step_ms_max: f64,
}

/// A session's durable state (see [`Session::snapshot_state`]).
#[derive(serde::Serialize, serde::Deserialize)]
pub struct SessionSnapshot {
    world: WorldState,
    hybrid: crate::hybrid::HybridState,
    ids: Vec<String>,
    /// The last acknowledged step: its seq, request and answer as JSON (see
    /// `snapshot_codec`).
    last: Option<(u64, String, String)>,
    decisions: Vec<Option<Decision>>,
    counters: Counters,
    running: bool,
    interval_ms: u64,
    /// The last [`SNAPSHOT_RESULTS`] held step results, `(previous seq, seq, the event as
    /// JSON)`: a subscriber that reconnects after a restart with `since_seq` misses nothing
    /// they and the replayed log cover.
    recent: Vec<(u64, u64, String)>,
    /// The step budget's fallbacks, summed since the session was created.
    fallbacks: crate::fleet::Fallbacks,
    /// Agent-steps the never-stuck fallback drove, since the session was created.
    stall_steps: u64,
}

#[derive(serde::Serialize, serde::Deserialize)]
enum WorldState {
    Simulated(Box<crate::sim::EnvState>),
    External(Box<External>),
}

/// One session: its world, its hybrid controller and everything it has promised.
pub struct Session {
    pub id: Uuid,
    /// The key of the token that created it (authentication); `None` when auth is off.
    pub owner: Option<String>,
    name: Option<String>,
    pub created_at: u64,
    config: api::SessionConfig,
    world: World,
    hybrid: Hybrid,
    /// Agent id per slot (slots are never reused; removed agents keep theirs).
    ids: Vec<String>,
    /// The slot of each live agent.
    index: HashMap<String, usize>,
    last: Option<LastStep>,
    /// `(previous seq, seq, step_result)` of the last steps.
    recent: VecDeque<(u64, u64, Arc<Event>)>,
    /// What `recent` holds, about ([`Event::held_bytes`]).
    recent_bytes: usize,
    decisions: Vec<Option<Decision>>,
    events: broadcast::Sender<Arc<Event>>,
    running: bool,
    interval_ms: u64,
    counters: Counters,
    max_agents: usize,
    max_agent_cells: u64,
    obs: FleetObs,
    actions: Vec<Action>,
    /// While a change is being committed: its events, sent once the store has it
    /// (`None`: events go out at once, for a session without a store's commit around it).
    held: std::cell::RefCell<Option<Vec<Arc<Event>>>>,
    /// Log entries stored for this session.
    pub logged: u64,
}

impl Session {
    /// The session's durable state: world, knowledge, agents, the last acknowledged step,
    /// counters, clock and the step results held for reconnecting subscribers. Plans and
    /// the policy's recurrent state are not part of it.
    pub fn snapshot_state(&self) -> SessionSnapshot {
        SessionSnapshot {
            world: match &self.world {
                World::Simulated(e) => WorldState::Simulated(Box::new(e.state())),
                World::External(x) => WorldState::External(x.clone()),
            },
            hybrid: self.hybrid.state(),
            ids: self.ids.clone(),
            last: self.last.as_ref().map(|l| {
                use snapshot_codec::json;
                (l.seq, json(&l.request), json(&*l.response))
            }),
            decisions: self.decisions.clone(),
            counters: self.counters,
            running: self.running,
            interval_ms: self.interval_ms,
            recent: self
                .recent
                .iter()
                .skip(self.recent.len().saturating_sub(SNAPSHOT_RESULTS))
                .filter_map(|(prev, seq, m)| {
                    Some((*prev, *seq, String::from_utf8(m.json().to_vec()).ok()?))
                })
                .collect(),
            fallbacks: self.hybrid.fallback_sums(),
            stall_steps: self.hybrid.stall_stats().agent_steps,
        }
    }

    /// Puts back a [`Session::snapshot_state`] into a session created from the same
    /// request.
    pub fn restore(&mut self, snap: SessionSnapshot) -> Result<()> {
        let n = snap.ids.len();
        self.world = match snap.world {
            WorldState::Simulated(st) => World::Simulated(Box::new(
                Env::from_state(*st).map_err(|e| SessionError::Internal(e.to_string()))?,
            )),
            WorldState::External(x) => World::External(x),
        };
        if self.world.agents() != n || snap.decisions.len() != n {
            return Err(SessionError::Internal(
                "the snapshot's agents do not match its world".into(),
            ));
        }
        self.hybrid.restore(snap.hybrid);
        self.index = (0..n)
            .filter(|&i| !self.world.is_removed(i))
            .map(|i| (snap.ids[i].clone(), i))
            .collect();
        self.ids = snap.ids;
        let decode = |what: &str, s: &str| {
            SessionError::Internal(format!("the snapshot's last {what} does not decode: {s}"))
        };
        self.last = match snap.last {
            Some((seq, request, response)) => Some(LastStep {
                seq,
                request: serde_json::from_str(&request)
                    .map_err(|e| decode("request", &e.to_string()))?,
                response: Arc::new(
                    serde_json::from_str(&response)
                        .map_err(|e| decode("answer", &e.to_string()))?,
                ),
            }),
            None => None,
        };
        self.hybrid.restore_fallbacks(snap.fallbacks);
        self.hybrid.restore_stall_steps(snap.stall_steps);
        self.decisions = snap.decisions;
        self.counters = snap.counters;
        self.running = snap.running;
        self.interval_ms = snap.interval_ms;
        self.recent.clear();
        self.recent_bytes = 0;
        for (prev, seq, m) in snap.recent {
            let m = serde_json::from_str(&m).map_err(|e| {
                SessionError::Internal(format!("held step result {seq} does not decode: {e}"))
            })?;
            self.hold_result(prev, seq, Event::new(m));
        }
        Ok(())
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

    fn live_agents(&self) -> usize {
        (0..self.ids.len())
            .filter(|&i| !self.world.is_removed(i))
            .count()
    }

    fn map_version(&self) -> u64 {
        self.hybrid.fleet().knowledge.shared().version()
    }
}

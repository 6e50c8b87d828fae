//! A session's durable state ([`SessionSnapshot`]): what the store keeps of a session
//! besides its creation request and its log, taken under the session's lock and put back
//! into a session created from the same request.
//!
//! Exists apart from [`Session`]'s fields because it is the one part of a session with a
//! contract across versions: its bytes are read back by later builds
//! (`store/snapshot_codec.rs` keeps every earlier layout), so a change here is a new
//! layout there.

use super::error::{Result, SessionError};
use super::event::Event;
use super::session::{Counters, LastStep, Session, SNAPSHOT_RESULTS};
use super::world::{External, World};
use crate::hybrid::Decision;
use crate::sim::Env;
use std::sync::Arc;

/// A session's durable state (see [`Session::snapshot_state`]).
#[derive(serde::Serialize, serde::Deserialize)]
pub struct SessionSnapshot {
    pub(in crate::session) world: WorldState,
    pub(in crate::session) hybrid: crate::hybrid::HybridState,
    pub(in crate::session) ids: Vec<String>,
    /// The last acknowledged step: its seq, request and answer as JSON (see
    /// `store/snapshot_codec.rs`).
    pub(in crate::session) last: Option<(u64, String, String)>,
    pub(in crate::session) decisions: Vec<Option<Decision>>,
    pub(in crate::session) counters: Counters,
    pub(in crate::session) running: bool,
    pub(in crate::session) interval_ms: u64,
    /// The last [`SNAPSHOT_RESULTS`] held step results, `(previous seq, seq, the event as
    /// JSON)`: a subscriber that reconnects after a restart with `since_seq` misses nothing
    /// they and the replayed log cover.
    pub(in crate::session) recent: Vec<(u64, u64, String)>,
    /// The step budget's fallbacks, summed since the session was created.
    pub(in crate::session) fallbacks: crate::fleet::Fallbacks,
    /// Agent-steps the never-stuck fallback drove, since the session was created.
    pub(in crate::session) stall_steps: u64,
    /// Where each robot faces (`config.motion: rotate`; empty under grid motion).
    pub(in crate::session) headings: Vec<crate::motion::Heading>,
}

#[derive(serde::Serialize, serde::Deserialize)]
pub(in crate::session) enum WorldState {
    Simulated(Box<crate::sim::EnvState>),
    External(Box<External>),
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
            last: self
                .last
                .as_ref()
                .map(|l| (l.seq, json(&l.request), json(&*l.response))),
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
            headings: self.headings.clone(),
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
        if self.rotating() && snap.headings.len() != n {
            return Err(SessionError::Internal(format!(
                "the snapshot has {} headings for {n} agents of robots that turn",
                snap.headings.len()
            )));
        }
        self.headings = snap.headings;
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
}

/// A wire type as JSON (they always encode): how a snapshot keeps the last step's request
/// and answer.
pub(in crate::session) fn json<T: serde::Serialize>(v: &T) -> String {
    serde_json::to_string(v).expect("wire types encode as JSON")
}

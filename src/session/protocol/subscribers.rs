//! What a session tells its subscribers. This file exists because events have rules of
//! their own: they go out on a bounded broadcast channel (a slow subscriber loses events,
//! it never slows the session down), each kind is built in one place, each is serialized
//! once however many sockets send it ([`Event`]), and the last step results are held
//! (within [`REPLAY_STEPS`] and [`REPLAY_BYTES`]) so that a client that reconnects with
//! `since_seq` misses nothing.

use super::event::Event;
use super::session::{Session, REPLAY_BYTES, REPLAY_STEPS};
use chs_api as api;
use std::sync::Arc;
use tokio::sync::broadcast;

impl Session {
    /// Sends an event to whoever is subscribed (held back while a change is committed).
    pub(super) fn emit(&self, m: api::ServerMessage) {
        self.send(Event::new(m));
    }

    fn send(&self, m: Arc<Event>) {
        if let Some(held) = self.held.borrow_mut().as_mut() {
            held.push(m);
            return;
        }
        // No receivers is fine: nobody is watching.
        let _ = self.events.send(m);
    }

    /// From now on, events wait for [`Session::release_events`] or
    /// [`Session::drop_events`]: what a change emits goes out only once it is stored.
    pub fn hold_events(&self) {
        *self.held.borrow_mut() = Some(Vec::new());
    }

    /// The change is stored: its events go out, in order.
    pub fn release_events(&self) {
        for m in self.held.borrow_mut().take().unwrap_or_default() {
            let _ = self.events.send(m);
        }
    }

    /// The change could not be stored: nobody hears of it.
    pub fn drop_events(&self) {
        self.held.borrow_mut().take();
    }

    /// The shared map's changes after `before`, when there are any.
    pub(super) fn emit_map_delta(&self, before: u64) {
        if self.map_version() > before {
            if let Ok(Some(d)) = self.deltas_since(before) {
                self.emit(api::ServerMessage::MapDelta(d));
            }
        }
    }

    /// The fleet as it is now (after agents, goals or their states changed).
    pub(super) fn emit_fleet(&self) {
        self.emit(api::ServerMessage::FleetChanged {
            agents: self.agent_states(),
        });
    }

    /// The clock as it is now.
    pub(super) fn emit_clock(&self) {
        self.emit(api::ServerMessage::ClockChanged {
            running: self.running,
            interval_ms: self.interval_ms,
        });
    }

    /// The `step_result` of step `seq` with every agent, held for reconnecting clients
    /// (the previous `seq` beside it, to tell whether a gap is covered).
    pub(super) fn emit_result(&mut self, seq: u64, response: api::StepResponse) {
        let result = Event::new(api::ServerMessage::StepResult {
            result: response,
            agents: self.agent_states(),
        });
        self.hold_result(self.seq(), seq, result.clone());
        self.send(result);
    }

    /// Keeps a step result for reconnecting clients: the last [`REPLAY_STEPS`], fewer when
    /// they would hold more than about [`REPLAY_BYTES`] (the newest is always kept).
    pub(super) fn hold_result(&mut self, prev: u64, seq: u64, result: Arc<Event>) {
        self.recent_bytes += result.held_bytes();
        self.recent.push_back((prev, seq, result));
        while self.recent.len() > REPLAY_STEPS
            || (self.recent.len() > 1 && self.recent_bytes > REPLAY_BYTES)
        {
            if let Some((_, _, old)) = self.recent.pop_front() {
                self.recent_bytes -= old.held_bytes();
            }
        }
    }

    /// Step results after `seq` still held (for reconnecting clients), oldest first, or
    /// `None` when some of them are gone (the client must take a snapshot instead).
    pub fn replay_since(&self, seq: u64) -> Option<Vec<Arc<Event>>> {
        match self.recent.iter().position(|(_, s, _)| *s > seq) {
            None => Some(Vec::new()),
            Some(k) if self.recent[k].0 <= seq => Some(
                self.recent
                    .iter()
                    .skip(k)
                    .map(|(_, _, m)| m.clone())
                    .collect(),
            ),
            Some(_) => None,
        }
    }

    /// The `step_result` event of step `seq`, when still held.
    pub fn result_for(&self, seq: u64) -> Option<Arc<Event>> {
        self.recent
            .iter()
            .find(|(_, s, _)| *s == seq)
            .map(|(_, _, m)| m.clone())
    }

    /// A subscription that misses nothing: the receiver, then either the held results
    /// after `since_seq` or a snapshot, taken under one lock.
    pub fn subscribe_from(
        &self,
        since_seq: Option<u64>,
    ) -> (broadcast::Receiver<Arc<Event>>, Vec<Arc<Event>>) {
        let rx = self.events.subscribe();
        let backlog = match since_seq.and_then(|s| self.replay_since(s)) {
            Some(held) => held,
            None => vec![Event::new(self.snapshot_message())],
        };
        (rx, backlog)
    }

    /// The `snapshot` message: state and map.
    pub fn snapshot_message(&self) -> api::ServerMessage {
        api::ServerMessage::Snapshot {
            state: self.state(),
            map: self.snapshot(),
        }
    }

    /// Tells subscribers the session is gone.
    pub fn close(&self) {
        self.emit(api::ServerMessage::SessionClosed);
    }
}

//! [`Event`]: one message for a session's subscribers, serialized at most once.
//!
//! Exists apart from the rules of who is sent what (`subscribers.rs`) because a session
//! holds events (the step results kept for reconnecting clients) and its snapshot keeps
//! their JSON: the type is needed below those rules.

use chs_api as api;
use std::sync::{Arc, OnceLock};

/// One message for subscribers, with its JSON made at most once and shared by every socket
/// that sends it (a step result of a big fleet is large, and a session can have many
/// viewers).
#[derive(Debug)]
pub struct Event {
    message: api::ServerMessage,
    json: OnceLock<bytes::Bytes>,
}

impl Event {
    pub fn new(message: api::ServerMessage) -> Arc<Event> {
        Arc::new(Event {
            message,
            json: OnceLock::new(),
        })
    }

    pub fn message(&self) -> &api::ServerMessage {
        &self.message
    }

    /// The message as JSON text (serialized on first use).
    pub fn json(&self) -> bytes::Bytes {
        self.json
            .get_or_init(|| {
                serde_json::to_vec(&self.message)
                    .unwrap_or_else(|_| b"{}".to_vec())
                    .into()
            })
            .clone()
    }

    /// About how many bytes a held step result keeps (without serializing it).
    pub(super) fn held_bytes(&self) -> usize {
        match &self.message {
            api::ServerMessage::StepResult { result, agents } => {
                let paths: usize = agents.iter().map(|a| a.path.len()).sum();
                128 * (agents.len() + result.actions.len()) + 16 * paths
            }
            _ => 256,
        }
    }
}

impl std::ops::Deref for Event {
    type Target = api::ServerMessage;
    fn deref(&self) -> &api::ServerMessage {
        &self.message
    }
}

impl serde::Serialize for Event {
    fn serialize<S: serde::Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
        self.message.serialize(s)
    }
}

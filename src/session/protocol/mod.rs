//! The protocol: a [`Session`] is one shared map and one fleet of hybrid agents, driven
//! step by step by an outside controller or by the engine's simulator, and it speaks the
//! wire protocol of `chs-api` (it is the protocol's implementation) but knows nothing of
//! HTTP, of the store or of other nodes. Every method validates its whole input before it
//! changes anything, so a refused request leaves the session as it was.
//!
//! Events (step results, map deltas, arrivals, mode switches) go out on a bounded
//! broadcast channel: a slow subscriber loses events (and is told how many), it never slows
//! the session down.
//!
//! This file only names the parts; each has a file of its own, and none imports this one:
//!
//! - `session`: what a session is (its fields, its counters, the reads all parts need);
//! - `error`: [`SessionError`], the one refusal type;
//! - `convert`: the mappings between `chs-api`'s types and the engine's;
//! - `validate` and `reports`: the checks of requests, pure and tested on their own;
//! - `world`: the simulated or the external world a session plans for;
//! - `create`: a new session from its request;
//! - `step`: a controller's step (check seq, validate, apply, respond, emit) and the clock;
//! - `changes`: agents added and removed, goals, cells and the clock changed;
//! - `view`: what a client reads (summary, state, map, deltas, metrics);
//! - `event` and `subscribers`: one message, and what subscribers are sent and what
//!   reconnecting ones are replayed;
//! - `snapshot`: the session's durable state, taken and put back.

mod changes;
mod convert;
mod create;
mod error;
mod event;
mod reports;
mod session;
mod snapshot;
mod step;
mod subscribers;
mod turning;
mod validate;
mod view;
mod world;

#[cfg(test)]
mod tests;

pub use error::SessionError;
pub use event::Event;
pub(in crate::session) use session::Counters;
pub use session::{
    Session, DEFAULT_INTERVAL_MS, PATH_CELLS, REPLAY_BYTES, REPLAY_STEPS, SNAPSHOT_RESULTS,
};
pub use snapshot::SessionSnapshot;
pub(in crate::session) use snapshot::{json, WorldState};
pub use validate::build_map;
pub use world::{apply_response, reports_of, External, World};

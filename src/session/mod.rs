//! Sessions of the service: one shared map and one fleet of hybrid agents each, made
//! durable and served by one node of a cluster.
//!
//! Three concepts, one folder each, with dependencies one way (protocol, then store, then
//! cluster):
//!
//! - `protocol`: what a session is and does, the wire protocol of `chs-api` (create,
//!   step, changes, views, events), with no store and no other node in sight;
//! - `store`: durability: the log and the snapshots, the rules of a store over an engine
//!   (embedded redb files, or PostgreSQL with its migrations and leases);
//! - `cluster`: the sessions of one node ([`registry::Registry`]), each behind its
//!   [`registry::Handle`], this node's lease, and the sessions taken over or recovered.
//!
//! This file only names them and re-exports what the HTTP layer, the binary and the tests
//! use (`chs::session::Session`, `chs::session::registry::Registry`, ...).

mod protocol;

mod cluster;
pub mod store;

pub use cluster::{node_lease, registry};

pub use protocol::{
    apply_response, build_map, reports_of, Event, External, Session, SessionError, SessionSnapshot,
    World, DEFAULT_INTERVAL_MS, PATH_CELLS, REPLAY_BYTES, REPLAY_STEPS, SNAPSHOT_RESULTS,
};

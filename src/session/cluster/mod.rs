//! The cluster: the sessions this node holds ([`registry::Registry`]), each behind its
//! [`Handle`](registry::Handle), and, when several nodes share one store, which node holds
//! which session: this node's lease, the lease thread, sessions taken over from other
//! nodes or recovered from the store.
//!
//! - `registry`: the sessions of one node, created, listed, removed, their clocks;
//! - `handle`: one session as the server holds it, every change committed to the store;
//! - `recovery`: stored sessions rebuilt (at start, at a takeover);
//! - `error`: why a stored session cannot be rebuilt, why a takeover cannot proceed;
//! - `takeover`: where a session is, and sessions taken from expired nodes;
//! - `node_lease` and `renewal`: how long this node may serve, and the thread renewing it.
//!
//! Above the protocol and the store, which never name anything here.

mod error;
mod handle;
pub mod node_lease;
mod recovery;
pub mod registry;
mod renewal;
mod slots;
mod takeover;
#[cfg(test)]
mod tests;

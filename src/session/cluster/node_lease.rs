//! This node's hold on its sessions when several nodes share one store (PostgreSQL).
//!
//! Exists because a node that dies must let go of its sessions without being asked: its
//! leases last [`Node::lease_ttl`] after its last renewal, and a thread (`renewal.rs`) renews them
//! every [`Node::renew_every`]. A node that could not renew in time stops serving on its
//! own, before any other node may take its sessions (its deadline is counted from before
//! it sent the renewal, the database's from when it ran it): every session it held is let
//! go, its `/readyz` turns 503, and the sessions are taken again (epoch + 1, recovered
//! from the store) on their next request once it renews again. After each renewal the
//! node also adopts a few sessions whose node has been expired for a whole lease more:
//! those nobody asked for (a request takes a session over as soon as its lease expires),
//! such as a simulated world stepping on its own clock. Should it still try to
//! commit, its commits are fenced by the epoch (`store/postgres/ownership.rs`): the lease timing
//! gives liveness, the epoch gives safety.

use crate::session::store::Node;
use std::sync::atomic::AtomicBool;
use std::sync::Mutex;
use std::time::Instant;

/// Sessions of expired nodes adopted per renewal, at most (a few per node and second, so
/// that the live nodes share them).
pub const ADOPT_AT_ONCE: usize = 4;

/// How long this node may still serve: renewed by the lease thread (`renewal.rs`).
pub struct Lease {
    pub node: Node,
    /// Until when the leases are this node's for sure; `None` before the first renewal.
    valid_until: Mutex<Option<Instant>>,
    /// Set once a lapse let the sessions go, cleared by the next renewal.
    pub(super) lapsed: AtomicBool,
    /// Set when the node stops ([`Registry::retire`]): nothing is renewed any more.
    ///
    /// [`Registry::retire`]: super::registry::Registry::retire
    pub(super) retired: AtomicBool,
}

impl Lease {
    pub fn new(node: Node) -> Lease {
        Lease {
            node,
            valid_until: Mutex::new(None),
            lapsed: AtomicBool::new(false),
            retired: AtomicBool::new(false),
        }
    }

    /// Whether this node's leases are still its own (it may serve their sessions).
    pub fn serving(&self) -> bool {
        !self.retired.load(std::sync::atomic::Ordering::Acquire)
            && self
                .valid_until
                .lock()
                .ok()
                .and_then(|v| *v)
                .is_some_and(|t| Instant::now() < t)
    }

    /// A renewal sent at `sent` was confirmed.
    pub fn renewed(&self, sent: Instant) {
        if let Ok(mut v) = self.valid_until.lock() {
            *v = Some(sent + self.node.lease_ttl);
        }
    }
}

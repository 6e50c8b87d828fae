//! This node's hold on its sessions when several nodes share one store (PostgreSQL).
//!
//! Exists because a node that dies must let go of its sessions without being asked: its
//! leases last [`Node::lease_ttl`] after its last renewal, and a thread here renews them
//! every [`Node::renew_every`]. A node that could not renew in time stops serving on its
//! own, before any other node may take its sessions (its deadline is counted from before
//! it sent the renewal, the database's from when it ran it): every session it held is let
//! go, its `/readyz` turns 503, and the sessions are taken again (epoch + 1, recovered
//! from the store) on their next request once it renews again. After each renewal the
//! node also adopts a few sessions whose node has been expired for a whole lease more:
//! those nobody asked for (a request takes a session over as soon as its lease expires),
//! such as a simulated world stepping on its own clock. Should it still try to
//! commit, its commits are fenced by the epoch ([`super::postgres`]): the lease timing
//! gives liveness, the epoch gives safety.

use super::registry::Registry;
use super::store::Node;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Mutex, Weak};
use std::time::Instant;

/// Sessions of expired nodes adopted per renewal, at most (a few per node and second, so
/// that the live nodes share them).
pub const ADOPT_AT_ONCE: usize = 4;

/// How long this node may still serve: renewed by [`keep`].
pub struct Lease {
    pub node: Node,
    /// Until when the leases are this node's for sure; `None` before the first renewal.
    valid_until: Mutex<Option<Instant>>,
    /// Set once a lapse let the sessions go, cleared by the next renewal.
    lapsed: AtomicBool,
}

impl Lease {
    pub fn new(node: Node) -> Lease {
        Lease {
            node,
            valid_until: Mutex::new(None),
            lapsed: AtomicBool::new(false),
        }
    }

    /// Whether this node's leases are still its own (it may serve their sessions).
    pub fn serving(&self) -> bool {
        self.valid_until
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

/// Renews the leases of `registry`'s node until the registry is dropped; lets its sessions
/// go when a lapse makes them no longer surely its own.
pub fn keep(registry: Weak<Registry>) {
    loop {
        let Some(r) = registry.upgrade() else { return };
        let (Some(lease), Some(store)) = (r.lease.clone(), r.store.clone()) else {
            return;
        };
        let every = lease.node.renew_every;
        // Before renewing: a node that slept past its deadline (paused, starved) may have
        // lost its sessions meanwhile, even if the renewal below succeeds.
        lapse(&r, &lease);
        let sent = Instant::now();
        match store.renew(every) {
            Ok(()) => {
                lease.renewed(sent);
                if lease.lapsed.swap(false, Ordering::AcqRel) {
                    tracing::warn!("leases renewed again: sessions are taken back on request");
                }
                if let Err(e) = r.adopt_orphans(ADOPT_AT_ONCE) {
                    tracing::warn!(error = %e, "adopting the sessions of expired nodes failed");
                }
            }
            Err(e) => tracing::warn!(error = %e, "lease renewal failed"),
        }
        lapse(&r, &lease);
        drop((r, store));
        let spent = sent.elapsed();
        std::thread::sleep(every.saturating_sub(spent));
    }
}

/// Lets every session go, once per lapse, when the leases are no longer surely this node's.
fn lapse(r: &Registry, lease: &Lease) {
    if !lease.serving() && !lease.lapsed.swap(true, Ordering::AcqRel) {
        let n = r.release_all();
        tracing::error!(
            sessions = n,
            ttl_ms = lease.node.lease_ttl.as_millis() as u64,
            "leases not renewed in time: this node stops serving the sessions it held"
        );
    }
}

//! The lease thread: renews this node's leases every [`Node::renew_every`], adopts a few
//! sessions of expired nodes after each renewal, and lets every session go when a lapse
//! makes them no longer surely this node's (the rules are in `node_lease.rs`).
//!
//! Exists apart from the registry's file because it is the one part of the registry that
//! runs on its own clock, and apart from [`Lease`] so that the lease (which the registry
//! holds) depends on nothing of the registry: it is written as methods of [`Registry`],
//! which the registry starts without naming this file.
//!
//! [`Node::renew_every`]: crate::session::store::Node::renew_every

use super::node_lease::{Lease, ADOPT_AT_ONCE};
use super::registry::Registry;
use crate::session::store::Renewed;
use std::sync::atomic::Ordering;
use std::sync::Weak;
use std::time::Instant;

impl Registry {
    /// Renews the leases of `registry`'s node until the registry is dropped; lets its
    /// sessions go when a lapse makes them no longer surely its own.
    pub(super) fn keep_leases(registry: Weak<Registry>) {
        loop {
            let Some(r) = registry.upgrade() else { return };
            let (Some(lease), Some(store)) = (r.lease.clone(), r.store.clone()) else {
                return;
            };
            if lease.retired.load(Ordering::Acquire) {
                return;
            }
            let every = lease.node.renew_every;
            // Before renewing: a node that slept past its deadline (paused, starved) may have
            // lost its sessions meanwhile, even if the renewal below succeeds.
            r.lapse(&lease);
            let sent = Instant::now();
            match store.renew(every) {
                Ok(renewed) => {
                    if renewed == Renewed::AfterALapse {
                        // The leases had expired before this renewal reached the store (a
                        // pause after the check above): other nodes may hold sessions this
                        // one still has, so they are let go before it serves again.
                        r.lapse_now(&lease);
                    }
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
            r.lapse(&lease);
            drop((r, store));
            let spent = sent.elapsed();
            std::thread::sleep(every.saturating_sub(spent));
        }
    }

    /// This node stops (after a graceful shutdown finished its requests): it renews no
    /// more, lets every session go and expires its leases in the store now, so that the
    /// other nodes take its sessions on their next request (a planned restart moves them
    /// without waiting out the lease). A restart under the same node id starts at once.
    pub fn retire(&self) {
        let (Some(lease), Some(store)) = (&self.lease, &self.store) else {
            return;
        };
        lease.retired.store(true, Ordering::Release);
        let n = self.release_all();
        match store.retire() {
            Ok(()) => tracing::info!(
                sessions = n,
                "this node's leases expired: the other nodes take its sessions"
            ),
            Err(e) => {
                tracing::warn!(error = %e, "the leases could not be given up; they expire on their own")
            }
        }
    }

    /// Lets every session go, once per lapse, when the leases are no longer surely this
    /// node's.
    fn lapse(&self, lease: &Lease) {
        if !lease.serving() && !lease.lapsed.swap(true, Ordering::AcqRel) {
            let n = self.release_all();
            tracing::error!(
                sessions = n,
                ttl_ms = lease.node.lease_ttl.as_millis() as u64,
                "leases not renewed in time: this node stops serving the sessions it held"
            );
        }
    }

    /// Lets every session go now: the store says the leases lapsed before the renewal
    /// that just succeeded, whatever this node's clock said.
    fn lapse_now(&self, lease: &Lease) {
        let n = self.release_all();
        if n > 0 {
            lease.lapsed.store(true, Ordering::Release);
            tracing::error!(
                sessions = n,
                "the leases had expired in the store before this renewal reached it (a \
                 pause?): this node lets go the sessions it held, and takes them again on \
                 request"
            );
        }
    }
}

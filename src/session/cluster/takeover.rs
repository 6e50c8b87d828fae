//! Which node serves a session when several share one store: this one (now, after taking
//! it over from the store), another one whose lease is fresh, or none. Also the sessions
//! of expired nodes adopted here, and every session let go when this node's leases lapse.

use super::error::TakeoverError;
use super::handle::Handle;
use super::registry::{Registry, Whereabouts};
use crate::session::store::Located;
use std::sync::atomic::Ordering;
use std::sync::Arc;
use uuid::Uuid;

impl Registry {
    /// Whether this node holds session `id` (whoever owns it). With a shared store, a
    /// session whose last change could not be stored (a fenced commit: another node took
    /// it) is not held: [`Registry::locate`] lets it go and finds it again.
    pub fn holds(&self, id: Uuid) -> bool {
        self.sessions
            .read()
            .ok()
            .and_then(|m| m.get(&id).cloned())
            .is_some_and(|h| !(self.shared() && h.failed.load(Ordering::Acquire)))
    }

    /// Where session `id` is, for a request this node got: here (taken over from the store
    /// when its lease expired or named this node: snapshot plus log, as at start), on
    /// another node whose lease is fresh, or nowhere (also a stored session that cannot be
    /// recovered: reported once, as at start). Blocking (the store); an error when the
    /// store cannot say.
    ///
    /// `caller` is the asking tenant's owner key: a session of another tenant is
    /// `Unknown` (the handler's 404), found from its stored record before anything is
    /// taken over or redirected, so that no tenant can move another's session or learn
    /// where it is.
    pub fn locate(
        self: &Arc<Self>,
        id: Uuid,
        caller: Option<&str>,
    ) -> std::result::Result<Whereabouts, TakeoverError> {
        if self.holds(id) {
            return Ok(Whereabouts::Here);
        }
        let Some(store) = self.store.as_ref().filter(|_| self.shared()) else {
            return Ok(Whereabouts::Unknown);
        };
        let broken = |id| self.broken.lock().map(|b| b.contains(&id)).unwrap_or(false);
        if broken(id) {
            return Ok(Whereabouts::Unknown);
        }
        if store
            .owner(id)?
            .is_some_and(|owner| owner.as_deref() != caller)
        {
            return Ok(Whereabouts::Unknown); // another tenant's: neither taken nor redirected
        }
        let _one = self.taking.lock().map_err(|_| TakeoverError::Poisoned)?;
        if self.holds(id) {
            return Ok(Whereabouts::Here); // taken by the request before this one
        }
        // A failed session: what the store holds is the truth, found again below (taken
        // back from the store, or redirected to the node that fenced it).
        let failed = self.sessions.write().ok().and_then(|mut m| m.remove(&id));
        if let Some(h) = failed {
            h.let_go();
            tracing::warn!(session = %id, "a session whose change could not be stored is let go, and found again in the store");
        }
        if !self.serving() {
            return Err(TakeoverError::Lapsed);
        }
        // Within max_sessions, counting the sessions being built: held until it is in.
        let place = self.reserve(1);
        if place.n == 0 {
            return Err(TakeoverError::Full(self.limits.max_sessions));
        }
        match store.acquire(id)? {
            Located::Unknown => Ok(Whereabouts::Unknown),
            Located::Elsewhere { node, address } => Ok(Whereabouts::Elsewhere { node, address }),
            Located::Taken(st) => {
                let t = std::time::Instant::now();
                let replayed = match self.restore(*st) {
                    Ok(n) => n,
                    Err(why) => {
                        // As at start with --skip-broken: reported, left in the store.
                        tracing::error!(session = %id, reason = %why,
                            "stored session cannot be recovered");
                        return Ok(Whereabouts::Unknown);
                    }
                };
                tracing::info!(session = %id, replayed, ms = t.elapsed().as_millis() as u64,
                    "session taken over and recovered");
                Ok(Whereabouts::Here)
            }
        }
    }

    /// Takes over (at most `max`, and within `max_sessions`) sessions of nodes that have been expired for longer than
    /// a lease, which nobody asked for meanwhile, and serves them (a simulated world's clock
    /// runs again here). Returns how many were recovered.
    pub(in crate::session) fn adopt_orphans(
        self: &Arc<Self>,
        max: usize,
    ) -> std::result::Result<usize, TakeoverError> {
        let (Some(store), Some(lease)) = (&self.store, &self.lease) else {
            return Ok(0);
        };
        let _one = self.taking.lock().map_err(|_| TakeoverError::Poisoned)?;
        if !self.serving() {
            return Ok(0);
        }
        let places = self.reserve(max as u64);
        if places.n == 0 {
            return Ok(0);
        }
        let mut n = 0;
        for st in store.adopt(lease.node.lease_ttl, places.n as usize)? {
            let key = st.key.clone();
            match self.restore(st) {
                Ok(_) => {
                    n += 1;
                    tracing::info!(session = %key, "session of an expired node adopted");
                }
                Err(why) => {
                    tracing::error!(session = %key, reason = %why,
                        "stored session cannot be recovered");
                }
            }
        }
        Ok(n)
    }

    /// Lets every session go (this node's leases lapsed): they are served from here only
    /// after they are taken again. Returns how many there were.
    pub(in crate::session) fn release_all(&self) -> usize {
        let gone: Vec<Arc<Handle>> = match self.sessions.write() {
            Ok(mut m) => m.drain().map(|(_, h)| h).collect(),
            Err(_) => return 0,
        };
        for h in &gone {
            h.let_go();
        }
        gone.len()
    }
}

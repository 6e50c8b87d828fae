//! Places for sessions within `max_sessions`, counted while a session is being built.
//!
//! Exists because a session is checked against the limit before it is built (a create, a
//! takeover, an adoption) and only counted once it is in the registry's map: without a
//! count of the places being filled, creates racing each other, or a takeover racing
//! them, all passed the check and the node held more sessions than its limit. A [`Slots`]
//! holds its places from the check until it is dropped, after the sessions are in the map.

use std::sync::atomic::{AtomicU64, Ordering};

/// Places held for sessions being built; given back when dropped.
pub(super) struct Slots<'a> {
    pending: &'a AtomicU64,
    /// How many places are held.
    pub(super) n: u64,
}

impl Drop for Slots<'_> {
    fn drop(&mut self) {
        self.pending.fetch_sub(self.n, Ordering::AcqRel);
    }
}

/// Holds up to `want` places for sessions beyond the `held` ones (read after the pending
/// count, so that a session counted in neither is never missed), within `max`; 0 places
/// when the node is full.
pub(super) fn reserve<'a>(
    pending: &'a AtomicU64,
    held: impl Fn() -> u64,
    max: u64,
    want: u64,
) -> Slots<'a> {
    let mut cur = pending.load(Ordering::Acquire);
    loop {
        let room = max.saturating_sub(held().saturating_add(cur));
        let n = room.min(want);
        if n == 0 {
            return Slots { pending, n: 0 };
        }
        match pending.compare_exchange(cur, cur + n, Ordering::AcqRel, Ordering::Acquire) {
            Ok(_) => return Slots { pending, n },
            Err(now) => cur = now,
        }
    }
}

//! Why a stored session cannot be rebuilt (`recovery.rs`), and why this node cannot say
//! where a session is (`takeover.rs`). Their own file so that the registry can name them
//! without importing the files that add those methods to it.

use crate::session::protocol::SessionError;
use crate::session::store::{SnapshotCodecError, StoreError};

/// Why one stored session cannot be rebuilt from the store. Its text is what recovery
/// reports for the session ([`Recovery::broken`](super::registry::Recovery::broken)), and
/// the session is left in the store as it is: fixing it means fixing (or moving) the data,
/// or running a build that reads it.
#[derive(Debug, thiserror::Error)]
pub enum RebuildError {
    /// The session's creation record is not JSON of a [`Record`](crate::session::store::Record).
    #[error("its creation record does not decode: {0}")]
    Record(#[source] serde_json::Error),
    /// The creation request it was made from is refused by this build (its limits, its
    /// model, its validation).
    #[error("its creation request no longer builds: {0}")]
    Create(#[source] SessionError),
    #[error("its snapshot does not decode: {0}")]
    SnapshotDecode(#[source] SnapshotCodecError),
    /// The snapshot decodes but does not fit the session its record builds.
    #[error("its snapshot does not restore: {0}")]
    SnapshotRestore(#[source] SessionError),
    /// The log has a gap: entry `expected` comes next, `found` is the next one stored.
    #[error("log entry {expected} is missing (found {found})")]
    Gap { expected: u64, found: u64 },
    #[error("log entry {n} does not decode: {source}")]
    EntryDecode {
        n: u64,
        #[source]
        source: serde_json::Error,
    },
    /// Entry `n` is refused by the session as the entries before it rebuilt it.
    #[error("log entry {n} does not replay: {source}")]
    Replay {
        n: u64,
        #[source]
        source: SessionError,
    },
}

/// Why this node cannot say where a session is, or take over sessions of expired nodes;
/// answered 503 (the client retries, here or on another node).
#[derive(Debug, thiserror::Error)]
pub enum TakeoverError {
    /// A takeover panicked while holding the lock that runs them one at a time; this node
    /// takes no session over until it restarts.
    #[error("the takeover lock is poisoned")]
    Poisoned,
    /// This node did not renew its leases in time: it serves nothing until it does.
    #[error("this node's leases lapsed; it takes no session until it renews")]
    Lapsed,
    /// This node holds `max_sessions` sessions: it takes no more over.
    #[error(
        "this node holds {0} sessions, its limit (--max-sessions), and takes no more over; \
         send the request to another node"
    )]
    Full(u64),
    /// The store did not answer.
    #[error(transparent)]
    Store(#[from] StoreError),
}

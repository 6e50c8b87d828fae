//! Durability: every accepted change of a session is in the store before anyone hears of
//! it, and a restarted node (or another node of the cluster) rebuilds the session from it.
//!
//! - `rules`: [`Store`], the store's rules (records, the log, snapshots, recovery's view)
//!   over a [`Backend`];
//! - `backend`: the seam and its contract, where the store's location and this node are
//!   named ([`StoreAt`], [`Node`]);
//! - `group`: group commit, the appends of many sessions in one transaction;
//! - `embedded`: the default engine, two redb files ([`Redb`]);
//! - `postgres/`: the engine several nodes share, with its schema's migrations and its
//!   leases;
//! - `snapshotter` and `snapshot_codec`: snapshots written off the session's lock, and
//!   their bytes (every earlier layout still read).
//!
//! Below the cluster and above the protocol: nothing here names the registry or a handle.

mod backend;
mod embedded;
mod group;
mod postgres;
mod rules;
mod snapshot_codec;
mod snapshotter;
#[cfg(test)]
pub(in crate::session) mod test_db;

pub use backend::{
    Append, Backend, Fence, Node, NodeError, Renewed, StoreAt, StoreError, StoreUrlError, FORMAT,
    LEASE_TTL, RENEW_EVERY,
};
pub use embedded::Redb;
pub use rules::{owner_key, Entry, Located, Record, Store, Stored, SNAPSHOT_EVERY};
pub use snapshot_codec::SnapshotCodecError;
#[cfg(test)]
pub(in crate::session) use snapshotter::RETRY_AFTER;
pub(in crate::session) use snapshotter::{SnapshotSlot, Snapshotted, Snapshotter};

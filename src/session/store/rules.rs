//! Durable sessions: the store's rules, whatever engine keeps the bytes.
//!
//! Each session is its creation request, then a log of every accepted change (steps with
//! the joint action that was acknowledged, fleet and map changes, clock changes), and now
//! and then a snapshot of its state that replaces the log before it (compaction). Every
//! change is committed before its response goes out. Recovery loads the snapshot and
//! replays the log after it with the logged actions, so the world, the shared map, the
//! agents and goals come back exactly as acknowledged; plans are rebuilt at the next step
//! and the policy's recurrent state starts afresh (it is not stored).
//!
//! Snapshots are written by a background thread (`snapshotter.rs`), so that a large
//! snapshot never holds up another session's commit; a snapshot is written first and the
//! log before it dropped after: a crash in between leaves entries the snapshot already
//! covers, which recovery skips.
//!
//! [`Store`] holds the encodings and the rules; the bytes go to a [`Backend`]: the embedded
//! redb files ([`Redb`], `embedded.rs`, the default) or PostgreSQL (`postgres/`) with the
//! same contract.

use super::backend::{
    err, Acquired, Append, Backend, Fence, Node, RawStored, Renewed, StoreAt, StoreError,
};
use super::embedded::Redb;
use super::group::Group;
use super::postgres::Postgres;
use chs_api as api;
use serde::{Deserialize, Serialize};
use std::path::Path;
use uuid::Uuid;

/// A snapshot is taken every this many log entries.
pub const SNAPSHOT_EVERY: u64 = 256;

/// How a session was created (kept for as long as the session lives).
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct Record {
    pub id: Uuid,
    /// SHA-256 of the creating token (tokens themselves are never stored).
    pub owner: Option<String>,
    pub created_at: u64,
    pub serial: u64,
    pub create: api::CreateSession,
    /// The `Idempotency-Key` it was created with, if any.
    #[serde(default)]
    pub idempotency_key: Option<String>,
}

/// One accepted change.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(tag = "op", rename_all = "snake_case")]
pub enum Entry {
    Step {
        request: api::StepRequest,
        /// The joint action acknowledged, POGEMA indices, one per agent slot.
        actions: Vec<u8>,
        response: api::StepResponse,
    },
    AddAgents(api::AddAgents),
    RemoveAgent {
        agent: String,
    },
    SetGoal {
        agent: String,
        goal: api::Pos,
    },
    Cells(api::CellUpdates),
    Clock(api::Clock),
}

/// What the store holds of one session; the parts that failed to decode say why.
pub struct Stored {
    pub key: String,
    /// The fence this node holds it under ([`Fence`]).
    pub fence: Fence,
    pub record: Result<Record, serde_json::Error>,
    /// `(entries it covers, state)`.
    pub snapshot: Option<(u64, Vec<u8>)>,
    pub entries: Vec<(u64, Result<Entry, serde_json::Error>)>,
}

/// The durable sessions: encodings and rules over a [`Backend`].
pub struct Store {
    backend: Box<dyn Backend>,
    /// Appends waiting to share a commit.
    group: Group,
    /// Test hook: snapshot writes fail while set.
    #[cfg(test)]
    pub(in crate::session) fail_snapshots: std::sync::atomic::AtomicBool,
    /// Test hook: while non-zero, an append waits this many milliseconds and then fails.
    #[cfg(test)]
    pub(in crate::session) fail_appends_after_ms: std::sync::atomic::AtomicU64,
}

impl Store {
    /// Opens (or creates) the embedded store in `dir` ([`Redb::open`]).
    pub fn open(dir: &Path) -> Result<Store, StoreError> {
        Ok(Store::on(Box::new(Redb::open(dir)?)))
    }

    /// Opens the store `at` names: the embedded one in a directory, or a PostgreSQL
    /// database (connected, its schema migrated, `node` alive in it).
    pub fn open_at(at: &StoreAt, node: &Node) -> Result<Store, StoreError> {
        match at {
            StoreAt::Dir(dir) => Store::open(dir),
            StoreAt::Postgres(url) => Ok(Store::on(Box::new(Postgres::open(url, node)?))),
        }
    }

    /// A store over `backend`.
    pub fn on(backend: Box<dyn Backend>) -> Store {
        Store {
            backend,
            group: Group::default(),
            #[cfg(test)]
            fail_snapshots: std::sync::atomic::AtomicBool::new(false),
            #[cfg(test)]
            fail_appends_after_ms: std::sync::atomic::AtomicU64::new(0),
        }
    }

    /// Records a new session; returns the fence its writes name.
    pub fn create(&self, rec: &Record) -> Result<Fence, StoreError> {
        let bytes = serde_json::to_vec(rec).map_err(|e| err("encode")(&e))?;
        self.backend.create(&rec.id.to_string(), &bytes)
    }

    /// Appends entry number `n` of session `id` under `fence` (durable when this returns;
    /// refused when the session's lease moved past `fence`).
    pub fn append(&self, id: Uuid, n: u64, e: &Entry, fence: Fence) -> Result<(), StoreError> {
        #[cfg(test)]
        {
            let ms = self
                .fail_appends_after_ms
                .load(std::sync::atomic::Ordering::Relaxed);
            if ms > 0 {
                std::thread::sleep(std::time::Duration::from_millis(ms));
                return Err(StoreError("append failed (test hook)".into()));
            }
        }
        let a = Append {
            key: id.to_string(),
            n,
            bytes: serde_json::to_vec(e).map_err(|e| err("encode")(&e))?,
            fence,
        };
        if !self.backend.batches() {
            return self.backend.append(&a);
        }
        // Shared with the appends of other sessions that wait meanwhile (`group.rs`).
        self.group
            .append(a, |batch| self.backend.append_many(batch))
    }

    /// Stores a snapshot covering the first `upto` entries of session `id`, then drops
    /// those entries from the log. A snapshot older than the stored one is not written.
    pub fn snapshot(
        &self,
        id: Uuid,
        upto: u64,
        state: &[u8],
        fence: Fence,
    ) -> Result<(), StoreError> {
        #[cfg(test)]
        if self
            .fail_snapshots
            .load(std::sync::atomic::Ordering::Relaxed)
        {
            return Err(StoreError("snapshot write failed (test hook)".into()));
        }
        self.backend.snapshot(&id.to_string(), upto, state, fence)
    }

    /// Forgets a session (held under `fence`).
    pub fn delete(&self, id: Uuid, fence: Fence) -> Result<(), StoreError> {
        self.backend.delete(&id.to_string(), fence)
    }

    /// Gives up the lease on a session this node took under `fence` but cannot serve
    /// ([`Backend::release`]).
    pub fn release(&self, key: &str, fence: Fence) -> Result<(), StoreError> {
        self.backend.release(key, fence)
    }

    /// Every stored session, for recovery. Fails only when the store itself cannot be read;
    /// a session whose parts do not decode comes back with the reason.
    pub fn load(&self) -> Result<Vec<Stored>, StoreError> {
        Ok(self.backend.load()?.into_iter().map(decode).collect())
    }

    /// Whether other nodes share this store ([`Backend::shared`]).
    pub fn shared(&self) -> bool {
        self.backend.shared()
    }

    /// Renews this node's leases within `deadline` ([`Backend::renew`]).
    /// Expires this node's leases now ([`Backend::retire`]).
    pub fn retire(&self) -> Result<(), StoreError> {
        self.backend.retire()
    }

    pub fn renew(&self, deadline: std::time::Duration) -> Result<Renewed, StoreError> {
        self.backend.renew(deadline)
    }

    /// The owner key of stored session `id` (`None`: no such session, or a record that
    /// does not decode, which recovery reports), read without taking it over.
    pub fn owner(&self, id: Uuid) -> Result<Option<Option<String>>, StoreError> {
        Ok(self
            .backend
            .record(&id.to_string())?
            .and_then(|bytes| serde_json::from_slice::<Record>(&bytes).ok())
            .map(|r| r.owner))
    }

    /// Finds or takes over session `id` ([`Backend::acquire`]), decoded like [`Store::load`].
    pub fn acquire(&self, id: Uuid) -> Result<Located, StoreError> {
        Ok(match self.backend.acquire(&id.to_string())? {
            Acquired::Unknown => Located::Unknown,
            Acquired::Elsewhere { node, address } => Located::Elsewhere { node, address },
            Acquired::Taken(raw) => Located::Taken(Box::new(decode(raw))),
        })
    }
}

impl Store {
    /// Adopts sessions of long-expired nodes ([`Backend::adopt`]), decoded.
    pub fn adopt(&self, grace: std::time::Duration, max: usize) -> Result<Vec<Stored>, StoreError> {
        Ok(self
            .backend
            .adopt(grace, max)?
            .into_iter()
            .map(decode)
            .collect())
    }
}

/// What [`Store::acquire`] found.
pub enum Located {
    Unknown,
    /// Held by `node`, its lease fresh; reached at `address` when it advertises one.
    Elsewhere {
        node: String,
        address: Option<String>,
    },
    /// Taken over by this node: the session as stored, to recover.
    Taken(Box<Stored>),
}

fn decode(raw: RawStored) -> Stored {
    Stored {
        fence: raw.fence,
        record: serde_json::from_slice::<Record>(&raw.record),
        snapshot: raw.snapshot,
        entries: raw
            .entries
            .into_iter()
            .map(|(n, b)| (n, serde_json::from_slice::<Entry>(&b)))
            .collect(),
        key: raw.key,
    }
}

/// The owner key stored for a token: its SHA-256, hex.
pub fn owner_key(token: &str) -> String {
    use sha2::Digest;
    let d = sha2::Sha256::digest(token.as_bytes());
    d.iter().map(|b| format!("{b:02x}")).collect()
}

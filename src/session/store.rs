//! Durable sessions: an embedded, crash-safe store (redb) under the data directory.
//!
//! Each session is its creation request, then a log of every accepted change (steps with
//! the joint action that was acknowledged, fleet and map changes, clock changes), and now
//! and then a snapshot of its state that replaces the log before it (compaction). Every
//! change is committed (fsync) before its response goes out. Recovery loads the snapshot
//! and replays the log after it with the logged actions, so the world, the shared map,
//! the agents and goals come back exactly as acknowledged; plans are rebuilt at the next
//! step and the policy's recurrent state starts afresh (it is not stored).
//!
//! Two files: `chs.redb` holds the records and the log, the only thing a step waits for;
//! `snapshots.redb` holds the snapshots, written by a background thread
//! ([`super::snapshots`]), so that a large snapshot never holds up another session's
//! commit (redb has one writer per file). A snapshot is written first and the log before
//! it dropped after, in `chs.redb`: a crash in between leaves entries the snapshot already
//! covers, which recovery skips.
//!
//! [`Store`] holds the encodings and the rules; the bytes go to a [`Backend`]: [`Redb`] here
//! (the default), or PostgreSQL ([`super::postgres`]) with the same contract.

use super::backend::{Acquired, RawStored};
pub use super::backend::{Backend, Node, StoreAt, StoreError, LEASE_TTL, RENEW_EVERY};
use chs_api as api;
use redb::{Database, ReadableTable, ReadableTableMetadata, TableDefinition};
use serde::{Deserialize, Serialize};
use std::path::Path;
use uuid::Uuid;

const SESSIONS: TableDefinition<&str, &[u8]> = TableDefinition::new("sessions");
const LOG: TableDefinition<(&str, u64), &[u8]> = TableDefinition::new("log");
const SNAPSHOTS: TableDefinition<&str, &[u8]> = TableDefinition::new("snapshots");
const META: TableDefinition<&str, u64> = TableDefinition::new("meta");

/// The layout and encodings this build writes and reads. Format 1 (before the version was
/// recorded) kept snapshots in `chs.redb` in another encoding.
pub const FORMAT: u64 = 2;

/// A snapshot is taken every this many log entries.
pub const SNAPSHOT_EVERY: u64 = 256;

fn err(what: &str) -> impl Fn(&dyn std::fmt::Display) -> StoreError + '_ {
    move |e| StoreError(format!("{what}: {e}"))
}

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
    pub record: Result<Record, String>,
    /// `(entries it covers, state)`.
    pub snapshot: Option<(u64, Vec<u8>)>,
    pub entries: Vec<(u64, Result<Entry, String>)>,
}

/// The durable sessions: encodings and rules over a [`Backend`].
pub struct Store {
    backend: Box<dyn Backend>,
    /// Appends waiting to share a commit.
    group: super::group::Group,
    /// Test hook: snapshot writes fail while set.
    #[cfg(test)]
    pub(super) fail_snapshots: std::sync::atomic::AtomicBool,
    /// Test hook: while non-zero, an append waits this many milliseconds and then fails.
    #[cfg(test)]
    pub(super) fail_appends_after_ms: std::sync::atomic::AtomicU64,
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
            StoreAt::Postgres(url) => Ok(Store::on(Box::new(super::postgres::Postgres::open(
                url, node,
            )?))),
        }
    }

    /// A store over `backend`.
    pub fn on(backend: Box<dyn Backend>) -> Store {
        Store {
            backend,
            group: super::group::Group::default(),
            #[cfg(test)]
            fail_snapshots: std::sync::atomic::AtomicBool::new(false),
            #[cfg(test)]
            fail_appends_after_ms: std::sync::atomic::AtomicU64::new(0),
        }
    }

    /// Records a new session.
    pub fn create(&self, rec: &Record) -> Result<(), StoreError> {
        let bytes = serde_json::to_vec(rec).map_err(|e| err("encode")(&e))?;
        self.backend.create(&rec.id.to_string(), &bytes)
    }

    /// Appends entry number `n` of session `id` (durable when this returns).
    pub fn append(&self, id: Uuid, n: u64, e: &Entry) -> Result<(), StoreError> {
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
        let bytes = serde_json::to_vec(e).map_err(|e| err("encode")(&e))?;
        // Shared with the appends of other sessions that wait meanwhile (`group.rs`).
        self.group.append((id.to_string(), n, bytes), |batch| {
            self.backend.append_many(batch)
        })
    }

    /// Stores a snapshot covering the first `upto` entries of session `id`, then drops
    /// those entries from the log. A snapshot older than the stored one is not written.
    pub fn snapshot(&self, id: Uuid, upto: u64, state: &[u8]) -> Result<(), StoreError> {
        #[cfg(test)]
        if self
            .fail_snapshots
            .load(std::sync::atomic::Ordering::Relaxed)
        {
            return Err(StoreError("snapshot write failed (test hook)".into()));
        }
        self.backend.snapshot(&id.to_string(), upto, state)
    }

    /// Forgets a session.
    pub fn delete(&self, id: Uuid) -> Result<(), StoreError> {
        self.backend.delete(&id.to_string())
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
    pub fn renew(&self, deadline: std::time::Duration) -> Result<(), StoreError> {
        self.backend.renew(deadline)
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
        record: serde_json::from_slice::<Record>(&raw.record)
            .map_err(|e| format!("its creation record does not decode: {e}")),
        snapshot: raw.snapshot,
        entries: raw
            .entries
            .into_iter()
            .map(|(n, b)| {
                (
                    n,
                    serde_json::from_slice::<Entry>(&b)
                        .map_err(|e| format!("log entry {n} does not decode: {e}")),
                )
            })
            .collect(),
        key: raw.key,
    }
}

/// The embedded store: two redb files in the data directory.
pub struct Redb {
    /// Records and log (`chs.redb`).
    db: Database,
    /// Snapshots (`snapshots.redb`).
    snaps: Database,
}

impl Redb {
    /// Opens (or creates) `dir/chs.redb` and `dir/snapshots.redb`. A store written in
    /// another format is refused with the format it has.
    pub fn open(dir: &Path) -> Result<Redb, StoreError> {
        std::fs::create_dir_all(dir).map_err(|e| {
            StoreError(format!(
                "cannot create the data directory {}: {e}",
                dir.display()
            ))
        })?;
        let open = |name: &str| {
            let path = dir.join(name);
            Database::create(&path)
                .map_err(|e| StoreError(format!("cannot open the store {}: {e}", path.display())))
        };
        let db = open("chs.redb")?;
        let snaps = open("snapshots.redb")?;
        let tx = db.begin_write().map_err(|e| err("store")(&e))?;
        {
            let sessions = tx.open_table(SESSIONS).map_err(|e| err("store")(&e))?;
            tx.open_table(LOG).map_err(|e| err("store")(&e))?;
            let mut meta = tx.open_table(META).map_err(|e| err("store")(&e))?;
            let found = meta
                .get("format")
                .map_err(|e| err("store")(&e))?
                .map(|v| v.value());
            let empty = sessions.is_empty().map_err(|e| err("store")(&e))?;
            match found {
                Some(FORMAT) => {}
                None if empty => {
                    meta.insert("format", FORMAT)
                        .map_err(|e| err("store")(&e))?;
                }
                other => {
                    return Err(StoreError(format!(
                        "the store in {} has format {}, and this chs reads format {FORMAT}: \
                         serve it with the chs that wrote it, or start on another data \
                         directory",
                        dir.display(),
                        other.unwrap_or(1)
                    )))
                }
            }
        }
        tx.commit().map_err(|e| err("store")(&e))?;
        let tx = snaps.begin_write().map_err(|e| err("snapshots")(&e))?;
        tx.open_table(SNAPSHOTS).map_err(|e| err("snapshots")(&e))?;
        tx.commit().map_err(|e| err("snapshots")(&e))?;
        Ok(Redb { db, snaps })
    }

    fn drop_snapshots(&self, keys: &[String]) -> Result<(), StoreError> {
        let tx = self.snaps.begin_write().map_err(|e| err("snapshots")(&e))?;
        {
            let mut t = tx.open_table(SNAPSHOTS).map_err(|e| err("snapshots")(&e))?;
            for k in keys {
                t.remove(k.as_str()).map_err(|e| err("snapshots")(&e))?;
            }
        }
        tx.commit().map_err(|e| err("commit snapshot")(&e))
    }
}

impl Backend for Redb {
    fn create(&self, key: &str, bytes: &[u8]) -> Result<(), StoreError> {
        let tx = self.db.begin_write().map_err(|e| err("store")(&e))?;
        {
            let mut t = tx.open_table(SESSIONS).map_err(|e| err("store")(&e))?;
            t.insert(key, bytes).map_err(|e| err("store")(&e))?;
        }
        tx.commit().map_err(|e| err("commit")(&e))
    }

    fn append(&self, key: &str, n: u64, bytes: &[u8]) -> Result<(), StoreError> {
        self.append_many(&[(key.to_string(), n, bytes.to_vec())])
    }

    /// One transaction (one fsync) for the whole batch.
    fn append_many(&self, entries: &[(String, u64, Vec<u8>)]) -> Result<(), StoreError> {
        let tx = self.db.begin_write().map_err(|e| err("store")(&e))?;
        {
            let mut t = tx.open_table(LOG).map_err(|e| err("store")(&e))?;
            for (key, n, bytes) in entries {
                t.insert((key.as_str(), *n), bytes.as_slice())
                    .map_err(|e| err("store")(&e))?;
            }
        }
        tx.commit().map_err(|e| err("commit")(&e))
    }

    /// The snapshot first (`snapshots.redb`), the log entries it covers dropped after.
    fn snapshot(&self, key: &str, upto: u64, state: &[u8]) -> Result<(), StoreError> {
        let mut value = upto.to_le_bytes().to_vec();
        value.extend_from_slice(state);
        let tx = self.snaps.begin_write().map_err(|e| err("snapshots")(&e))?;
        {
            let mut s = tx.open_table(SNAPSHOTS).map_err(|e| err("snapshots")(&e))?;
            let stored = s.get(key).map_err(|e| err("snapshots")(&e))?.and_then(|v| {
                v.value()
                    .get(..8)
                    .map(|b| u64::from_le_bytes(b.try_into().unwrap_or([0; 8])))
            });
            if stored.is_some_and(|n| n >= upto) {
                return Ok(());
            }
            s.insert(key, value.as_slice())
                .map_err(|e| err("snapshots")(&e))?;
        }
        tx.commit().map_err(|e| err("commit snapshot")(&e))?;
        let tx = self.db.begin_write().map_err(|e| err("store")(&e))?;
        {
            let mut l = tx.open_table(LOG).map_err(|e| err("store")(&e))?;
            l.retain_in((key, 0)..(key, upto), |_, _| false)
                .map_err(|e| err("store")(&e))?;
        }
        tx.commit().map_err(|e| err("commit")(&e))
    }

    /// Its record and log first (then it is gone for recovery), its snapshot after (one
    /// left behind by a crash in between is dropped at the next load).
    fn delete(&self, key: &str) -> Result<(), StoreError> {
        let tx = self.db.begin_write().map_err(|e| err("store")(&e))?;
        {
            tx.open_table(SESSIONS)
                .and_then(|mut t| t.remove(key).map(|_| ()).map_err(Into::into))
                .map_err(|e| err("store")(&e))?;
            let mut l = tx.open_table(LOG).map_err(|e| err("store")(&e))?;
            l.retain_in((key, 0)..=(key, u64::MAX), |_, _| false)
                .map_err(|e| err("store")(&e))?;
        }
        tx.commit().map_err(|e| err("commit")(&e))?;
        self.drop_snapshots(&[key.to_string()])
    }

    fn load(&self) -> Result<Vec<RawStored>, StoreError> {
        let tx = self.db.begin_read().map_err(|e| err("store")(&e))?;
        let sessions = tx.open_table(SESSIONS).map_err(|e| err("store")(&e))?;
        let log = tx.open_table(LOG).map_err(|e| err("store")(&e))?;
        let stx = self.snaps.begin_read().map_err(|e| err("snapshots")(&e))?;
        let snaps = stx
            .open_table(SNAPSHOTS)
            .map_err(|e| err("snapshots")(&e))?;
        let mut out = Vec::new();
        for row in sessions.iter().map_err(|e| err("store")(&e))? {
            let (k, v) = row.map_err(|e| err("store")(&e))?;
            let key = k.value().to_string();
            let record = v.value().to_vec();
            let snapshot = match snaps.get(key.as_str()).map_err(|e| err("store")(&e))? {
                Some(v) => {
                    let b = v.value();
                    if b.len() < 8 {
                        Some((u64::MAX, Vec::new()))
                    } else {
                        let upto = u64::from_le_bytes(b[..8].try_into().unwrap_or([0xff; 8]));
                        Some((upto, b[8..].to_vec()))
                    }
                }
                None => None,
            };
            let mut entries = Vec::new();
            for row in log
                .range((key.as_str(), 0)..=(key.as_str(), u64::MAX))
                .map_err(|e| err("store")(&e))?
            {
                let (k, v) = row.map_err(|e| err("store")(&e))?;
                entries.push((k.value().1, v.value().to_vec()));
            }
            out.push(RawStored {
                key,
                record,
                snapshot,
                entries,
            });
        }
        // Snapshots of sessions deleted by a delete that a crash cut short.
        let mut orphans = Vec::new();
        for row in snaps.iter().map_err(|e| err("snapshots")(&e))? {
            let (k, _) = row.map_err(|e| err("snapshots")(&e))?;
            let k = k.value().to_string();
            if !out.iter().any(|s| s.key == k) {
                orphans.push(k);
            }
        }
        drop((snaps, stx));
        if !orphans.is_empty() {
            self.drop_snapshots(&orphans)?;
        }
        Ok(out)
    }
}

/// The owner key stored for a token: its SHA-256, hex.
pub fn owner_key(token: &str) -> String {
    use sha2::Digest;
    let d = sha2::Sha256::digest(token.as_bytes());
    d.iter().map(|b| format!("{b:02x}")).collect()
}

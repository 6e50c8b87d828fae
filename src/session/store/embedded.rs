//! The embedded engine: a store's bytes in two redb files under the data directory, the
//! default for a single node.
//!
//! Two files: `chs.redb` holds the records and the log, the only thing a step waits for;
//! `snapshots.redb` holds the snapshots, written by the snapshot thread, so that a large
//! snapshot never holds up another session's commit (redb has one writer per file). Every
//! commit is an fsync; opening syncs the directory too, so that the files' names survive a
//! power loss (`tests/crash.rs`' power-loss test fails without it).
//!
//! Exists apart from the store's rules (`rules.rs`) because it is one engine behind the
//! [`Backend`] seam, as PostgreSQL (`postgres/`) is the other.

use super::backend::{err, Append, Backend, Fence, RawStored, StoreError, FORMAT};
use redb::{Database, ReadableTable, ReadableTableMetadata, TableDefinition};
use std::path::Path;

const SESSIONS: TableDefinition<&str, &[u8]> = TableDefinition::new("sessions");
const LOG: TableDefinition<(&str, u64), &[u8]> = TableDefinition::new("log");
const SNAPSHOTS: TableDefinition<&str, &[u8]> = TableDefinition::new("snapshots");
const META: TableDefinition<&str, u64> = TableDefinition::new("meta");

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
        let existed = dir.is_dir();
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
        // The files' names are durable only once their directory is synced (a file's own
        // fsync does not promise its name), and so is the directory's when it was made here.
        sync_dir(dir)?;
        if !existed {
            sync_dir(
                dir.parent()
                    .filter(|p| !p.as_os_str().is_empty())
                    .unwrap_or(Path::new(".")),
            )?;
        }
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

/// fsync of a directory: the names in it are on the disk.
fn sync_dir(dir: &Path) -> Result<(), StoreError> {
    std::fs::File::open(dir)
        .and_then(|d| d.sync_all())
        .map_err(|e| StoreError(format!("cannot sync the directory {}: {e}", dir.display())))
}

impl Backend for Redb {
    fn create(&self, key: &str, bytes: &[u8]) -> Result<Fence, StoreError> {
        let tx = self.db.begin_write().map_err(|e| err("store")(&e))?;
        {
            let mut t = tx.open_table(SESSIONS).map_err(|e| err("store")(&e))?;
            t.insert(key, bytes).map_err(|e| err("store")(&e))?;
        }
        tx.commit().map_err(|e| err("commit")(&e))?;
        Ok(Fence::default())
    }

    fn append(&self, a: &Append) -> Result<(), StoreError> {
        self.append_many(std::slice::from_ref(a))
    }

    fn batches(&self) -> bool {
        true
    }

    /// One transaction (one fsync) for the whole batch.
    fn append_many(&self, entries: &[Append]) -> Result<(), StoreError> {
        let tx = self.db.begin_write().map_err(|e| err("store")(&e))?;
        {
            let mut t = tx.open_table(LOG).map_err(|e| err("store")(&e))?;
            for a in entries {
                t.insert((a.key.as_str(), a.n), a.bytes.as_slice())
                    .map_err(|e| err("store")(&e))?;
            }
        }
        tx.commit().map_err(|e| err("commit")(&e))
    }

    /// The snapshot first (`snapshots.redb`), the log entries it covers dropped after.
    fn snapshot(&self, key: &str, upto: u64, state: &[u8], _: Fence) -> Result<(), StoreError> {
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
    fn delete(&self, key: &str, _: Fence) -> Result<(), StoreError> {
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
                fence: Fence::default(),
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

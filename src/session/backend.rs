//! Where a store keeps its bytes: the seam between the durability rules ([`super::store`],
//! which encodes records, entries and snapshots and decides nothing about disks) and the
//! engines that make them durable: the embedded redb files (the default, one node) and
//! PostgreSQL (`--store postgres://...`, [`super::postgres`], for several nodes).
//!
//! Every backend keeps the same contract, the one the session's commit relies on:
//!
//! - `create` and `append` return only once what they wrote is committed (it survives a
//!   `kill -9` of this process, and of the machine where the engine promises that);
//! - `snapshot` writes a snapshot covering the first `upto` entries and drops those entries
//!   from the log; a snapshot older than the stored one is not written; a crash half-way
//!   leaves entries the snapshot covers, which recovery skips;
//! - `delete` forgets a session so that recovery no longer sees it;
//! - `load` returns every stored session with its bytes as they are: nothing that fails to
//!   decode is dropped here (decoding, and reporting what does not decode, is the store's).

use std::path::PathBuf;

/// A store that cannot be read or written.
#[derive(Debug, thiserror::Error)]
#[error("{0}")]
pub struct StoreError(pub String);

/// Where the sessions are stored, as the command line names it.
#[derive(Clone, Debug, PartialEq, Eq)]
pub enum StoreAt {
    /// The embedded redb store in this directory (`chs.redb`, `snapshots.redb`).
    Dir(PathBuf),
    /// A PostgreSQL database, by its connection URL (`postgres://user:pass@host:port/db`).
    Postgres(String),
}

impl StoreAt {
    /// Reads `--store`: a `postgres://` or `postgresql://` URL. Anything else is refused
    /// with what is accepted (the data directory has its own flag).
    pub fn parse_url(url: &str) -> Result<StoreAt, String> {
        let url = url.trim();
        if url.starts_with("postgres://") || url.starts_with("postgresql://") {
            url.parse::<tokio_postgres::Config>()
                .map_err(|e| format!("--store {}: not a valid PostgreSQL URL: {e}", redact(url)))?;
            Ok(StoreAt::Postgres(url.to_string()))
        } else {
            Err(format!(
                "--store {:?}: expected a PostgreSQL URL (postgres://user:password@host:5432/db); \
                 for the embedded store use --data-dir",
                redact(url)
            ))
        }
    }

    /// What to call it in logs and errors (a password in a URL is never shown).
    pub fn describe(&self) -> String {
        match self {
            StoreAt::Dir(d) => d.display().to_string(),
            StoreAt::Postgres(url) => redact(url),
        }
    }
}

/// `url` with the password of its user part replaced by `***`.
pub fn redact(url: &str) -> String {
    let Some((scheme, rest)) = url.split_once("://") else {
        return url.to_string();
    };
    let (auth, host) = match rest.rsplit_once('@') {
        Some((a, h)) => (a, h),
        None => return url.to_string(),
    };
    match auth.split_once(':') {
        Some((user, _)) => format!("{scheme}://{user}:***@{host}"),
        None => url.to_string(),
    }
}

/// One stored session as its bytes.
pub struct RawStored {
    pub key: String,
    pub record: Vec<u8>,
    /// `(entries it covers, state)`.
    pub snapshot: Option<(u64, Vec<u8>)>,
    /// The log, in entry order.
    pub entries: Vec<(u64, Vec<u8>)>,
}

/// An engine that keeps a store's bytes, with the contract in this module's doc.
pub trait Backend: Send + Sync {
    fn create(&self, key: &str, record: &[u8]) -> Result<(), StoreError>;
    fn append(&self, key: &str, n: u64, entry: &[u8]) -> Result<(), StoreError>;
    /// Appends several entries (of different sessions), in one commit where the engine can
    /// (redb: all or none). The default appends them one by one, for an engine whose own
    /// commits are cheap: an error there may leave the earlier ones stored, and every entry
    /// of the batch is then answered with it (their sessions refuse changes until a restart
    /// recovers what was stored, which a retried step then finds).
    fn append_many(&self, entries: &[(String, u64, Vec<u8>)]) -> Result<(), StoreError> {
        for (key, n, bytes) in entries {
            self.append(key, *n, bytes)?;
        }
        Ok(())
    }
    fn snapshot(&self, key: &str, upto: u64, state: &[u8]) -> Result<(), StoreError>;
    fn delete(&self, key: &str) -> Result<(), StoreError>;
    fn load(&self) -> Result<Vec<RawStored>, StoreError>;
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn urls_are_checked_and_passwords_never_shown() {
        let at = StoreAt::parse_url("postgres://chs:s3cret@db:5432/chs").unwrap();
        assert_eq!(at.describe(), "postgres://chs:***@db:5432/chs");
        assert!(StoreAt::parse_url("postgresql://localhost/chs").is_ok());
        let e = StoreAt::parse_url("mysql://u:s3cret@h/db").unwrap_err();
        assert!(
            e.contains("expected a PostgreSQL URL") && !e.contains("s3cret"),
            "{e}"
        );
        let e = StoreAt::parse_url("postgres://u:s3cret@h:notaport/db").unwrap_err();
        assert!(
            e.contains("not a valid PostgreSQL URL") && !e.contains("s3cret"),
            "{e}"
        );
    }
}

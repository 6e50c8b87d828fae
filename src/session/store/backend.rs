//! Where a store keeps its bytes: the seam between the durability rules (`rules.rs`,
//! which encodes records, entries and snapshots and decides nothing about disks) and the
//! engines that make them durable: the embedded redb files (the default, one node) and
//! PostgreSQL (`--store postgres://...`, `postgres/`, for several nodes).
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
//!
//! A store shared by several nodes (PostgreSQL) also keeps leases: `renew` keeps this node's
//! alive, and `acquire` finds, or takes over, a session another node held. The embedded
//! store has one node, which loads everything at start: nothing to renew or acquire.

use std::path::PathBuf;
use std::time::Duration;

/// A store that cannot be read or written.
#[derive(Debug, thiserror::Error)]
#[error("{0}")]
pub struct StoreError(pub String);

/// The layout and encodings this build writes and reads. Format 1 (before the version was
/// recorded) kept snapshots in `chs.redb` in another encoding.
pub const FORMAT: u64 = 2;

/// A [`StoreError`] naming `what` failed, from any error (`map_err(|e| err("store")(&e))`).
pub(super) fn err(what: &str) -> impl Fn(&dyn std::fmt::Display) -> StoreError + '_ {
    move |e| StoreError(format!("{what}: {e}"))
}

/// Why `--store` names no store this build can open ([`StoreAt::parse_url`]). The URL is
/// kept with its password redacted.
#[derive(Debug, thiserror::Error)]
pub enum StoreUrlError {
    /// A `postgres://` URL that the PostgreSQL client cannot read.
    #[error("--store {url}: not a valid PostgreSQL URL: {source}")]
    Invalid {
        url: String,
        #[source]
        source: tokio_postgres::Error,
    },
    /// Not a PostgreSQL URL at all.
    #[error(
        "--store {url:?}: expected a PostgreSQL URL (postgres://user:password@host:5432/db); \
         for the embedded store use --data-dir"
    )]
    NotPostgres { url: String },
}

/// Why a [`Node`]'s settings cannot serve ([`Node::check`]), by the flag to change.
#[derive(Debug, thiserror::Error)]
pub enum NodeError {
    #[error("--node-id: empty")]
    EmptyId,
    #[error("--lease-ttl-ms and --renew-ms must be positive")]
    ZeroTiming,
    /// Renewals too rare for the lease: one late renewal would lose it.
    #[error(
        "--renew-ms {renew_ms} must be at most a third of --lease-ttl-ms {lease_ttl_ms}: a \
         lease must survive a late renewal"
    )]
    RenewTooRare { renew_ms: u128, lease_ttl_ms: u128 },
    /// An address other nodes cannot redirect clients to.
    #[error(
        "--advertise {address:?}: expected a base URL such as http://10.0.0.5:8080 (scheme, \
         host and port, no path)"
    )]
    Advertise { address: String },
}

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
    pub fn parse_url(url: &str) -> Result<StoreAt, StoreUrlError> {
        let url = url.trim();
        if url.starts_with("postgres://") || url.starts_with("postgresql://") {
            url.parse::<tokio_postgres::Config>()
                .map_err(|source| StoreUrlError::Invalid {
                    url: redact(url),
                    source,
                })?;
            Ok(StoreAt::Postgres(url.to_string()))
        } else {
            Err(StoreUrlError::NotPostgres { url: redact(url) })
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

/// This node, as the other nodes sharing its store see it.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct Node {
    /// Stable across restarts: a node that comes back under the same id takes back, at
    /// start, the leases that still name it (without waiting for them to expire).
    pub id: String,
    /// Where clients reach this node (`http://host:port`), for redirects to it; `None`:
    /// it advertises none, and a session it holds cannot be redirected to.
    pub advertise: Option<String>,
    /// How long a renewal keeps this node's leases: another node may take them over once
    /// this much time has passed since the last renewal (by the database's clock).
    pub lease_ttl: Duration,
    /// How often this node renews.
    pub renew_every: Duration,
}

/// [`Node::lease_ttl`]'s default.
pub const LEASE_TTL: Duration = Duration::from_secs(3);
/// [`Node::renew_every`]'s default.
pub const RENEW_EVERY: Duration = Duration::from_secs(1);

impl Default for Node {
    /// Named after the host (a container's hostname in compose), no address, the default
    /// lease timing.
    fn default() -> Node {
        let host = std::env::var("HOSTNAME")
            .ok()
            .or_else(|| std::fs::read_to_string("/etc/hostname").ok())
            .map(|h| h.trim().to_string())
            .filter(|h| !h.is_empty())
            .unwrap_or_else(|| "chs".into());
        Node {
            id: host,
            advertise: None,
            lease_ttl: LEASE_TTL,
            renew_every: RENEW_EVERY,
        }
    }
}

impl Node {
    /// Checks the timing: renewals must come well within the lease (at most a third of it,
    /// so that one late renewal does not lose it), and neither may be zero.
    pub fn check(&self) -> Result<(), NodeError> {
        if self.id.trim().is_empty() {
            return Err(NodeError::EmptyId);
        }
        if self.renew_every.is_zero() || self.lease_ttl.is_zero() {
            return Err(NodeError::ZeroTiming);
        }
        if self.renew_every * 3 > self.lease_ttl {
            return Err(NodeError::RenewTooRare {
                renew_ms: self.renew_every.as_millis(),
                lease_ttl_ms: self.lease_ttl.as_millis(),
            });
        }
        if let Some(a) = &self.advertise {
            let rest = a
                .strip_prefix("http://")
                .or_else(|| a.strip_prefix("https://"))
                .unwrap_or("");
            if rest.is_empty() || rest.contains('/') || rest.contains(char::is_whitespace) {
                return Err(NodeError::Advertise { address: a.clone() });
            }
        }
        Ok(())
    }
}

/// What a renewal found of this node's leases before it.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Renewed {
    /// They were still fresh: nobody could have taken a session of this node meanwhile.
    Continuously,
    /// They had expired (or this process never renewed before): other nodes may have
    /// taken its sessions, so none held from before may be served without being taken
    /// again, however fresh the lease is now.
    AfterALapse,
}

/// What a node found of a session it does not hold.
pub enum Acquired {
    /// The store has no such session.
    Unknown,
    /// Another node holds it, its lease fresh: that node and where it is reached.
    Elsewhere {
        node: String,
        address: Option<String>,
    },
    /// Its lease had expired (or named this node): taken (epoch + 1), and the session as
    /// stored once the takeover committed.
    Taken(RawStored),
}

/// The lease epoch under which a node holds a session (the PostgreSQL store's fencing
/// token). Every write names the fence of the handle that makes it, not the one the node
/// holds now: a handle from before the node let the session go and took it back (a
/// WebSocket, a request that waited) commits nothing under the new epoch. The embedded
/// store has one node, and every session has fence 0 there.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct Fence(pub i64);

/// One log entry to append: session key, entry number, bytes, and the fence it is written
/// under.
#[derive(Clone, Debug)]
pub struct Append {
    pub key: String,
    pub n: u64,
    pub bytes: Vec<u8>,
    pub fence: Fence,
}

/// One stored session as its bytes.
pub struct RawStored {
    pub key: String,
    /// The fence this node holds it under (taken at start, on a takeover or an adoption).
    pub fence: Fence,
    pub record: Vec<u8>,
    /// `(entries it covers, state)`.
    pub snapshot: Option<(u64, Vec<u8>)>,
    /// The log, in entry order.
    pub entries: Vec<(u64, Vec<u8>)>,
}

/// An engine that keeps a store's bytes, with the contract in this module's doc.
pub trait Backend: Send + Sync {
    /// Records a new session; returns the fence its creator holds it under.
    fn create(&self, key: &str, record: &[u8]) -> Result<Fence, StoreError>;
    /// Appends one entry under `a.fence` (refused, writing nothing, when the fence moved).
    fn append(&self, a: &Append) -> Result<(), StoreError>;
    /// Whether [`Backend::append_many`] commits a batch at once (one transaction, one
    /// fsync: redb), so that appends of many sessions are worth grouping (`group.rs`). An
    /// engine without it (PostgreSQL, whose pool commits sessions side by side and flushes
    /// their WAL together) gets each append on its own: one slow or fenced entry then
    /// holds up or fails nobody else's.
    fn batches(&self) -> bool {
        false
    }
    /// Appends several entries (of different sessions) in one commit, all or none (called
    /// only where [`Backend::batches`]).
    fn append_many(&self, entries: &[Append]) -> Result<(), StoreError> {
        entries.iter().try_for_each(|a| self.append(a))
    }
    fn snapshot(&self, key: &str, upto: u64, state: &[u8], fence: Fence) -> Result<(), StoreError>;
    fn delete(&self, key: &str, fence: Fence) -> Result<(), StoreError>;
    /// Gives up the lease held under `fence` (a session this node took but cannot
    /// recover), so that no node is named as its holder: other nodes then answer it
    /// themselves instead of redirecting to this one. The default: one node, no leases.
    fn release(&self, _key: &str, _fence: Fence) -> Result<(), StoreError> {
        Ok(())
    }
    fn load(&self) -> Result<Vec<RawStored>, StoreError>;
    /// Whether other nodes share this store (then sessions this node does not hold may be
    /// held elsewhere, and leases must be renewed). The default: one node.
    fn shared(&self) -> bool {
        false
    }
    /// Renews this node's leases, within `deadline` (an error when the store did not
    /// confirm in time, or another process renews this node id). The default: nothing to
    /// renew, never lapsed.
    fn renew(&self, _deadline: Duration) -> Result<Renewed, StoreError> {
        Ok(Renewed::Continuously)
    }
    /// This node stops (a graceful shutdown): its leases expire now, so that the other
    /// nodes take its sessions on their next request instead of waiting out the lease.
    /// The default: nothing to give up.
    fn retire(&self) -> Result<(), StoreError> {
        Ok(())
    }
    /// Finds a session this node does not hold, taking it over when its lease expired.
    /// The default: a single node loaded every session at start, so it is unknown.
    /// The stored record of session `key` (`None`: no such session), without taking
    /// anything over: a node asked for a session it does not hold checks its owner first.
    /// The default: a single node holds every session it has.
    fn record(&self, _key: &str) -> Result<Option<Vec<u8>>, StoreError> {
        Ok(None)
    }
    fn acquire(&self, _key: &str) -> Result<Acquired, StoreError> {
        Ok(Acquired::Unknown)
    }
    /// Takes over at most `max` sessions of nodes expired for longer than `grace` (sessions
    /// nobody asked for since their node died: a simulated world's clock, an idle fleet),
    /// and returns them as stored. Nodes adopting at once split them (each session goes to
    /// exactly one). The default: a single node has no one to adopt from.
    fn adopt(&self, _grace: Duration, _max: usize) -> Result<Vec<RawStored>, StoreError> {
        Ok(Vec::new())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn node_timing_and_addresses_are_checked() {
        let ok = Node {
            advertise: Some("http://10.0.0.5:8080".into()),
            ..Node::default()
        };
        ok.check().unwrap();
        let late = Node {
            renew_every: Duration::from_secs(2),
            ..ok.clone()
        };
        assert_eq!(
            late.check().unwrap_err().to_string(),
            "--renew-ms 2000 must be at most a third of --lease-ttl-ms 3000: a lease must \
             survive a late renewal"
        );
        let path = Node {
            advertise: Some("http://h:1/v1".into()),
            ..ok.clone()
        };
        assert_eq!(
            path.check().unwrap_err().to_string(),
            "--advertise \"http://h:1/v1\": expected a base URL such as http://10.0.0.5:8080 \
             (scheme, host and port, no path)"
        );
        let bare = Node {
            advertise: Some("h:1".into()),
            ..ok
        };
        assert!(bare
            .check()
            .unwrap_err()
            .to_string()
            .contains("--advertise"));
        let nameless = Node {
            id: " ".into(),
            ..Node::default()
        };
        assert_eq!(
            nameless.check().unwrap_err().to_string(),
            "--node-id: empty"
        );
        let zero = Node {
            lease_ttl: Duration::ZERO,
            ..Node::default()
        };
        assert!(matches!(zero.check(), Err(NodeError::ZeroTiming)));
    }

    #[test]
    fn urls_are_checked_and_passwords_never_shown() {
        let at = StoreAt::parse_url("postgres://chs:s3cret@db:5432/chs").unwrap();
        assert_eq!(at.describe(), "postgres://chs:***@db:5432/chs");
        assert!(StoreAt::parse_url("postgresql://localhost/chs").is_ok());
        let e = StoreAt::parse_url("mysql://u:s3cret@h/db")
            .unwrap_err()
            .to_string();
        assert_eq!(
            e,
            "--store \"mysql://u:***@h/db\": expected a PostgreSQL URL \
             (postgres://user:password@host:5432/db); for the embedded store use --data-dir"
        );
        assert!(
            e.contains("expected a PostgreSQL URL") && !e.contains("s3cret"),
            "{e}"
        );
        let e = StoreAt::parse_url("postgres://u:s3cret@h:notaport/db")
            .unwrap_err()
            .to_string();
        assert!(
            e.contains("not a valid PostgreSQL URL") && !e.contains("s3cret"),
            "{e}"
        );
    }
}

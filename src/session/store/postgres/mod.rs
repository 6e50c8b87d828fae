//! The PostgreSQL store (`chs serve --store postgres://...`): the [`Backend`] that lets
//! several nodes keep their sessions in one database, with the redb store's contract.
//!
//! Each call commits before it returns: `create` and `append` are single autocommitted
//! statements, durable in the WAL before they are answered because every connection of
//! the store asks for `synchronous_commit = on` at its start (a server, database or role
//! configured with `off` would otherwise acknowledge commits it may lose; [`Postgres::open`]
//! checks that the setting held); a snapshot is one statement that writes the snapshot (unless
//! the stored one is newer) and deletes the log entries it covers, so it is atomic here; a
//! delete is one statement that cascades to the log and the snapshot.
//!
//! The session code is blocking and runs on blocking threads (and recovery runs inside the
//! server's runtime), so the store has a small runtime of its own for `tokio-postgres`:
//! a call hands its work to that runtime and waits on a channel, which works from any
//! thread. A pool of connections lets commits of different sessions proceed at once (and
//! PostgreSQL flushes their WAL together); a connection that broke is opened again at its
//! next use, and a call that gets no answer in [`CALL_TIMEOUT`] fails (its session then
//! stops serving, as with any failed commit).
//!
//! Leases (fencing, expiry, takeover and adoption) are in [`ownership`]; the schema's
//! migrations in [`migrations`].

mod error_chain;
mod migrations;
mod ownership;

use super::backend::{
    redact, Acquired, Append, Backend, Fence, Node, RawStored, Renewed, StoreError, FORMAT,
};
use error_chain::chain;
use std::collections::BTreeMap;
use std::future::Future;
use std::sync::atomic::{AtomicUsize, Ordering};
use std::sync::{Arc, Mutex};
use std::time::Duration;
use tokio_postgres::{Client, Config, NoTls, Statement};

/// Connections in the pool.
pub const POOL: usize = 8;
/// The longest a call waits for the database.
pub const CALL_TIMEOUT: Duration = Duration::from_secs(30);
/// The longest a connection attempt waits, unless the URL sets `connect_timeout`.
pub const CONNECT_TIMEOUT: Duration = Duration::from_secs(10);

/// Writes one entry when this node's epoch ($4) is the lease's (one row), else nothing.
const APPEND: &str = "INSERT INTO chs_log (session, n, entry)
    SELECT $1::text, $2::bigint, $3::bytea FROM chs_leases
    WHERE session = $1::text AND epoch = $4::bigint FOR SHARE";
/// The session and its lease at epoch 1, in one statement.
const CREATE: &str = "WITH s AS (
        INSERT INTO chs_sessions (id, record) VALUES ($1::text, $2::bytea) RETURNING id)
    INSERT INTO chs_leases (session, epoch, node) SELECT id, 1, $3::text FROM s";
/// Fenced like APPEND: a node that lost the lease writes no snapshot and drops no entry.
const SNAPSHOT: &str = "WITH s AS (
        INSERT INTO chs_snapshots (session, upto, state)
        SELECT $1::text, $2::bigint, $3::bytea FROM chs_leases
        WHERE session = $1::text AND epoch = $4::bigint FOR SHARE
        ON CONFLICT (session) DO UPDATE SET upto = EXCLUDED.upto, state = EXCLUDED.state
        WHERE chs_snapshots.upto < EXCLUDED.upto
        RETURNING upto)
    DELETE FROM chs_log WHERE session = $1::text AND n < (SELECT upto FROM s)";
/// Cascades to the log, the snapshot and the lease; fenced.
const DELETE: &str = "DELETE FROM chs_sessions WHERE id = $1::text AND id IN (
        SELECT session FROM chs_leases
        WHERE session = $1::text AND epoch = $2::bigint FOR SHARE)";
/// What every connection asks for at its start: a commit is answered only once it is on
/// disk.
const SYNCHRONOUS_COMMIT: &str = "-c synchronous_commit=on";

/// Refuses a connection whose commits would be acknowledged before they are durable (a
/// pooler that drops startup options, say).
async fn check_synchronous_commit(client: &Client, name: &str) -> Result<(), StoreError> {
    let row = client
        .query_one("SHOW synchronous_commit", &[])
        .await
        .map_err(|e| StoreError(format!("{name} (read synchronous_commit): {}", chain(&e))))?;
    let setting: String = row.get(0);
    if setting == "off" {
        return Err(StoreError(format!(
            "{name}: synchronous_commit is off on the store's connection, so commits would be \
             acknowledged before they are durable; let the connection set it (no pooler that \
             drops startup options), or set synchronous_commit = on for this database"
        )));
    }
    Ok(())
}

/// The error of a write whose fence is no longer the lease's.
fn fenced(key: &str, Fence(epoch): Fence) -> StoreError {
    StoreError(format!(
        "session {key}: its lease was taken by another node (this write was made under epoch \
         {epoch}); nothing more is committed under it"
    ))
}

/// What one renewal statement did.
pub(super) enum Renewal {
    Done(Renewed),
    /// Another process renews this node id: why, to report.
    Refused(StoreError),
}

/// One open connection with its prepared statements.
struct Conn {
    client: Client,
    append: Statement,
    create: Statement,
    snapshot: Statement,
    delete: Statement,
}

struct Inner {
    config: Config,
    /// The URL without its password, for messages.
    name: String,
    slots: Vec<Mutex<Option<Arc<Conn>>>>,
    next: AtomicUsize,
    /// This node, as its leases name it, and its lease timing.
    node: Node,
    /// This process, drawn at open: a renewal is refused while another process renews the
    /// same node id (`ownership.rs`).
    incarnation: String,
}

/// The PostgreSQL backend.
pub struct Postgres {
    /// `None` only while dropping.
    rt: Option<tokio::runtime::Runtime>,
    inner: Arc<Inner>,
}

impl Postgres {
    /// Connects to `url`, migrates the schema ([`migrations`]) and checks the
    /// store's format. Every failure names the database (without its password) and says
    /// what went wrong.
    pub fn open(url: &str, node: &Node) -> Result<Postgres, StoreError> {
        let name = redact(url);
        let mut config: Config = url
            .parse()
            .map_err(|e| StoreError(format!("{name}: not a valid PostgreSQL URL: {e}")))?;
        if config.get_connect_timeout().is_none() {
            config.connect_timeout(CONNECT_TIMEOUT);
        }
        if config.get_application_name().is_none() {
            config.application_name("chs");
        }
        // Startup options outrank the server's, the database's and the role's defaults.
        let options = match config.get_options() {
            Some(o) => format!("{o} {SYNCHRONOUS_COMMIT}"),
            None => SYNCHRONOUS_COMMIT.to_string(),
        };
        config.options(&options);
        let rt = tokio::runtime::Builder::new_multi_thread()
            .worker_threads(2)
            .thread_name("chs-postgres")
            .enable_all()
            .build()
            .map_err(|e| StoreError(format!("cannot start the PostgreSQL client: {e}")))?;
        let inner = Arc::new(Inner {
            config,
            name,
            slots: (0..POOL).map(|_| Mutex::new(None)).collect(),
            next: AtomicUsize::new(0),
            node: node.clone(),
            incarnation: uuid::Uuid::new_v4().to_string(),
        });
        let pg = Postgres {
            rt: Some(rt),
            inner,
        };
        let inner = pg.inner.clone();
        pg.run(async move {
            let mut client = inner.connect_raw().await?;
            check_synchronous_commit(&client, &inner.name).await?;
            let applied = migrations::apply(&mut client).await?;
            if !applied.is_empty() {
                tracing::info!(database = %inner.name, versions = ?applied, "schema migrated");
            }
            let format: Option<i64> = client
                .query_opt("SELECT value FROM chs_meta WHERE key = 'format'", &[])
                .await
                .map_err(|e| inner.failed("read the format", e))?
                .map(|r| r.get(0));
            if format != Some(FORMAT as i64) {
                return Err(StoreError(format!(
                    "the store in {} has format {}, and this chs reads format {}: serve it \
                     with the chs that wrote it, or use another database",
                    inner.name,
                    format.map_or("none".into(), |f| f.to_string()),
                    FORMAT
                )));
            }
            Ok(())
        })?;
        // Alive before anything is claimed, so that no other node takes what this one is
        // about to load; after this node's earlier life (killed) let its row expire.
        pg.first_renewal()?;
        Ok(pg)
    }

    /// Renews this node's row for the first time. A row another process renews is waited
    /// for until it expires (a node restarted right after a crash finds its earlier life's
    /// row still fresh for up to a lease); one still renewed after that belongs to a live
    /// process with the same node id, and the store is not opened.
    fn first_renewal(&self) -> Result<(), StoreError> {
        let node = &self.inner.node;
        let give_up = std::time::Instant::now() + node.lease_ttl + node.renew_every * 2;
        loop {
            match self.renew_once(node.lease_ttl)? {
                Renewal::Done(_) => return Ok(()),
                Renewal::Refused(e) if std::time::Instant::now() < give_up => {
                    tracing::warn!(error = %e, "waiting for the node's earlier process to expire");
                    std::thread::sleep(node.renew_every.min(Duration::from_millis(250)));
                }
                Renewal::Refused(e) => return Err(e),
            }
        }
    }

    /// One renewal, confirmed within `deadline`.
    fn renew_once(&self, deadline: Duration) -> Result<Renewal, StoreError> {
        let inner = self.inner.clone();
        let ttl = i64::try_from(inner.node.lease_ttl.as_millis()).unwrap_or(i64::MAX);
        self.run(async move {
            match tokio::time::timeout(deadline, inner.renew(ttl)).await {
                Ok(r) => r,
                Err(_) => Err(StoreError(format!(
                    "{}: the lease renewal was not confirmed within {} ms",
                    inner.name,
                    deadline.as_millis()
                ))),
            }
        })
    }

    /// Runs `work` on the store's runtime and waits for it (from any thread).
    fn run<T: Send + 'static>(
        &self,
        work: impl Future<Output = Result<T, StoreError>> + Send + 'static,
    ) -> Result<T, StoreError> {
        let rt = self
            .rt
            .as_ref()
            .ok_or_else(|| StoreError("the PostgreSQL store is closed".into()))?;
        let (tx, rx) = std::sync::mpsc::sync_channel(1);
        let name = self.inner.name.clone();
        rt.spawn(async move {
            let out = match tokio::time::timeout(CALL_TIMEOUT, work).await {
                Ok(out) => out,
                Err(_) => Err(StoreError(format!(
                    "{name} did not answer within {} s",
                    CALL_TIMEOUT.as_secs()
                ))),
            };
            let _ = tx.send(out);
        });
        rx.recv()
            .map_err(|_| StoreError("the PostgreSQL client stopped".into()))?
    }

    /// Runs one statement-level call on a pooled connection.
    fn call<T: Send + 'static, F>(
        &self,
        what: &'static str,
        f: impl FnOnce(Arc<Conn>) -> F + Send + 'static,
    ) -> Result<T, StoreError>
    where
        F: Future<Output = Result<T, tokio_postgres::Error>> + Send,
    {
        let inner = self.inner.clone();
        self.run(async move {
            let conn = inner.conn().await?;
            f(conn).await.map_err(|e| inner.failed(what, e))
        })
    }
}

impl Inner {
    fn failed(&self, what: &str, e: tokio_postgres::Error) -> StoreError {
        StoreError(format!("{} ({what}): {}", self.name, chain(&e)))
    }

    /// A new connection, its driver running on the store's runtime.
    async fn connect_raw(&self) -> Result<Client, StoreError> {
        let (client, connection) = self.config.connect(NoTls).await.map_err(|e| {
            StoreError(format!(
                "cannot connect to PostgreSQL at {}: {}",
                self.name,
                chain(&e)
            ))
        })?;
        let name = self.name.clone();
        tokio::spawn(async move {
            if let Err(e) = connection.await {
                tracing::warn!(database = %name, error = %chain(&e), "PostgreSQL connection closed");
            }
        });
        Ok(client)
    }

    /// A live pooled connection (the next one round the pool, opened again if it broke).
    async fn conn(&self) -> Result<Arc<Conn>, StoreError> {
        let i = self.next.fetch_add(1, Ordering::Relaxed) % self.slots.len();
        let live = self.slots[i]
            .lock()
            .ok()
            .and_then(|s| s.clone())
            .filter(|c| !c.client.is_closed());
        if let Some(c) = live {
            return Ok(c);
        }
        let client = self.connect_raw().await?;
        let mut prepared = Vec::new();
        for sql in [APPEND, CREATE, SNAPSHOT, DELETE] {
            prepared.push(
                client
                    .prepare(sql)
                    .await
                    .map_err(|e| self.failed("prepare", e))?,
            );
        }
        let [append, create, snapshot, delete]: [Statement; 4] = prepared
            .try_into()
            .map_err(|_| StoreError("four statements were prepared".into()))?;
        let conn = Arc::new(Conn {
            client,
            append,
            create,
            snapshot,
            delete,
        });
        if let Ok(mut s) = self.slots[i].lock() {
            *s = Some(conn.clone());
        }
        Ok(conn)
    }

    /// Every session, read in one consistent snapshot of the database.
    async fn load(&self) -> Result<Vec<RawStored>, StoreError> {
        let mut client = self.connect_raw().await?;
        // The leases first, committed: a commit of the node that held one either landed
        // before (and is read below) or finds the epoch moved.
        let claimed = self.claim(&mut client).await?;
        let tx = client
            .build_transaction()
            .isolation_level(tokio_postgres::IsolationLevel::RepeatableRead)
            .read_only(true)
            .start()
            .await
            .map_err(|e| self.failed("begin", e))?;
        let mut out: BTreeMap<String, RawStored> = BTreeMap::new();
        for r in tx
            .query("SELECT id, record FROM chs_sessions", &[])
            .await
            .map_err(|e| self.failed("read sessions", e))?
        {
            let key: String = r.get(0);
            if !claimed.contains_key(&key) {
                continue; // created by another node since the claim: its own
            }
            out.insert(
                key.clone(),
                RawStored {
                    fence: Fence(claimed[&key]),
                    key,
                    record: r.get(1),
                    snapshot: None,
                    entries: Vec::new(),
                },
            );
        }
        for r in tx
            .query("SELECT session, upto, state FROM chs_snapshots", &[])
            .await
            .map_err(|e| self.failed("read snapshots", e))?
        {
            let key: String = r.get(0);
            if let Some(s) = out.get_mut(&key) {
                s.snapshot = Some((r.get::<_, i64>(1) as u64, r.get(2)));
            }
        }
        for r in tx
            .query(
                "SELECT session, n, entry FROM chs_log ORDER BY session, n",
                &[],
            )
            .await
            .map_err(|e| self.failed("read the log", e))?
        {
            let key: String = r.get(0);
            if let Some(s) = out.get_mut(&key) {
                s.entries.push((r.get::<_, i64>(1) as u64, r.get(2)));
            }
        }
        tx.commit().await.map_err(|e| self.failed("end", e))?;
        Ok(out.into_values().collect())
    }

    /// One session's record, snapshot and log, in one consistent snapshot of the database,
    /// as held under `fence`.
    async fn read_one(
        &self,
        client: &Client,
        key: &str,
        fence: Fence,
    ) -> Result<Option<RawStored>, StoreError> {
        let read = |e| self.failed("read a session", e);
        client
            .batch_execute("BEGIN ISOLATION LEVEL REPEATABLE READ READ ONLY")
            .await
            .map_err(read)?;
        let out = async {
            let Some(rec) = client
                .query_opt(
                    "SELECT record FROM chs_sessions WHERE id = $1::text",
                    &[&key],
                )
                .await?
            else {
                return Ok(None);
            };
            let snapshot = client
                .query_opt(
                    "SELECT upto, state FROM chs_snapshots WHERE session = $1::text",
                    &[&key],
                )
                .await?
                .map(|r| (r.get::<_, i64>(0) as u64, r.get(1)));
            let entries = client
                .query(
                    "SELECT n, entry FROM chs_log WHERE session = $1::text ORDER BY n",
                    &[&key],
                )
                .await?
                .iter()
                .map(|r| (r.get::<_, i64>(0) as u64, r.get(1)))
                .collect();
            Ok(Some(RawStored {
                key: key.to_string(),
                fence,
                record: rec.get(0),
                snapshot,
                entries,
            }))
        }
        .await;
        client.batch_execute("COMMIT").await.map_err(read)?;
        out.map_err(read)
    }
}

fn n64(n: u64) -> Result<i64, StoreError> {
    i64::try_from(n).map_err(|_| StoreError(format!("entry number {n} is out of range")))
}

impl Backend for Postgres {
    fn create(&self, key: &str, record: &[u8]) -> Result<Fence, StoreError> {
        let (k, record, node) = (key.to_string(), record.to_vec(), self.inner.node.id.clone());
        self.call("create", move |c| async move {
            c.client.execute(&c.create, &[&k, &record, &node]).await
        })?;
        Ok(Fence(1))
    }

    fn append(&self, a: &Append) -> Result<(), StoreError> {
        let Fence(epoch) = a.fence;
        let (k, n, entry) = (a.key.clone(), n64(a.n)?, a.bytes.clone());
        let rows = self.call("append", move |c| async move {
            c.client.execute(&c.append, &[&k, &n, &entry, &epoch]).await
        })?;
        match rows {
            1 => Ok(()),
            _ => Err(fenced(&a.key, a.fence)),
        }
    }

    fn snapshot(&self, key: &str, upto: u64, state: &[u8], fence: Fence) -> Result<(), StoreError> {
        let Fence(epoch) = fence;
        let (key, upto, state) = (key.to_string(), n64(upto)?, state.to_vec());
        self.call("snapshot", move |c| async move {
            c.client
                .execute(&c.snapshot, &[&key, &upto, &state, &epoch])
                .await
                .map(drop)
        })
    }

    fn delete(&self, key: &str, fence: Fence) -> Result<(), StoreError> {
        let Fence(epoch) = fence;
        let k = key.to_string();
        let rows = self.call("delete", move |c| async move {
            c.client.execute(&c.delete, &[&k, &epoch]).await
        })?;
        match rows {
            1 => Ok(()),
            _ => Err(fenced(key, fence)),
        }
    }

    fn release(&self, key: &str, fence: Fence) -> Result<(), StoreError> {
        let (inner, key) = (self.inner.clone(), key.to_string());
        self.run(async move { inner.release(&key, fence).await })
    }

    fn load(&self) -> Result<Vec<RawStored>, StoreError> {
        let inner = self.inner.clone();
        self.run(async move { inner.load().await })
    }

    fn shared(&self) -> bool {
        true
    }

    fn renew(&self, deadline: Duration) -> Result<Renewed, StoreError> {
        match self.renew_once(deadline)? {
            Renewal::Done(r) => Ok(r),
            Renewal::Refused(e) => Err(e),
        }
    }

    fn retire(&self) -> Result<(), StoreError> {
        let inner = self.inner.clone();
        self.run(async move { inner.retire().await })
    }

    fn record(&self, key: &str) -> Result<Option<Vec<u8>>, StoreError> {
        let (inner, key) = (self.inner.clone(), key.to_string());
        self.run(async move {
            let conn = inner.conn().await?;
            let row = conn
                .client
                .query_opt(
                    "SELECT record FROM chs_sessions WHERE id = $1::text",
                    &[&key],
                )
                .await
                .map_err(|e| inner.failed("read a session's record", e))?;
            Ok(row.map(|r| r.get::<_, Vec<u8>>(0)))
        })
    }

    fn acquire(&self, key: &str) -> Result<Acquired, StoreError> {
        let (inner, key) = (self.inner.clone(), key.to_string());
        self.run(async move { inner.acquire(&key).await })
    }

    fn adopt(&self, grace: Duration, max: usize) -> Result<Vec<RawStored>, StoreError> {
        let inner = self.inner.clone();
        self.run(async move { inner.adopt(grace, max).await })
    }
}

impl Drop for Postgres {
    fn drop(&mut self) {
        // Without waiting: a store may be dropped on an async thread, where blocking is
        // not allowed. Nothing is lost: every call has returned (committed or failed).
        if let Some(rt) = self.rt.take() {
            rt.shutdown_background();
        }
    }
}

#[cfg(test)]
mod tests;

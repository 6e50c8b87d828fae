//! All sessions of one server, their durability, and the clocks of the simulated ones.
//!
//! Each session sits behind its own `std::sync::Mutex`, locked only inside blocking tasks
//! (`spawn_blocking`) and never across an `.await`, so sessions step in parallel on every
//! core and planning never stalls the async runtime. The map of sessions is behind a
//! `RwLock` held only to look up, insert or remove.
//!
//! Every change goes through a [`Handle`] (`handle.rs`), which commits it to the store
//! before anything of it is seen. Rebuilding stored sessions is in `recovery.rs`; which
//! node serves a session when several share a store, in `takeover.rs`; the lease thread,
//! in `renewal.rs`. Those add methods to [`Registry`] and depend on this file, never the
//! other way.

pub use super::error::TakeoverError;
pub use super::handle::{Handle, StepCost};
use super::node_lease::Lease;
use crate::learned::PolicyNet;
use crate::session::protocol::{Session, SessionError};
use crate::session::store::{
    Fence, Node, Record, SnapshotSlot, Snapshotter, Store, StoreAt, StoreError,
};
use chs_api as api;
use chs_api::limits::Limits;
use std::collections::HashMap;
use std::path::Path;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::{Arc, Mutex, RwLock, Weak};
use std::time::Duration;
use uuid::Uuid;

type Result<T> = std::result::Result<T, SessionError>;

/// Why the registry refused to create a session.
#[derive(Debug, thiserror::Error)]
pub enum CreateError {
    #[error("this server holds {0} sessions, its limit; delete one first")]
    Full(u64),
    #[error(transparent)]
    Session(#[from] SessionError),
}

/// What recovery found.
#[derive(Debug, Default)]
pub struct Recovery {
    pub sessions: usize,
    /// Log entries replayed (after the snapshots).
    pub replayed: u64,
    /// Sessions that could not be recovered: `(session id, why)`. Their data stays in the
    /// store untouched.
    pub broken: Vec<(String, String)>,
}

/// Why [`Registry::open`] could not give a registry to serve from.
#[derive(Debug, thiserror::Error)]
pub enum OpenError {
    /// The store cannot be opened or read.
    #[error(transparent)]
    Store(#[from] StoreError),
    /// Stored sessions cannot be recovered, and broken ones are not to be skipped.
    #[error(
        "{} stored session(s) in {} cannot be recovered:\n{}\nfix or move the data \
         directory (or database), or start with --skip-broken to serve the others (the \
         broken ones stay in the store)",
        .broken.len(),
        .store,
        .broken.iter().map(|(id, why)| format!("  session {id}: {why}")).collect::<Vec<_>>().join("\n")
    )]
    Broken {
        /// The data directory or database, as [`StoreAt::describe`] names it.
        store: String,
        /// `(session id, why)`, as [`Recovery::broken`].
        broken: Vec<(String, String)>,
    },
}

/// The server's sessions.
pub struct Registry {
    pub(super) sessions: RwLock<HashMap<Uuid, Arc<Handle>>>,
    pub(super) serial: AtomicU64,
    pub limits: Limits,
    pub model: Arc<dyn PolicyNet>,
    /// Steps taken by all sessions (for `/metrics`).
    pub steps: AtomicU64,
    pub(super) store: Option<Arc<Store>>,
    pub(super) snapshotter: Option<Arc<Snapshotter>>,
    /// With a store other nodes share: this node's leases (`node_lease.rs`).
    pub(super) lease: Option<Arc<Lease>>,
    /// Takeovers run one at a time (two requests for one session take it once).
    pub(super) taking: Mutex<()>,
    /// Stored sessions that could not be recovered (at start with `--skip-broken`, or at a
    /// takeover): reported once, then unknown here as on a single node, never taken again.
    pub(super) broken: Mutex<std::collections::HashSet<Uuid>>,
    /// `(owner, Idempotency-Key)` -> the session created with it. Bounded: one entry per
    /// live keyed session, plus at most `max_sessions` entries of deleted ones, each kept
    /// for [`KEY_AFTER_DELETE`] (see [`Keys::prune`]).
    pub(super) keys: Mutex<HashMap<KeyOf, Keyed>>,
    /// Places within `max_sessions` held by sessions being built (see `slots.rs`).
    pub(super) pending: AtomicU64,
}

/// An `Idempotency-Key` in the namespace of its owner.
pub(super) type KeyOf = (Option<String>, String);

/// How long a deleted session's `Idempotency-Key` still answers a retry (409, "was
/// deleted") instead of creating a new session.
pub const KEY_AFTER_DELETE: Duration = Duration::from_secs(3600);

/// What an `Idempotency-Key` was used for.
pub(super) struct Keyed {
    pub(super) id: Uuid,
    /// SHA-256 of the creating request's JSON: a retry must send the same request (the
    /// request itself, a whole map perhaps, is not kept twice).
    pub(super) request: [u8; 32],
    /// When its session was deleted.
    pub(super) deleted: Option<std::time::Instant>,
}

pub(super) fn request_hash(req: &api::CreateSession) -> [u8; 32] {
    use sha2::Digest;
    sha2::Sha256::digest(serde_json::to_vec(req).unwrap_or_default()).into()
}

/// Drops keys of deleted sessions older than [`KEY_AFTER_DELETE`], and the oldest beyond
/// `max` of them.
fn prune(keys: &mut HashMap<KeyOf, Keyed>, max: usize) {
    keys.retain(|_, k| k.deleted.is_none_or(|t| t.elapsed() < KEY_AFTER_DELETE));
    let mut deleted: Vec<(std::time::Instant, KeyOf)> = keys
        .iter()
        .filter_map(|(key, k)| Some((k.deleted?, key.clone())))
        .collect();
    if deleted.len() > max {
        deleted.sort_by_key(|(t, _)| *t);
        let excess = deleted.len() - max;
        for (_, key) in deleted.into_iter().take(excess) {
            keys.remove(&key);
        }
    }
}

/// Where a session is, for a request to this node ([`Registry::locate`]).
#[derive(Debug, PartialEq, Eq)]
pub enum Whereabouts {
    /// This node holds it (now, if it was just taken over).
    Here,
    /// No such session.
    Unknown,
    /// Another node holds it, its lease fresh.
    Elsewhere {
        node: String,
        address: Option<String>,
    },
}

/// What a create with an `Idempotency-Key` found.
pub enum Created {
    New(Arc<Handle>),
    /// The key was used before with the same request: that session.
    Replayed(Arc<Handle>),
}

impl Registry {
    /// Sessions in memory only.
    pub fn new(model: Arc<dyn PolicyNet>, limits: Limits) -> Arc<Registry> {
        Registry::build(model, limits, None, None)
    }

    /// Durable sessions in `store`; call [`Registry::recover`] before serving.
    pub fn with_store(model: Arc<dyn PolicyNet>, limits: Limits, store: Store) -> Arc<Registry> {
        Registry::with_store_as(model, limits, store, &Node::default())
    }

    /// [`Registry::with_store`] as `node`: when other nodes share the store, this node
    /// renews its leases (a thread, `renewal.rs`) from now on, the first time
    /// before this returns (an error there is only logged: the node then serves nothing
    /// until a renewal succeeds).
    pub fn with_store_as(
        model: Arc<dyn PolicyNet>,
        limits: Limits,
        store: Store,
        node: &Node,
    ) -> Arc<Registry> {
        let lease = store.shared().then(|| Arc::new(Lease::new(node.clone())));
        let r = Registry::build(model, limits, Some(Arc::new(store)), lease);
        if !r.shared() {
            return r;
        }
        if let (Some(lease), Some(store)) = (&r.lease, &r.store) {
            let sent = std::time::Instant::now();
            match store.renew(node.lease_ttl / 2) {
                Ok(_) => lease.renewed(sent),
                Err(e) => tracing::warn!(error = %e, "lease renewal failed"),
            }
        }
        let weak = Arc::downgrade(&r);
        // Adopted simulated sessions start their clocks on the server's runtime.
        let rt = tokio::runtime::Handle::try_current().ok();
        if let Err(e) = std::thread::Builder::new()
            .name("chs-lease".into())
            .spawn(move || {
                let _rt = rt.as_ref().map(|h| h.enter());
                Registry::keep_leases(weak)
            })
        {
            tracing::error!(error = %e, "cannot start the lease thread: leases will lapse");
        }
        r
    }

    /// The registry a server starts with: in memory only when `data_dir` is `None`, else
    /// durable in `data_dir/chs.redb` with every stored session recovered (logged, with
    /// the time it took). Stored sessions that cannot be recovered are logged one by one;
    /// they stop the start ([`OpenError::Broken`]) unless `skip_broken`, and stay in the
    /// store either way. Call it inside a tokio runtime, so that recovered simulated
    /// sessions restart their clocks.
    pub fn open(
        model: Arc<dyn PolicyNet>,
        limits: Limits,
        data_dir: Option<&Path>,
        skip_broken: bool,
    ) -> std::result::Result<(Arc<Registry>, Recovery), OpenError> {
        let at = data_dir.map(|d| StoreAt::Dir(d.to_path_buf()));
        Registry::open_at(model, limits, at.as_ref(), skip_broken)
    }

    /// [`Registry::open`] on the store `at` names (a data directory or a PostgreSQL
    /// database); in memory only when `None`.
    pub fn open_at(
        model: Arc<dyn PolicyNet>,
        limits: Limits,
        at: Option<&StoreAt>,
        skip_broken: bool,
    ) -> std::result::Result<(Arc<Registry>, Recovery), OpenError> {
        Registry::open_as(model, limits, at, &Node::default(), skip_broken)
    }

    /// [`Registry::open_at`] as `node` (its id, address and lease timing matter when other
    /// nodes share the store: it then recovers only the sessions whose leases it takes).
    pub fn open_as(
        model: Arc<dyn PolicyNet>,
        limits: Limits,
        at: Option<&StoreAt>,
        node: &Node,
        skip_broken: bool,
    ) -> std::result::Result<(Arc<Registry>, Recovery), OpenError> {
        let Some(at) = at else {
            return Ok((Registry::new(model, limits), Recovery::default()));
        };
        let registry = Registry::with_store_as(model, limits, Store::open_at(at, node)?, node);
        let t = std::time::Instant::now();
        let report = registry.recover()?;
        for (id, why) in &report.broken {
            tracing::error!(session = %id, reason = %why, "stored session cannot be recovered");
        }
        if !report.broken.is_empty() && !skip_broken {
            return Err(OpenError::Broken {
                store: at.describe(),
                broken: report.broken,
            });
        }
        tracing::info!(
            sessions = report.sessions,
            replayed = report.replayed,
            ms = t.elapsed().as_millis() as u64,
            store = %at.describe(),
            "sessions recovered"
        );
        Ok((registry, report))
    }

    fn build(
        model: Arc<dyn PolicyNet>,
        limits: Limits,
        store: Option<Arc<Store>>,
        lease: Option<Arc<Lease>>,
    ) -> Arc<Self> {
        Arc::new(Registry {
            sessions: RwLock::new(HashMap::new()),
            serial: AtomicU64::new(0),
            limits,
            model,
            steps: AtomicU64::new(0),
            snapshotter: store.clone().map(Snapshotter::start),
            store,
            lease,
            taking: Mutex::new(()),
            broken: Mutex::new(Default::default()),
            keys: Mutex::new(HashMap::new()),
            pending: AtomicU64::new(0),
        })
    }

    /// Holds up to `want` places for new sessions within `max_sessions` (see `slots.rs`).
    pub(super) fn reserve(&self, want: u64) -> super::slots::Slots<'_> {
        super::slots::reserve(
            &self.pending,
            || self.len() as u64,
            self.limits.max_sessions,
            want,
        )
    }

    pub fn len(&self) -> usize {
        self.sessions.read().map(|s| s.len()).unwrap_or(0)
    }
    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    /// Registers a session whose stored snapshot covers its first `covered` log entries,
    /// held under `fence`.
    pub(super) fn insert(
        self: &Arc<Self>,
        session: Session,
        serial: u64,
        covered: u64,
        fence: Fence,
    ) -> Arc<Handle> {
        let simulated = session.is_simulated();
        let handle = Arc::new_cyclic(|me| Handle {
            id: session.id,
            owner: session.owner.clone(),
            serial,
            session: Mutex::new(session),
            closed: AtomicBool::new(false),
            store: self.store.clone(),
            fence,
            snapshotter: self.snapshotter.clone(),
            snapshots: SnapshotSlot::starting_at(covered),
            me: me.clone(),
            failed: AtomicBool::new(false),
            released: AtomicBool::new(false),
            lease: self.lease.clone(),
            gone: tokio::sync::watch::channel(false).0,
            turn: Arc::new(tokio::sync::Semaphore::new(1)),
        });
        if let Ok(mut m) = self.sessions.write() {
            m.insert(handle.id, handle.clone());
        }
        if simulated {
            if let Ok(rt) = tokio::runtime::Handle::try_current() {
                rt.spawn(clock(Arc::downgrade(&handle), Arc::downgrade(self)));
            }
        }
        handle
    }

    /// Builds a session (CPU work: call from a blocking task), stores it, registers it and
    /// starts its clock when it is simulated (needs a tokio runtime for that).
    pub fn create(
        self: &Arc<Self>,
        req: api::CreateSession,
        owner: Option<String>,
    ) -> std::result::Result<Arc<Handle>, CreateError> {
        self.create_keyed(req, owner, None).map(|c| match c {
            Created::New(h) | Created::Replayed(h) => h,
        })
    }

    /// [`Registry::create`] with an optional `Idempotency-Key`: a retry with the same key
    /// and request gets the session the first call created, not a second one.
    pub fn create_keyed(
        self: &Arc<Self>,
        req: api::CreateSession,
        owner: Option<String>,
        key: Option<String>,
    ) -> std::result::Result<Created, CreateError> {
        // Keyed creates are serialized, so that two racing retries make one session.
        let mut keys = match &key {
            Some(_) => Some(
                self.keys
                    .lock()
                    .map_err(|_| SessionError::Internal("key table poisoned".into()))?,
            ),
            None => None,
        };
        let hash = request_hash(&req);
        if let (Some(k), Some(keys)) = (&key, &mut keys) {
            prune(keys, self.limits.max_sessions as usize);
            if let Some(Keyed {
                id,
                request: first,
                deleted,
            }) = keys.get(&(owner.clone(), k.clone()))
            {
                let id = *id;
                if *first != hash {
                    return Err(SessionError::field(
                        "Idempotency-Key",
                        "this Idempotency-Key was used for a different request",
                    )
                    .into());
                }
                return match self.get(id, owner.as_deref()).filter(|_| deleted.is_none()) {
                    Some(h) => Ok(Created::Replayed(h)),
                    None => Err(SessionError::Conflict {
                        detail: format!(
                            "the session created with this Idempotency-Key ({id}) was deleted"
                        ),
                    }
                    .into()),
                };
            }
        }
        // Held until the session is in the map: racing creates cannot all pass.
        let place = self.reserve(1);
        if place.n == 0 {
            return Err(CreateError::Full(self.limits.max_sessions));
        }
        let session =
            Session::create(req.clone(), self.model.clone(), &self.limits, owner.clone())?;
        let serial = self.serial.fetch_add(1, Ordering::Relaxed);
        let id = session.id;
        let mut fence = Fence::default();
        if let Some(store) = &self.store {
            fence = store
                .create(&Record {
                    id,
                    owner: owner.clone(),
                    created_at: session.created_at,
                    serial,
                    create: req.clone(),
                    idempotency_key: key.clone(),
                })
                .map_err(|e| SessionError::Unavailable(e.to_string()))?;
        }
        if let (Some(k), Some(keys)) = (key, keys.as_mut()) {
            keys.insert(
                (owner, k),
                Keyed {
                    id,
                    request: hash,
                    deleted: None,
                },
            );
        }
        Ok(Created::New(self.insert(session, serial, 0, fence)))
    }

    /// Whether sessions this node does not hold may be held by other nodes (a shared
    /// store): then [`Registry::locate`] finds them.
    pub fn shared(&self) -> bool {
        self.lease.is_some()
    }

    /// Whether this node may serve its sessions: always, unless its leases lapsed.
    pub fn serving(&self) -> bool {
        self.lease.as_ref().is_none_or(|l| l.serving())
    }

    /// The session `id` if the caller may see it (`owner` is the caller's token key when
    /// auth is on). Another tenant's session reads as absent.
    pub fn get(&self, id: Uuid, owner: Option<&str>) -> Option<Arc<Handle>> {
        let h = self.sessions.read().ok()?.get(&id).cloned()?;
        (h.owner.as_deref() == owner).then_some(h)
    }

    /// The caller's sessions in creation order.
    pub fn list(&self, owner: Option<&str>) -> Vec<Arc<Handle>> {
        let mut v: Vec<Arc<Handle>> = match self.sessions.read() {
            Ok(m) => m
                .values()
                .filter(|h| h.owner.as_deref() == owner)
                .cloned()
                .collect(),
            Err(_) => Vec::new(),
        };
        v.sort_by_key(|h| h.serial);
        v
    }

    /// Removes a session (from the store too); subscribers are told and its clock stops.
    pub fn remove(&self, id: Uuid, owner: Option<&str>) -> Result<Option<Arc<Handle>>> {
        let Some(h) = self.get(id, owner) else {
            return Ok(None);
        };
        // Under the session's lock: a change in flight finishes (and is stored) first, and
        // one that comes after finds the session closed.
        let s = h.lock()?;
        if h.closed.swap(true, Ordering::AcqRel) {
            return Ok(None); // a racing delete got here first
        }
        if let Some(store) = &self.store {
            if let Err(e) = store.delete(id, h.fence) {
                h.closed.store(false, Ordering::Release);
                return Err(SessionError::Unavailable(e.to_string()));
            }
        }
        if let Ok(mut m) = self.sessions.write() {
            m.remove(&id);
        }
        if let Ok(mut keys) = self.keys.lock() {
            if let Some(k) = keys.values_mut().find(|k| k.id == id) {
                k.deleted = Some(std::time::Instant::now());
            }
            prune(&mut keys, self.limits.max_sessions as usize);
        }
        s.close();
        drop(s);
        Ok(Some(h))
    }
}

/// The clock of one simulated session: steps it every `interval_ms` while it runs. Ends
/// when the session is removed.
async fn clock(handle: Weak<Handle>, registry: Weak<Registry>) {
    loop {
        let wait = {
            let Some(h) = handle.upgrade() else { return };
            if h.is_closed() {
                return;
            }
            // Never wait for the lock here (a step may hold it): look again soon instead.
            // Paused clocks also look again soon, so that a resume takes effect quickly.
            let wait = match h.session.try_lock() {
                Ok(s) if s.running() => s.interval_ms(),
                Ok(s) => s.interval_ms().min(100),
                Err(std::sync::TryLockError::WouldBlock) => 10,
                Err(std::sync::TryLockError::Poisoned(_)) => return,
            };
            wait
        };
        tokio::time::sleep(Duration::from_millis(wait)).await;
        let Some(h) = handle.upgrade() else { return };
        let reg = registry.clone();
        let stepped = tokio::task::spawn_blocking(move || match h.clock_tick() {
            Ok(Some(_)) => {
                if let Some(r) = reg.upgrade() {
                    r.steps.fetch_add(1, Ordering::Relaxed);
                }
            }
            Ok(None) => {}
            Err(e) => {
                tracing::warn!(session = %h.id, error = %e, "clock step refused; clock paused");
                let _ = h.set_clock(api::Clock {
                    running: false,
                    interval_ms: None,
                });
            }
        })
        .await;
        if stepped.is_err() {
            tracing::error!("clock task of a session panicked");
            return;
        }
    }
}

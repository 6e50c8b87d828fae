//! One session as the server holds it: behind its own lock, with the store it commits to.
//! Every change goes through a [`Handle`] method, which applies it to the session and,
//! with a store, logs it (committed) before anything of it is seen: the response, its
//! events and later reads. The log order is the order of application, because both happen
//! under the session's lock. Snapshots are handed to the store's background thread
//! (`store/snapshotter.rs`): a step waits for its log entry only.

use super::node_lease::Lease;
use crate::session::protocol::{Session, SessionError};
use crate::session::store::{Entry, Fence, SnapshotSlot, Snapshotted, Snapshotter, Store};
use chs_api as api;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex, MutexGuard, Weak};
use uuid::Uuid;

type Result<T> = std::result::Result<T, SessionError>;

/// One session and what the server keeps beside it.
pub struct Handle {
    pub id: Uuid,
    pub owner: Option<String>,
    /// Creation order, for stable listing.
    pub serial: u64,
    pub(super) session: Mutex<Session>,
    pub(super) closed: AtomicBool,
    pub(super) store: Option<Arc<Store>>,
    /// The lease epoch this handle was built under: its writes name it, so that a handle
    /// from before this node let the session go and took it back commits nothing.
    pub(super) fence: Fence,
    /// Writes this session's snapshots (with a store).
    pub(super) snapshotter: Option<Arc<Snapshotter>>,
    pub(super) snapshots: SnapshotSlot,
    /// This handle, for the snapshot thread.
    pub(super) me: Weak<Handle>,
    /// A change could not be stored, or failed half-way: what the session holds in memory
    /// may not be what it promised, so it refuses reads and changes until a restart
    /// recovers it from the store.
    pub(super) failed: AtomicBool,
    /// This node no longer surely holds the session's lease (it could not renew in time):
    /// it is not served from here again (the registry has let it go).
    pub(super) released: AtomicBool,
    /// With a shared store, this node's leases: once they are no longer surely its own
    /// the session is not served, by any path (a request, a WebSocket message, its
    /// clock), even before the lease thread lets it go.
    pub(super) lease: Option<Arc<Lease>>,
    /// Turns true when this node lets the session go ([`Handle::let_go`]): its WebSockets
    /// close, telling their clients to connect again (to the node that holds it then).
    pub(super) gone: tokio::sync::watch::Sender<bool>,
    /// One operation of this session at a time holds a server worker: the others wait
    /// here, before taking one (`http/state.rs`), so that many requests to one session
    /// cannot hold every worker while they wait for its lock.
    pub turn: Arc<tokio::sync::Semaphore>,
}

impl Handle {
    /// Locks the session. A panic while it was held (a bug) poisons it: the session is then
    /// unusable, which the caller reports as an internal error.
    pub(super) fn lock(&self) -> Result<MutexGuard<'_, Session>> {
        self.session
            .lock()
            .map_err(|_| SessionError::Internal(format!("session {} is poisoned", self.id)))
    }

    pub fn is_closed(&self) -> bool {
        self.closed.load(Ordering::Acquire)
    }

    /// This node lets the session go: nothing more is served from this handle.
    pub(super) fn let_go(&self) {
        self.released.store(true, Ordering::Release);
        self.gone.send_replace(true);
    }

    /// Turns true once this node has let the session go (see [`Handle::gone`]).
    pub fn watch_gone(&self) -> tokio::sync::watch::Receiver<bool> {
        self.gone.subscribe()
    }

    /// Reads the session. A session whose last change could not be stored is not served:
    /// what it holds in memory is ahead of what it promised.
    pub fn read<T>(&self, f: impl FnOnce(&Session) -> T) -> Result<T> {
        // Checked under the lock: a change that fails to be stored fails while holding
        // it, so a reader that waited for it sees the failure, not the unstored state.
        let s = self.lock()?;
        self.held()?;
        if self.failed.load(Ordering::Acquire) {
            return Err(SessionError::Unavailable(format!(
                "session {}: a change could not be stored; it is not served until the server \
                 restarts and recovers it",
                self.id
            )));
        }
        Ok(f(&s))
    }

    /// Applies a change and stores it (`Some` entry) before anything of it is seen: its
    /// events go out only once it is stored, and a change that could not be stored is
    /// heard by nobody (the session then refuses reads and changes).
    fn commit<T>(
        &self,
        s: &mut Session,
        change: impl FnOnce(&mut Session) -> Result<(T, Option<Entry>)>,
    ) -> Result<T> {
        s.hold_events();
        let out = change(s).and_then(|(t, entry)| {
            if let Some(e) = entry {
                self.log(s, e)?;
            }
            Ok(t)
        });
        match &out {
            Ok(_) => s.release_events(),
            Err(e) => {
                s.drop_events();
                // Refusals are decided before anything changes; an internal failure may
                // come half-way through a change.
                if e.is_internal() {
                    self.failed.store(true, Ordering::Release);
                    tracing::error!(session = %self.id, error = %e,
                        "a change failed half-way; the session is not served until a restart recovers it");
                }
            }
        }
        out
    }

    /// Refuses a session this node let go, or may have lost.
    fn held(&self) -> Result<()> {
        let lapsed = self.lease.as_ref().is_some_and(|l| !l.serving());
        if lapsed || self.released.load(Ordering::Acquire) {
            return Err(SessionError::Unavailable(format!(
                "session {}: this node no longer holds its lease; send the request again \
                 (the node that holds it answers, or this one takes it back)",
                self.id
            )));
        }
        Ok(())
    }

    fn writable(&self) -> Result<MutexGuard<'_, Session>> {
        let s = self.lock()?;
        // Each checked under the lock: a change that waited for it (a retry of the same
        // seq, say) finds a failed commit before it (and not the held answer of a step
        // that was never stored), a lease let go, or a delete.
        self.held()?;
        if self.failed.load(Ordering::Acquire) {
            return Err(SessionError::Unavailable(format!(
                "session {}: an earlier change could not be stored",
                self.id
            )));
        }
        if self.is_closed() {
            return Err(SessionError::NotFound {
                detail: format!("no session {}", self.id),
            });
        }
        Ok(s)
    }

    /// Stores an applied change before it is acknowledged, and now and then hands a
    /// snapshot to the snapshot thread (which never fails the change).
    fn log(&self, s: &mut Session, e: Entry) -> Result<()> {
        let Some(store) = &self.store else {
            return Ok(());
        };
        if let Err(e) = store.append(self.id, s.logged, &e, self.fence) {
            self.failed.store(true, Ordering::Release);
            return Err(SessionError::Unavailable(format!(
                "session {}: {e}",
                self.id
            )));
        }
        s.logged += 1;
        if let Some(snap) = &self.snapshotter {
            if self.snapshots.due(s.logged, self.id.as_u128() as u64) {
                snap.request(
                    &self.snapshots,
                    self.me.clone(),
                    s.logged,
                    s.snapshot_state(),
                );
            }
        }
        Ok(())
    }

    /// One step (`None`: a simulated world's next step). The flag is false when the answer
    /// was a retry's (nothing was stepped or stored).
    pub fn step(
        &self,
        req: Option<api::StepRequest>,
    ) -> Result<(Arc<api::StepResponse>, bool, StepCost)> {
        let mut s = self.writable()?;
        self.step_locked(&mut s, req)
    }

    /// The clock's step: only while the clock runs (checked under the same lock).
    pub fn clock_tick(&self) -> Result<Option<StepCost>> {
        let mut s = self.writable()?;
        if !s.running() || self.is_closed() {
            return Ok(None);
        }
        self.step_locked(&mut s, None)
            .map(|(_, fresh, cost)| fresh.then_some(cost))
    }

    fn step_locked(
        &self,
        s: &mut Session,
        req: Option<api::StepRequest>,
    ) -> Result<(Arc<api::StepResponse>, bool, StepCost)> {
        let (before_seq, before_ms) = (s.seq(), s.inference_ms());
        let before_searches = s.stall_stats().searches;
        let t = std::time::Instant::now();
        self.commit(s, |s| {
            let r = match req {
                Some(req) => s.step(req),
                None => s.tick(),
            }?;
            let fresh = s.seq() != before_seq;
            let cost = StepCost {
                seconds: t.elapsed().as_secs_f64(),
                inference_ms: (s.inference_ms() - before_ms).max(0.0),
                fallback_searches: s.stall_stats().searches.saturating_sub(before_searches),
            };
            let entry = if fresh {
                let request = s.last_request().cloned().ok_or_else(|| {
                    SessionError::Internal("a fresh step without its request".into())
                })?;
                Some(Entry::Step {
                    request,
                    actions: s.last_actions(),
                    response: (*r).clone(),
                })
            } else {
                None
            };
            Ok(((r, fresh, cost), entry))
        })
    }

    pub fn add_agents(&self, req: api::AddAgents) -> Result<api::ChangeAck> {
        let mut s = self.writable()?;
        self.commit(&mut s, |s| {
            Ok((s.add_agents(req.clone())?, Some(Entry::AddAgents(req))))
        })
    }

    pub fn remove_agent(&self, agent: &str) -> Result<api::ChangeAck> {
        let mut s = self.writable()?;
        let entry = Entry::RemoveAgent {
            agent: agent.to_string(),
        };
        self.commit(&mut s, |s| Ok((s.remove_agent(agent)?, Some(entry))))
    }

    pub fn set_goal(&self, agent: &str, goal: api::Pos) -> Result<api::ChangeAck> {
        let mut s = self.writable()?;
        let entry = Entry::SetGoal {
            agent: agent.to_string(),
            goal,
        };
        self.commit(&mut s, |s| Ok((s.set_goal(agent, goal)?, Some(entry))))
    }

    pub fn update_cells(&self, req: api::CellUpdates) -> Result<api::ChangeAck> {
        let mut s = self.writable()?;
        self.commit(&mut s, |s| {
            Ok((s.update_cells(req.clone())?, Some(Entry::Cells(req))))
        })
    }

    pub fn set_clock(&self, c: api::Clock) -> Result<api::Clock> {
        let mut s = self.writable()?;
        self.commit(&mut s, |s| Ok((s.set_clock(c)?, Some(Entry::Clock(c)))))
    }
}

/// What one step cost, for the server's metrics.
#[derive(Clone, Copy, Debug, Default)]
pub struct StepCost {
    /// Wall time with the session locked (planning and storing excluded: planning only).
    pub seconds: f64,
    pub inference_ms: f64,
    /// Searches the never-stuck fallback started for stalled groups in this step.
    pub fallback_searches: u64,
}

impl Snapshotted for Handle {
    fn id(&self) -> Uuid {
        self.id
    }
    fn slot(&self) -> &SnapshotSlot {
        &self.snapshots
    }
    fn closed(&self) -> bool {
        self.is_closed()
    }
    fn fence(&self) -> Fence {
        self.fence
    }
}

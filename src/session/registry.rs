//! All sessions of one server, and the clocks of the simulated ones.
//!
//! Each session sits behind its own `std::sync::Mutex`, locked only inside blocking tasks
//! (`spawn_blocking`) and never across an `.await`, so sessions step in parallel on every
//! core and planning never stalls the async runtime. The map of sessions is behind a
//! `RwLock` held only to look up, insert or remove.

use super::{Session, SessionError};
use crate::policy::onnx::PolicyModel;
use chs_api as api;
use chs_api::limits::Limits;
use std::collections::HashMap;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::{Arc, Mutex, MutexGuard, RwLock, Weak};
use std::time::Duration;
use uuid::Uuid;

/// One session and what the server keeps beside it.
pub struct Handle {
    pub id: Uuid,
    pub owner: Option<String>,
    /// Creation order, for stable listing.
    pub serial: u64,
    session: Mutex<Session>,
    closed: AtomicBool,
}

impl Handle {
    /// Locks the session. A panic while it was held (a bug) poisons it: the session is then
    /// unusable, which the caller reports as an internal error.
    pub fn lock(&self) -> Result<MutexGuard<'_, Session>, SessionError> {
        self.session
            .lock()
            .map_err(|_| SessionError::Internal(format!("session {} is poisoned", self.id)))
    }
    pub fn is_closed(&self) -> bool {
        self.closed.load(Ordering::Acquire)
    }
}

/// Why the registry refused to create a session.
#[derive(Debug, thiserror::Error)]
pub enum CreateError {
    #[error("this server holds {0} sessions, its limit; delete one first")]
    Full(u64),
    #[error(transparent)]
    Session(#[from] SessionError),
}

/// The server's sessions.
pub struct Registry {
    sessions: RwLock<HashMap<Uuid, Arc<Handle>>>,
    serial: AtomicU64,
    pub limits: Limits,
    pub model: Arc<PolicyModel>,
    /// Steps taken by all sessions (for `/metrics`).
    pub steps: AtomicU64,
}

impl Registry {
    pub fn new(model: Arc<PolicyModel>, limits: Limits) -> Arc<Registry> {
        Arc::new(Registry {
            sessions: RwLock::new(HashMap::new()),
            serial: AtomicU64::new(0),
            limits,
            model,
            steps: AtomicU64::new(0),
        })
    }

    pub fn len(&self) -> usize {
        self.sessions.read().map(|s| s.len()).unwrap_or(0)
    }
    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    /// Builds a session (CPU work: call from a blocking task) and registers it; starts its
    /// clock when it is simulated. Needs a tokio runtime for the clock.
    pub fn create(
        self: &Arc<Self>,
        req: api::CreateSession,
        owner: Option<String>,
    ) -> Result<Arc<Handle>, CreateError> {
        if self.len() as u64 >= self.limits.max_sessions {
            return Err(CreateError::Full(self.limits.max_sessions));
        }
        let session = Session::create(req, self.model.clone(), &self.limits, owner.clone())?;
        let simulated = session.is_simulated();
        let handle = Arc::new(Handle {
            id: session.id,
            owner,
            serial: self.serial.fetch_add(1, Ordering::Relaxed),
            session: Mutex::new(session),
            closed: AtomicBool::new(false),
        });
        {
            let mut map = self
                .sessions
                .write()
                .map_err(|_| SessionError::Internal("session registry poisoned".into()))?;
            if map.len() as u64 >= self.limits.max_sessions {
                return Err(CreateError::Full(self.limits.max_sessions));
            }
            map.insert(handle.id, handle.clone());
        }
        if simulated {
            if let Ok(rt) = tokio::runtime::Handle::try_current() {
                rt.spawn(clock(Arc::downgrade(&handle), Arc::downgrade(self)));
            }
        }
        Ok(handle)
    }

    /// The session `id` if the caller may see it (`owner` is the caller's token when auth
    /// is on). Another tenant's session reads as absent.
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

    /// Removes a session; subscribers are told and its clock stops.
    pub fn remove(&self, id: Uuid, owner: Option<&str>) -> Option<Arc<Handle>> {
        self.get(id, owner)?;
        let h = self.sessions.write().ok()?.remove(&id)?;
        h.closed.store(true, Ordering::Release);
        if let Ok(s) = h.lock() {
            s.close();
        }
        Some(h)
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
        let stepped = tokio::task::spawn_blocking(move || {
            let Ok(mut s) = h.lock() else { return false };
            if !s.running() || h.is_closed() {
                return false;
            }
            match s.tick() {
                Ok(_) => {
                    if let Some(r) = reg.upgrade() {
                        r.steps.fetch_add(1, Ordering::Relaxed);
                    }
                    true
                }
                Err(e) => {
                    tracing::warn!(session = %h.id, error = %e, "clock step refused; clock paused");
                    let _ = s.set_clock(api::Clock {
                        running: false,
                        interval_ms: None,
                    });
                    false
                }
            }
        })
        .await;
        if stepped.is_err() {
            tracing::error!("clock task of a session panicked");
            return;
        }
    }
}

//! Snapshots written off the session's lock, by one background thread per store.
//!
//! Exists because a snapshot is the one large write a session makes: encoding it and
//! committing it under the session's lock stalled that session's next step, and committing
//! it in the log's file stalled every other session's commit (redb has one writer per
//! file). Here the session only takes its state (a copy, under its lock) every
//! [`SNAPSHOT_EVERY`] entries and hands it over; this thread encodes it and writes it to
//! `snapshots.redb`, then drops the log entries it covers.
//!
//! A snapshot is an optimisation, never part of a step's promise: the step was durable in
//! the log before the snapshot was taken. A snapshot that cannot be written is logged and
//! tried again [`RETRY_AFTER`] entries later; the log keeps growing meanwhile, and recovery
//! replays it. Each session has at most one snapshot waiting (a newer one replaces it), so
//! a slow disk costs memory of one snapshot per session, not a queue.

use super::backend::Fence;
use super::rules::{Store, SNAPSHOT_EVERY};
use crate::session::protocol::SessionSnapshot;
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::mpsc;
use std::sync::{Arc, Mutex, Weak};
use uuid::Uuid;

/// After a failed snapshot, the next try waits for this many more log entries.
pub const RETRY_AFTER: u64 = SNAPSHOT_EVERY / 4;

/// What the snapshot thread needs of whoever holds a session (the cluster's `Handle`): a
/// trait, so that durability does not depend on the cluster that holds the sessions.
pub trait Snapshotted: Send + Sync {
    /// The session's id, its key in the store.
    fn id(&self) -> Uuid;
    /// Its snapshot bookkeeping.
    fn slot(&self) -> &SnapshotSlot;
    /// Whether it was deleted (its snapshot is then not written).
    fn closed(&self) -> bool;
    /// The fence its writes name ([`Fence`]).
    fn fence(&self) -> Fence;
}

/// The snapshot bookkeeping of one session (inside its holder, [`Snapshotted::slot`]).
#[derive(Default)]
pub struct SnapshotSlot {
    /// Log entries the stored snapshot covers.
    pub covered: AtomicU64,
    /// No snapshot is taken before the log has this many entries (set after a failure).
    retry_at: AtomicU64,
    /// The snapshot waiting for the thread: `(entries it covers, state)`.
    waiting: Mutex<Option<(u64, SessionSnapshot)>>,
}

impl SnapshotSlot {
    pub fn starting_at(covered: u64) -> Self {
        SnapshotSlot {
            covered: AtomicU64::new(covered),
            ..SnapshotSlot::default()
        }
    }

    /// Whether a session with `logged` entries should hand over a snapshot now. `phase`
    /// (from the session's id) sets each session's interval between half of
    /// [`SNAPSHOT_EVERY`] and all of it, so that fleets stepping in lockstep do not all
    /// snapshot at the same step.
    pub fn due(&self, logged: u64, phase: u64) -> bool {
        let every = SNAPSHOT_EVERY / 2 + phase % (SNAPSHOT_EVERY / 2);
        logged >= self.covered.load(Ordering::Acquire) + every
            && logged >= self.retry_at.load(Ordering::Acquire)
            && self.waiting.lock().map(|w| w.is_none()).unwrap_or(false)
    }

    /// Puts a snapshot up for writing (replacing one still waiting).
    fn put(&self, upto: u64, state: SessionSnapshot) {
        if let Ok(mut w) = self.waiting.lock() {
            *w = Some((upto, state));
        }
    }

    fn take(&self) -> Option<(u64, SessionSnapshot)> {
        self.waiting.lock().ok()?.take()
    }
}

/// What the snapshot thread shares with the sessions: the store and the counters.
pub struct Writer {
    store: Arc<Store>,
    /// Snapshots written and failed since start (for tests and metrics).
    pub written: AtomicU64,
    pub failed: AtomicU64,
}

/// The thread that writes the snapshots of one store. Dropping the last handle lets the
/// thread finish the snapshot it is writing and waits for it, so the store is closed when
/// the registry is gone.
pub struct Snapshotter {
    writer: Arc<Writer>,
    queue: Mutex<Option<mpsc::Sender<Weak<dyn Snapshotted>>>>,
    thread: Mutex<Option<std::thread::JoinHandle<()>>>,
}

impl std::ops::Deref for Snapshotter {
    type Target = Writer;
    fn deref(&self) -> &Writer {
        &self.writer
    }
}

impl Drop for Snapshotter {
    fn drop(&mut self) {
        if let Ok(mut q) = self.queue.lock() {
            q.take();
        }
        let thread = self.thread.lock().ok().and_then(|mut t| t.take());
        if let Some(t) = thread {
            // The thread itself may drop the last handle (with the last session it held).
            if t.thread().id() != std::thread::current().id() {
                let _ = t.join();
            }
        }
    }
}

impl Snapshotter {
    /// Starts the thread; it ends when the last [`Snapshotter`] handle is dropped.
    pub fn start(store: Arc<Store>) -> Arc<Snapshotter> {
        let (tx, rx) = mpsc::channel::<Weak<dyn Snapshotted>>();
        let writer = Arc::new(Writer {
            store,
            written: AtomicU64::new(0),
            failed: AtomicU64::new(0),
        });
        let w = writer.clone();
        let spawned = std::thread::Builder::new()
            .name("chs-snapshots".into())
            .spawn(move || {
                for h in rx {
                    if let Some(h) = h.upgrade() {
                        w.write(&*h);
                    }
                }
            });
        let thread = match spawned {
            Ok(t) => Some(t),
            Err(e) => {
                // Without the thread no snapshot is written: the log grows and recovery
                // replays it all. Serving goes on.
                tracing::error!(error = %e, "cannot start the snapshot thread; snapshots are off");
                None
            }
        };
        Arc::new(Snapshotter {
            writer,
            queue: Mutex::new(Some(tx)),
            thread: Mutex::new(thread),
        })
    }

    /// Hands over `state`, covering the first `upto` log entries of the session that
    /// `slot` belongs to and `holder` holds.
    pub fn request(
        &self,
        slot: &SnapshotSlot,
        holder: Weak<dyn Snapshotted>,
        upto: u64,
        state: SessionSnapshot,
    ) {
        slot.put(upto, state);
        if let Ok(q) = self.queue.lock() {
            if let Some(q) = q.as_ref() {
                let _ = q.send(holder);
            }
        }
    }
}

impl Writer {
    fn write(&self, h: &dyn Snapshotted) {
        let Some((upto, state)) = h.slot().take() else {
            return;
        };
        if h.closed() {
            return;
        }
        let stored = state
            .encode()
            .map_err(|e| format!("encode: {e}"))
            .and_then(|bytes| {
                self.store
                    .snapshot(h.id(), upto, &bytes, h.fence())
                    .map_err(|e| e.to_string())
            });
        match stored {
            Ok(()) => {
                h.slot().covered.fetch_max(upto, Ordering::AcqRel);
                self.written.fetch_add(1, Ordering::Relaxed);
            }
            Err(e) => {
                h.slot()
                    .retry_at
                    .store(upto + RETRY_AFTER, Ordering::Release);
                self.failed.fetch_add(1, Ordering::Relaxed);
                tracing::warn!(session = %h.id(), entries = upto, error = %e,
                    "snapshot not written (the steps are durable in the log); trying again later");
            }
        }
    }
}

//! Recovery: a stored session rebuilt from its snapshot and the log after it, at start-up
//! ([`Registry::recover`]) and when this node takes a session over (`takeover.rs`).
//! A session that cannot be rebuilt is reported with the reason and
//! left in the store.

use super::error::RebuildError;
use super::registry::{request_hash, Keyed, Recovery, Registry};
use crate::session::protocol::{Session, SessionSnapshot};
use crate::session::store::{Entry, Record, StoreError, Stored};
use chs_api::limits::Limits;
use std::sync::atomic::Ordering;
use std::sync::Arc;
use uuid::Uuid;

/// A stored session rebuilt, before it is served.
struct Rebuilt {
    session: Session,
    record: Record,
    /// The entries its snapshot covered.
    covered: u64,
    /// The entries replayed after the snapshot.
    replayed: u64,
}

impl Registry {
    /// Rebuilds every stored session: snapshot, then the log after it. A session that
    /// cannot be rebuilt is reported (by id, with the reason) and left in the store; an
    /// error only when the store cannot be read.
    pub fn recover(self: &Arc<Self>) -> std::result::Result<Recovery, StoreError> {
        let Some(store) = &self.store else {
            return Ok(Recovery::default());
        };
        let mut report = Recovery::default();
        for st in store.load()? {
            let key = st.key.clone();
            match self.restore(st) {
                Ok(replayed) => {
                    report.sessions += 1;
                    report.replayed += replayed;
                }
                Err(why) => report.broken.push((key, why.to_string())),
            }
        }
        Ok(report)
    }

    /// Rebuilds one stored session and serves it; returns the entries it replayed. A
    /// session that cannot be rebuilt is marked broken (it stays in the store, and this
    /// node does not try it again) and, in a cluster, its lease is given up: no node is
    /// then named as its holder, so none redirects a client to this one, which would
    /// answer 404 (each node finds it broken itself, once).
    pub(super) fn restore(self: &Arc<Self>, st: Stored) -> std::result::Result<u64, RebuildError> {
        let id = Uuid::parse_str(&st.key);
        let (key, fence) = (st.key.clone(), st.fence);
        let r = match self.rebuild(st) {
            Ok(rebuilt) => rebuilt,
            Err(why) => {
                if let (Ok(id), Ok(mut b)) = (id, self.broken.lock()) {
                    b.insert(id);
                }
                if let Some(store) = self.store.as_ref().filter(|_| self.shared()) {
                    if let Err(e) = store.release(&key, fence) {
                        tracing::warn!(session = %key, error = %e,
                            "the lease of a session that cannot be recovered was not given up");
                    }
                }
                return Err(why);
            }
        };
        let rec = &r.record;
        self.serial.fetch_max(rec.serial + 1, Ordering::Relaxed);
        if let (Some(k), Ok(mut keys)) = (&rec.idempotency_key, self.keys.lock()) {
            keys.insert(
                (rec.owner.clone(), k.clone()),
                Keyed {
                    id: rec.id,
                    request: request_hash(&rec.create),
                    deleted: None,
                },
            );
        }
        self.insert(r.session, rec.serial, r.covered, fence);
        Ok(r.replayed)
    }

    fn rebuild(&self, st: Stored) -> std::result::Result<Rebuilt, RebuildError> {
        let rec = st.record.map_err(RebuildError::Record)?;
        // A stored session was within the limits when it was created and when each logged
        // change was accepted; a limit lowered since must not make it unrecoverable. Its
        // sizes come from its own record (checked then), and its later changes meet
        // today's limits (set below, once the log is replayed).
        let sized = Limits {
            max_cells: u64::MAX,
            max_agents: u64::MAX,
            max_agent_cells: u64::MAX,
            ..self.limits
        };
        let mut s = Session::create_as(
            rec.create.clone(),
            self.model.clone(),
            &sized,
            rec.owner.clone(),
            rec.id,
            rec.created_at,
        )
        .map_err(RebuildError::Create)?;
        let mut next = 0;
        if let Some((upto, bytes)) = &st.snapshot {
            let snap = SessionSnapshot::decode(bytes).map_err(RebuildError::SnapshotDecode)?;
            s.restore(snap).map_err(RebuildError::SnapshotRestore)?;
            next = *upto;
        }
        let covered = next;
        let mut replayed = 0;
        for (n, e) in st.entries {
            if n < next {
                continue;
            }
            if n != next {
                return Err(RebuildError::Gap {
                    expected: next,
                    found: n,
                });
            }
            let e = e.map_err(|source| RebuildError::EntryDecode { n, source })?;
            let r = match e {
                Entry::Step {
                    request,
                    actions,
                    response,
                } => s.replay_step(request, &actions, response).map(|_| ()),
                Entry::AddAgents(a) => s.add_agents(a).map(|_| ()),
                Entry::RemoveAgent { agent } => s.remove_agent(&agent).map(|_| ()),
                Entry::SetGoal { agent, goal } => s.set_goal(&agent, goal).map(|_| ()),
                Entry::Cells(c) => s.update_cells(c).map(|_| ()),
                Entry::Clock(c) => s.set_clock(c).map(|_| ()),
            };
            r.map_err(|source| RebuildError::Replay { n, source })?;
            next += 1;
            replayed += 1;
        }
        s.logged = next;
        s.apply_limits(&self.limits);
        Ok(Rebuilt {
            session: s,
            record: rec,
            covered,
            replayed,
        })
    }
}

//! Recovery: a stored session rebuilt from its snapshot and the log after it, at start-up
//! ([`Registry::recover`]) and when this node takes a session over (`takeover.rs`).
//! A session that cannot be rebuilt is reported with the reason and
//! left in the store.

use super::registry::{request_hash, Keyed, Recovery, Registry};
use crate::session::protocol::{Session, SessionSnapshot};
use crate::session::store::{Entry, Stored};
use std::sync::atomic::Ordering;
use std::sync::Arc;
use uuid::Uuid;

impl Registry {
    /// Rebuilds every stored session: snapshot, then the log after it. A session that
    /// cannot be rebuilt is reported (by id, with the reason) and left in the store.
    pub fn recover(self: &Arc<Self>) -> std::result::Result<Recovery, String> {
        let Some(store) = &self.store else {
            return Ok(Recovery::default());
        };
        let mut report = Recovery::default();
        for st in store.load().map_err(|e| e.to_string())? {
            match self.restore(&st) {
                Ok(replayed) => {
                    report.sessions += 1;
                    report.replayed += replayed;
                }
                Err(why) => report.broken.push((st.key.clone(), why)),
            }
        }
        Ok(report)
    }

    /// Rebuilds one stored session and serves it; returns the entries it replayed. A
    /// session that cannot be rebuilt is marked broken (it stays in the store, and this
    /// node does not try it again).
    pub(super) fn restore(self: &Arc<Self>, st: &Stored) -> std::result::Result<u64, String> {
        let (session, serial, covered, replayed) = match self.rebuild(st) {
            Ok(rebuilt) => rebuilt,
            Err(why) => {
                if let (Ok(id), Ok(mut b)) = (Uuid::parse_str(&st.key), self.broken.lock()) {
                    b.insert(id);
                }
                return Err(why);
            }
        };
        self.serial.fetch_max(serial + 1, Ordering::Relaxed);
        if let Ok(rec) = &st.record {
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
        }
        self.insert(session, serial, covered);
        Ok(replayed)
    }

    fn rebuild(&self, st: &Stored) -> std::result::Result<(Session, u64, u64, u64), String> {
        let rec = st.record.as_ref().map_err(|e| e.clone())?;
        let mut s = Session::create_as(
            rec.create.clone(),
            self.model.clone(),
            &self.limits,
            rec.owner.clone(),
            rec.id,
            rec.created_at,
        )
        .map_err(|e| format!("its creation request no longer builds: {e}"))?;
        let mut next = 0;
        if let Some((upto, bytes)) = &st.snapshot {
            let snap = SessionSnapshot::decode(bytes)
                .map_err(|e| format!("its snapshot does not decode: {e}"))?;
            s.restore(snap)
                .map_err(|e| format!("its snapshot does not restore: {e}"))?;
            next = *upto;
        }
        let covered = next;
        let mut replayed = 0;
        for (n, e) in &st.entries {
            if *n < next {
                continue;
            }
            if *n != next {
                return Err(format!("log entry {next} is missing (found {n})"));
            }
            let e = e.as_ref().map_err(|e| e.clone())?;
            let r = match e.clone() {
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
            r.map_err(|err| format!("log entry {n} does not replay: {err}"))?;
            next += 1;
            replayed += 1;
        }
        s.logged = next;
        Ok((s, rec.serial, covered, replayed))
    }
}

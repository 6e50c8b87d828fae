//! Group commit: log appends of many sessions that arrive while a commit is in progress go
//! to the disk together, in one transaction and one fsync.
//!
//! Exists because every acknowledged step waits for its commit, and the embedded store has
//! one writer with an fsync per transaction: one transaction per step capped a server at
//! about 480 durable steps per second on this machine, whatever the cores, and a hundred
//! fleets stepping five times a second then queued for seconds. Here the first append to
//! find no commit running becomes the leader: it takes every append waiting (its own among
//! them), commits them in one [`Backend::append_many`](super::backend::Backend), and wakes
//! the others, each of which returns its own result. Nobody returns before its entry is
//! committed, so the durability contract is the backend's; only the fsyncs are shared.
//! Entries of one session never race (a session appends under its lock, one at a time).
//! A batch that fails is committed again entry by entry, so that one entry that cannot be
//! stored fails its own session only.
//!
//! Only for engines that commit a batch at once ([`Backend::batches`]): elsewhere a batch
//! would be one statement after another, and one slow entry would hold up every other.
//!
//! [`Backend::batches`]: super::backend::Backend::batches

use super::backend::{Append, StoreError};
use std::collections::HashMap;
use std::sync::{Condvar, Mutex};

/// One entry waiting.
pub type Pending = Append;

/// Tickets are handed out in order, and every entry waiting goes into the next batch, so
/// the entries waiting are exactly the tickets `done_below..next_ticket`.
#[derive(Default)]
struct State {
    waiting: Vec<Pending>,
    next_ticket: u64,
    /// Every ticket below this one is committed or failed.
    done_below: u64,
    failed: HashMap<u64, String>,
    leading: bool,
}

/// The appends waiting for a commit, and who commits them.
#[derive(Default)]
pub struct Group {
    state: Mutex<State>,
    turn: Condvar,
}

impl Group {
    /// Appends `entry` through `commit` (which writes a batch in one transaction), sharing
    /// the commit with whatever else is waiting. Returns once the entry is committed.
    pub fn append(
        &self,
        entry: Pending,
        commit: impl Fn(&[Pending]) -> Result<(), StoreError>,
    ) -> Result<(), StoreError> {
        let poisoned = |_| StoreError("the commit queue is poisoned".into());
        let mut st = self.state.lock().map_err(poisoned)?;
        let ticket = st.next_ticket;
        st.next_ticket += 1;
        st.waiting.push(entry);
        loop {
            if ticket < st.done_below {
                return match st.failed.remove(&ticket) {
                    Some(e) => Err(StoreError(e)),
                    None => Ok(()),
                };
            }
            if !st.leading {
                st.leading = true;
                let entries = std::mem::take(&mut st.waiting);
                let (from, upto) = (st.done_below, st.next_ticket);
                drop(st);
                // A commit that panics must not leave the others waiting for a leader
                // forever: the guard hands the lead back and fails the batch.
                let guard = Unwind {
                    group: self,
                    from,
                    upto,
                };
                let failures = commit_each_on_failure(&entries, &commit);
                std::mem::forget(guard);
                st = self.state.lock().map_err(poisoned)?;
                for (i, e) in failures {
                    st.failed.insert(from + i as u64, e.0);
                }
                st.done_below = upto;
                st.leading = false;
                self.turn.notify_all();
                continue;
            }
            st = self.turn.wait(st).map_err(poisoned)?;
        }
    }
}

/// Commits `entries` at once; when that fails, each on its own (the batch wrote nothing:
/// all or none). Returns the entries that failed, by index, with why.
fn commit_each_on_failure(
    entries: &[Pending],
    commit: &impl Fn(&[Pending]) -> Result<(), StoreError>,
) -> Vec<(usize, StoreError)> {
    match commit(entries) {
        Ok(()) => Vec::new(),
        Err(e) if entries.len() == 1 => vec![(0, e)],
        Err(_) => entries
            .iter()
            .enumerate()
            .filter_map(|(i, a)| commit(std::slice::from_ref(a)).err().map(|e| (i, e)))
            .collect(),
    }
}

/// Fails a batch whose commit panicked and hands the lead back (dropped only on unwind).
struct Unwind<'a> {
    group: &'a Group,
    from: u64,
    upto: u64,
}

impl Drop for Unwind<'_> {
    fn drop(&mut self) {
        let mut st = match self.group.state.lock() {
            Ok(st) => st,
            Err(p) => p.into_inner(),
        };
        for t in self.from..self.upto {
            st.failed.insert(t, "the commit failed (a panic)".into());
        }
        st.done_below = st.done_below.max(self.upto);
        st.leading = false;
        self.group.turn.notify_all();
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::sync::atomic::{AtomicUsize, Ordering};

    fn entry(key: &str, n: u64) -> Pending {
        Append {
            key: key.into(),
            n,
            bytes: Vec::new(),
            fence: Default::default(),
        }
    }

    /// Every append returns only after a commit that held it, with its own result;
    /// appends that wait together share one commit, and an entry that cannot be stored
    /// fails alone (its batch is committed again entry by entry).
    #[test]
    fn appends_share_commits_and_only_a_bad_entry_fails() {
        let g = Group::default();
        let committed = Mutex::new(Vec::new());
        let commits = AtomicUsize::new(0);
        let failed = Mutex::new(Vec::new());
        std::thread::scope(|s| {
            for t in 0..8u64 {
                let (g, committed, commits, failed) = (&g, &committed, &commits, &failed);
                s.spawn(move || {
                    for n in 0..50u64 {
                        let r = g.append(entry(&format!("s{t}"), n), |batch| {
                            commits.fetch_add(1, Ordering::Relaxed);
                            std::thread::sleep(std::time::Duration::from_micros(200));
                            if batch.iter().any(|a| a.key == "s3" && a.n == 7) {
                                return Err(StoreError("disk full".into()));
                            }
                            committed
                                .lock()
                                .unwrap()
                                .extend(batch.iter().map(|a| (a.key.clone(), a.n)));
                            Ok(())
                        });
                        let mine = (format!("s{t}"), n);
                        match r {
                            Ok(()) => assert!(
                                committed.lock().unwrap().contains(&mine),
                                "{mine:?} returned before its commit"
                            ),
                            Err(e) => {
                                assert_eq!(e.0, "disk full");
                                assert!(!committed.lock().unwrap().contains(&mine));
                                failed.lock().unwrap().push(mine);
                            }
                        }
                    }
                });
            }
        });
        let n = commits.load(Ordering::Relaxed);
        assert!(n < 400, "{n} commits for 400 appends: none shared");
        assert_eq!(*failed.lock().unwrap(), vec![("s3".to_string(), 7)]);
        assert_eq!(
            committed.lock().unwrap().len(),
            399,
            "all but the bad entry"
        );
    }

    /// A commit that panics fails its own batch and leaves the next append free to lead.
    #[test]
    fn a_panicking_commit_does_not_stall_the_others() {
        let g = Group::default();
        std::thread::scope(|s| {
            let a = s.spawn(|| {
                g.append(entry("a", 0), |_| {
                    std::thread::sleep(std::time::Duration::from_millis(100));
                    panic!("disk on fire");
                })
            });
            std::thread::sleep(std::time::Duration::from_millis(20));
            let b = g.append(entry("b", 0), |_| Ok(()));
            assert!(b.is_ok(), "{b:?}");
            assert!(a.join().is_err(), "the panic reaches its own caller");
        });
    }
}

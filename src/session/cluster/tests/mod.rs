//! Tests of [`Registry::open`] (in memory, a durable round trip, a broken stored session
//! that stops the start unless it is to be skipped) and of the commit rules of a
//! [`Handle`] (delete against a late change, events after the commit), on a [`FixedNet`].

use super::registry::*;
use crate::learned::FixedNet;
use crate::learned::{PolicyError, PolicyNet};
use crate::session::protocol::SessionError;
use chs_api as api;
use chs_api::limits::Limits;
use std::path::PathBuf;
use std::sync::atomic::Ordering;
use std::sync::Arc;

mod limits;
mod postgres;

fn net() -> Arc<dyn PolicyNet> {
    Arc::new(FixedNet::shipped_shape())
}

fn tempdir(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!(
        "chs-registry-{name}-{}-{}",
        std::process::id(),
        std::time::SystemTime::now()
            .duration_since(std::time::UNIX_EPOCH)
            .map_or(0, |t| t.as_nanos())
    ));
    let _ = std::fs::remove_dir_all(&d);
    d
}

fn request() -> api::CreateSession {
    serde_json::from_value(serde_json::json!({"map": {"kind": "rows", "rows": ["...."]}}))
        .expect("a valid request")
}

#[test]
fn open_without_a_data_dir_keeps_sessions_in_memory() {
    let (r, report) = Registry::open(net(), Limits::default(), None, false).unwrap();
    assert!(r.is_empty() && r.store.is_none());
    assert_eq!((report.sessions, report.replayed), (0, 0));
    assert!(report.broken.is_empty());
}

#[test]
fn open_recovers_what_an_earlier_registry_stored() {
    let dir = tempdir("recover");
    let id = {
        let (r, report) = Registry::open(net(), Limits::default(), Some(&dir), false).unwrap();
        assert_eq!(report.sessions, 0);
        r.create(request(), None).unwrap().id
    };
    let (r, report) = Registry::open(net(), Limits::default(), Some(&dir), false).unwrap();
    assert_eq!(report.sessions, 1);
    assert!(r.get(id, None).is_some());
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn open_stops_on_a_broken_session_unless_told_to_skip_it() {
    let dir = tempdir("broken");
    let (good, bad) = {
        let (r, _) = Registry::open(net(), Limits::default(), Some(&dir), false).unwrap();
        let good = r.create(request(), None).unwrap().id;
        let bad = r.create(request(), None).unwrap().id;
        (good, bad)
    };
    // A log entry that does not decode.
    {
        let db = redb::Database::open(dir.join("chs.redb")).unwrap();
        let tx = db.begin_write().unwrap();
        {
            let def: redb::TableDefinition<(&str, u64), &[u8]> = redb::TableDefinition::new("log");
            let mut t = tx.open_table(def).unwrap();
            t.insert((bad.to_string().as_str(), 0), b"{not json".as_slice())
                .unwrap();
        }
        tx.commit().unwrap();
    }
    let err = Registry::open(net(), Limits::default(), Some(&dir), false)
        .err()
        .expect("a broken session stops the start");
    let msg = err.to_string();
    assert!(matches!(err, OpenError::Broken { ref broken, .. } if broken.len() == 1));
    assert!(msg.starts_with("1 stored session(s) in "), "{msg}");
    assert!(
        msg.contains(&format!("  session {bad}: log entry 0 does not decode: ")),
        "{msg}"
    );
    assert!(msg.contains("--skip-broken"), "{msg}");
    let (r, report) = Registry::open(net(), Limits::default(), Some(&dir), true).unwrap();
    assert_eq!((report.sessions, report.broken.len()), (1, 1));
    assert!(r.get(good, None).is_some() && r.get(bad, None).is_none());
    let _ = std::fs::remove_dir_all(&dir);
}

fn robot() -> api::CreateSession {
    serde_json::from_value(serde_json::json!({
        "map": {"kind": "rows", "rows": ["....", "...."]},
        "agents": [{"id": "a", "start": {"row": 0, "col": 0}, "goal": {"row": 1, "col": 3}}]
    }))
    .expect("a valid request")
}

fn step(seq: u64) -> api::StepRequest {
    serde_json::from_value(serde_json::json!({"seq": seq})).expect("a valid step")
}

/// A step that comes after the delete (it waited for the session's lock, or holds an old
/// handle) finds the session gone: nothing is stored after a delete, and nobody gets a 200.
#[test]
fn a_change_after_the_delete_is_refused_and_stores_nothing() {
    let dir = tempdir("delete");
    let (r, _) = Registry::open(net(), Limits::default(), Some(&dir), false).unwrap();
    let h = r.create(robot(), None).unwrap();
    h.step(Some(step(1))).unwrap();
    assert!(r.remove(h.id, None).unwrap().is_some());
    let e = h.step(Some(step(2))).unwrap_err();
    assert!(matches!(e, SessionError::NotFound { .. }), "{e:?}");
    assert!(h.set_goal("a", api::Pos::new(1, 0)).is_err());
    assert!(
        r.remove(h.id, None).unwrap().is_none(),
        "a second delete finds nothing"
    );
    drop((r, h));
    let (r, report) = Registry::open(net(), Limits::default(), Some(&dir), false).unwrap();
    assert_eq!(report.sessions, 0, "nothing of it came back");
    assert!(r.is_empty());
    let _ = std::fs::remove_dir_all(&dir);
}

/// What a change emits goes out only once it is stored; a change that could not be stored
/// is heard by nobody, and its session is no longer served.
#[test]
fn events_wait_for_the_commit_and_a_failed_session_is_not_served() {
    let r = Registry::new(net(), Limits::default());
    let h = r.create(robot(), None).unwrap();
    let (mut rx, _) = h.read(|s| s.subscribe_from(None)).unwrap();
    {
        let mut s = h.lock().unwrap();
        s.hold_events();
        s.step(step(1)).unwrap();
        assert!(rx.try_recv().is_err(), "nothing before the commit");
        s.release_events();
    }
    let mut kinds = Vec::new();
    while let Ok(m) = rx.try_recv() {
        kinds.push(serde_json::to_value(&*m).unwrap()["type"].clone());
    }
    assert_eq!(kinds.last().unwrap(), "step_result", "{kinds:?}");
    {
        let mut s = h.lock().unwrap();
        s.hold_events();
        s.step(step(2)).unwrap();
        s.drop_events();
    }
    assert!(
        rx.try_recv().is_err(),
        "a change not stored is not heard of"
    );
    h.failed.store(true, std::sync::atomic::Ordering::Release);
    let e = h.read(|s| s.state()).unwrap_err();
    assert!(matches!(e, SessionError::Unavailable(_)), "{e:?}");
    assert!(h.step(Some(step(3))).is_err());
}

/// Waits (up to 10 s) for the snapshot thread to have written `n` snapshots.
fn wait_written(r: &Registry, n: u64) {
    let snap = r.snapshotter.as_ref().expect("a durable registry");
    let t = std::time::Instant::now();
    while snap.written.load(Ordering::Acquire) < n {
        assert!(t.elapsed().as_secs() < 10, "no snapshot written in 10 s");
        std::thread::sleep(std::time::Duration::from_millis(5));
    }
}

/// A snapshot is not part of a step's promise: when it cannot be written, the steps that
/// triggered it are acknowledged (they are in the log), the session stays served, and a
/// later snapshot goes through once the store takes it again. Recovery gives the same
/// session either way, with the held step results of the last steps.
///
/// Long (about 90 lines) because it is one story in order: steps until a snapshot fails,
/// more steps, the store healed, the snapshot written, a restart; cut in parts, each
/// part would have to rebuild the state the one before left.
#[test]
fn a_failed_snapshot_fails_no_step_and_is_tried_again() {
    use crate::session::store::RETRY_AFTER;
    use crate::session::store::SNAPSHOT_EVERY;
    let dir = tempdir("snapfail");
    let (id, state, held) = {
        let (r, _) = Registry::open(net(), Limits::default(), Some(&dir), false).unwrap();
        let h = r.create(robot(), None).unwrap();
        let store = r.store.clone().unwrap();
        store.fail_snapshots.store(true, Ordering::Release);
        let mut seq = 0;
        while seq < SNAPSHOT_EVERY + 8 {
            seq += 1;
            h.step(Some(step(seq)))
                .expect("a step with a failing snapshot");
        }
        let snap = r.snapshotter.clone().unwrap();
        let t = std::time::Instant::now();
        while snap.failed.load(Ordering::Acquire) == 0 {
            assert!(t.elapsed().as_secs() < 10, "the snapshot was never tried");
            std::thread::sleep(std::time::Duration::from_millis(5));
        }
        assert_eq!(h.snapshots.covered.load(Ordering::Acquire), 0);
        assert!(
            h.read(|s| s.seq()).unwrap() == seq,
            "the session is still served"
        );
        store.fail_snapshots.store(false, Ordering::Release);
        for _ in 0..RETRY_AFTER {
            seq += 1;
            h.step(Some(step(seq))).unwrap();
        }
        wait_written(&r, 1);
        // The thread lets go of the session (and so of the store) right after writing.
        while Arc::strong_count(&h) > 2 {
            std::thread::yield_now();
        }
        let covered = h.snapshots.covered.load(Ordering::Acquire);
        assert!(
            covered > SNAPSHOT_EVERY,
            "the retry covered {covered} entries"
        );
        for _ in 0..3 {
            seq += 1;
            h.step(Some(step(seq))).unwrap();
        }
        let held = h.read(|s| s.replay_since(seq - 10)).unwrap().expect("held");
        (h.id, h.read(|s| s.state()).unwrap(), held)
    };
    let (r, report) = Registry::open(net(), Limits::default(), Some(&dir), false).unwrap();
    assert!(
        report.replayed < SNAPSHOT_EVERY / 2,
        "replayed {} entries: only those after the snapshot",
        report.replayed
    );
    let h = r.get(id, None).unwrap();
    // Plans are made again at the next step: compare without them.
    let unplanned_state = |mut st: api::SessionState| {
        st.agents.iter_mut().for_each(|a| a.path.clear());
        st
    };
    assert_eq!(
        unplanned_state(h.read(|s| s.state()).unwrap()),
        unplanned_state(state)
    );
    let seq = h.read(|s| s.seq()).unwrap();
    let back = h
        .read(|s| s.replay_since(seq - 10))
        .unwrap()
        .expect("held after recovery");
    // Held results come back from the snapshot, or from replaying the log after it, where
    // the agents' planned paths are not known (plans are not stored).
    let unplanned = |v: Vec<Arc<crate::session::Event>>| -> Vec<api::ServerMessage> {
        v.into_iter()
            .map(|m| match m.message().clone() {
                api::ServerMessage::StepResult { result, mut agents } => {
                    agents.iter_mut().for_each(|a| a.path.clear());
                    api::ServerMessage::StepResult { result, agents }
                }
                other => other,
            })
            .collect()
    };
    assert_eq!(
        unplanned(back),
        unplanned(held),
        "reconnecting subscribers miss nothing across the restart"
    );
    let _ = std::fs::remove_dir_all(&dir);
}

/// A data directory written in another format is refused with a message that says so.
#[test]
fn a_store_of_another_format_is_refused() {
    let dir = tempdir("format");
    drop(Registry::open(net(), Limits::default(), Some(&dir), false).unwrap());
    {
        let db = redb::Database::open(dir.join("chs.redb")).unwrap();
        let tx = db.begin_write().unwrap();
        {
            let def: redb::TableDefinition<&str, u64> = redb::TableDefinition::new("meta");
            tx.open_table(def).unwrap().insert("format", 7).unwrap();
        }
        tx.commit().unwrap();
    }
    let e = Registry::open(net(), Limits::default(), Some(&dir), false)
        .err()
        .expect("refused")
        .to_string();
    assert!(
        e.contains("has format 7") && e.contains("reads format 2"),
        "{e}"
    );
    let _ = std::fs::remove_dir_all(&dir);
}

/// Keys of deleted sessions are kept for a while (a retry learns that its session was
/// deleted), and never more of them than the server holds sessions.
#[test]
fn idempotency_keys_of_deleted_sessions_are_bounded() {
    let limits = Limits {
        max_sessions: 3,
        ..Limits::default()
    };
    let r = Registry::new(net(), limits);
    for k in 0..10 {
        let key = format!("order-{k}");
        let h = match r.create_keyed(request(), None, Some(key.clone())).unwrap() {
            Created::New(h) => h,
            Created::Replayed(_) => panic!("a new key replayed"),
        };
        assert!(matches!(
            r.create_keyed(request(), None, Some(key.clone())).unwrap(),
            Created::Replayed(_)
        ));
        r.remove(h.id, None).unwrap();
        let e = r
            .create_keyed(request(), None, Some(key))
            .err()
            .expect("the key's session was deleted");
        assert!(e.to_string().contains("was deleted"), "{e}");
        assert!(
            r.keys.lock().unwrap().len() <= 3,
            "keys kept: {}",
            r.keys.lock().unwrap().len()
        );
    }
    // The oldest deleted keys were dropped: their retry makes a new session.
    assert!(matches!(
        r.create_keyed(request(), None, Some("order-0".into()))
            .unwrap(),
        Created::New(_)
    ));
}

/// A session of 4 robots on an open 6 x 6 floor, with `config` (and `world`).
fn configured(world: &str, config: serde_json::Value) -> api::CreateSession {
    let agents: Vec<serde_json::Value> = (0..4)
        .map(|i| {
            serde_json::json!({"id": format!("r{i}"), "start": {"row": i, "col": 0},
                               "goal": {"row": 5 - i, "col": 5}})
        })
        .collect();
    serde_json::from_value(serde_json::json!({
        "world": world,
        "map": {"kind": "rows", "rows": ["......", "..#...", "......", "...#..", "......", "......"]},
        "agents": agents,
        "config": config,
    }))
    .unwrap_or_else(|e| panic!("a valid request with {config}: {e}"))
}

/// The next step of a session: a simulated one observes itself, an external one's robots
/// report standing where the last answer sent them.
fn next_step(seq: u64, last: Option<&api::StepResponse>, external: bool) -> api::StepRequest {
    let agents: Vec<serde_json::Value> = match (external, last) {
        (true, Some(r)) => r
            .actions
            .iter()
            .map(|a| serde_json::json!({"id": a.id, "position": a.next}))
            .collect(),
        _ => Vec::new(),
    };
    serde_json::from_value(serde_json::json!({"seq": seq, "agents": agents})).expect("a step")
}

/// Every session option is recovered after a restart: the store replays what was logged
/// (a budgeted step depends on the clock, so recomputing it made the store refuse the
/// session), state and metrics come back as they were, and the session steps on.
///
/// Long (about 85 lines) because the table of 16 configurations is most of it, and the
/// round trip it runs on each is a few lines that read best beside the table.
#[test]
fn every_session_option_survives_a_restart() {
    let options = [
        ("external", serde_json::json!({})),
        ("external", serde_json::json!({"step_budget_ms": 0.1})),
        ("external", serde_json::json!({"step_budget_ms": 50.0})),
        ("external", serde_json::json!({"execution": "sequential"})),
        ("external", serde_json::json!({"on_target": "nothing"})),
        ("external", serde_json::json!({"knowledge": "local"})),
        ("external", serde_json::json!({"knowledge": "full"})),
        (
            "external",
            serde_json::json!({"share_period": 3, "share_range": 2}),
        ),
        ("external", serde_json::json!({"crowd_policy": "learned"})),
        (
            "external",
            serde_json::json!({"crowd_policy": "learned", "sampling": "argmax"}),
        ),
        (
            "external",
            serde_json::json!({"loop_detection": false, "seed": 7}),
        ),
        (
            "external",
            serde_json::json!({"obs_radius": 2, "crowd_range": 1, "crowd_threshold": 0}),
        ),
        ("external", serde_json::json!({"max_steps": 6})),
        ("simulated", serde_json::json!({})),
        (
            "simulated",
            serde_json::json!({"collision": "soft", "step_budget_ms": 0.1}),
        ),
        (
            "simulated",
            serde_json::json!({"collision": "block_both", "on_target": "restart"}),
        ),
    ];
    let dir = tempdir("options");
    let mut before = Vec::new();
    {
        let (r, _) = Registry::open(net(), Limits::default(), Some(&dir), false).unwrap();
        for (world, config) in &options {
            let h = r.create(configured(world, config.clone()), None).unwrap();
            let external = *world == "external";
            let mut last: Option<Arc<api::StepResponse>> = None;
            for seq in 1..=5 {
                match h.step(Some(next_step(seq, last.as_deref(), external))) {
                    Ok((resp, _, _)) => last = Some(resp),
                    Err(SessionError::Conflict { .. }) => break, // the episode is over
                    Err(e) => panic!("{config}: step {seq}: {e}"),
                }
            }
            let unplanned = |mut st: api::SessionState| {
                st.agents.iter_mut().for_each(|a| a.path.clear());
                st
            };
            let state = unplanned(h.read(|s| s.state()).unwrap());
            let mut metrics = h.read(|s| s.metrics()).unwrap();
            (metrics.step_ms_mean, metrics.step_ms_max) = (0.0, 0.0);
            before.push((h.id, config.clone(), state, metrics, last, external));
        }
    }
    let (r, report) = Registry::open(net(), Limits::default(), Some(&dir), false)
        .unwrap_or_else(|e| panic!("the store was refused: {e}"));
    assert_eq!(report.sessions, options.len());
    for (id, config, state, metrics, last, external) in before {
        let h = r
            .get(id, None)
            .unwrap_or_else(|| panic!("{config}: not recovered"));
        let st = h.read(|s| s.state()).unwrap();
        let mut st2 = st.clone();
        st2.agents.iter_mut().for_each(|a| a.path.clear());
        assert_eq!(st2, state, "{config}: another state after the restart");
        let mut m = h.read(|s| s.metrics()).unwrap();
        (m.step_ms_mean, m.step_ms_max) = (0.0, 0.0);
        assert_eq!(m, metrics, "{config}: other metrics after the restart");
        let seq = h.read(|s| s.seq()).unwrap();
        if !h.read(|s| s.state().session.done).unwrap() {
            h.step(Some(next_step(seq + 1, last.as_deref(), external)))
                .unwrap_or_else(|e| panic!("{config}: no step after the restart: {e}"));
        }
    }
    let _ = std::fs::remove_dir_all(&dir);
}

/// A retry that waits for the session's lock while the step before it fails to be stored
/// gets an error, not the held answer of the unstored step (the checks came before the
/// lock, so the waiter found the session healthy and then its retry's answer).
#[test]
fn a_retry_waiting_on_a_failed_commit_is_not_answered_200() {
    let dir = tempdir("waiter");
    let (r, _) = Registry::open(net(), Limits::default(), Some(&dir), false).unwrap();
    let h = r.create(robot(), None).unwrap();
    h.step(Some(step(1))).unwrap();
    let store = r.store.clone().unwrap();
    store.fail_appends_after_ms.store(400, Ordering::Release);
    let holder = {
        let h = h.clone();
        std::thread::spawn(move || h.step(Some(step(2))).map(|(r, ..)| r))
    };
    std::thread::sleep(std::time::Duration::from_millis(100));
    let waiter = {
        let h = h.clone();
        std::thread::spawn(move || h.step(Some(step(2))).map(|(r, ..)| r))
    };
    let (held, waited) = (holder.join().unwrap(), waiter.join().unwrap());
    assert!(held.is_err(), "the holder's step was not stored");
    assert!(
        matches!(waited, Err(SessionError::Unavailable(_))),
        "the waiter got {waited:?}"
    );
    store.fail_appends_after_ms.store(0, Ordering::Release);
    let read = h.read(|s| s.seq());
    assert!(read.is_err(), "a read after the failure got {read:?}");
    let _ = std::fs::remove_dir_all(&dir);
}

/// A net whose every run fails, as ONNX Runtime failing at inference would.
#[derive(Debug)]
struct FailingNet;

impl PolicyNet for FailingNet {
    fn window(&self) -> usize {
        15
    }

    fn hidden(&self) -> usize {
        8
    }

    fn run(
        &self,
        _: usize,
        _: &[f32],
        _: &[f32],
        _: &[f32],
        _: &mut crate::learned::Inference,
    ) -> Result<(), PolicyError> {
        Err(PolicyError::Inference {
            path: "broken.onnx".into(),
            reason: "out of memory".into(),
        })
    }
}

/// The network failing at a step is the step's error, the engine's error its source (a
/// 500, `http/error.rs`); the step may have failed half-way, so its session is no longer
/// served.
#[test]
fn a_network_failure_is_the_source_of_the_step_error_and_fails_the_session() {
    let r = Registry::new(Arc::new(FailingNet), Limits::default());
    let crowded =
        serde_json::json!({"crowd_threshold": 0, "crowd_range": 10, "crowd_policy": "learned"});
    let h = r.create(configured("simulated", crowded), None).unwrap();
    let e = (1..=4)
        .find_map(|seq| h.step(Some(step(seq))).err())
        .expect("the network ran, and failed");
    let SessionError::Policy(p) = &e else {
        panic!("not the network's error: {e:?}")
    };
    assert!(matches!(**p, PolicyError::Inference { .. }), "{p:?}");
    let source = std::error::Error::source(&e).expect("the engine's error as its source");
    assert_eq!(source.to_string(), p.to_string());
    assert_eq!(e.to_string(), p.to_string(), "the message is the engine's");
    assert!(
        h.failed.load(Ordering::Acquire),
        "a failed step fails its session"
    );
}

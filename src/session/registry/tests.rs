//! Tests of [`Registry::open`] (in memory, a durable round trip, a broken stored session
//! that stops the start unless it is to be skipped) and of the commit rules of a
//! [`Handle`] (delete against a late change, events after the commit), on a [`FixedNet`].

use super::*;
use crate::learned::FixedNet;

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
    assert!(msg.contains(&format!("  session {bad}: ")), "{msg}");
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

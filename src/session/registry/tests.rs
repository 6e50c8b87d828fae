//! Tests of [`Registry::open`]: in memory, a durable round trip, and a broken stored
//! session that stops the start unless it is to be skipped (against a [`FixedNet`]).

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

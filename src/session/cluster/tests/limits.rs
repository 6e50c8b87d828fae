//! The registry's limits: a session above limits lowered since it was stored is still
//! recovered, and racing creates stay within `max_sessions`.

use super::*;

/// A stored session whose fleet and map are above limits lowered since it was created
/// (`--max-agents`, `--max-cells`, `--max-agent-cells` at a restart) is recovered and
/// steps on; what it asks for from then on meets the new limits. Fails without the
/// recovery's own sizes: the restart refused the store.
#[test]
fn a_session_above_limits_lowered_since_is_recovered() {
    let dir = tempdir("lowered");
    let big: api::CreateSession = serde_json::from_value(serde_json::json!({
        "map": {"kind": "rows", "rows": ["......", "......"]},
        "agents": [
            {"id": "a", "start": {"row": 0, "col": 0}, "goal": {"row": 1, "col": 5}},
            {"id": "b", "start": {"row": 1, "col": 0}, "goal": {"row": 0, "col": 5}},
            {"id": "c", "start": {"row": 0, "col": 2}, "goal": {"row": 1, "col": 2}}
        ]
    }))
    .expect("a valid request");
    let id = {
        let (r, _) = Registry::open(net(), Limits::default(), Some(&dir), false).unwrap();
        let h = r.create(big, None).unwrap();
        h.step(Some(step(1))).unwrap();
        h.id
    };
    let lowered = Limits {
        max_agents: 2,
        max_cells: 8,
        max_agent_cells: 16,
        ..Limits::default()
    };
    let (r, report) = Registry::open(net(), lowered, Some(&dir), false).unwrap();
    assert!(report.broken.is_empty(), "{:?}", report.broken);
    let h = r.get(id, None).expect("recovered");
    assert_eq!(h.step(Some(step(2))).unwrap().0.seq, 2);
    let more: api::AddAgents = serde_json::from_value(serde_json::json!({
        "agents": [{"id": "d", "start": {"row": 1, "col": 3}, "goal": {"row": 0, "col": 3}}]
    }))
    .unwrap();
    let e = h.add_agents(more).unwrap_err();
    assert!(matches!(e, SessionError::Limit { .. }), "{e:?}");
    let _ = std::fs::remove_dir_all(&dir);
}

/// Creates racing each other cannot pass `max_sessions` together: each holds its place
/// from the check until its session is in (without the count of places being filled, all
/// eight passed the check while the first was still being built).
#[test]
fn racing_creates_stay_within_max_sessions() {
    let limits = Limits {
        max_sessions: 2,
        ..Limits::default()
    };
    let r = Registry::new(net(), limits);
    let big = || -> api::CreateSession {
        serde_json::from_value(serde_json::json!({
            "map": {"kind": "generate", "generator": "random", "width": 200, "height": 200,
                    "density": 0.2, "seed": 1},
            "random_agents": {"count": 64, "seed": 2}
        }))
        .expect("a valid request")
    };
    let start = std::sync::Barrier::new(8);
    let outcomes: Vec<bool> = std::thread::scope(|s| {
        let handles: Vec<_> = (0..8)
            .map(|_| {
                s.spawn(|| {
                    start.wait();
                    match r.create(big(), None) {
                        Ok(_) => true,
                        Err(CreateError::Full(2)) => false,
                        Err(e) => panic!("{e}"),
                    }
                })
            })
            .collect();
        handles.into_iter().map(|h| h.join().unwrap()).collect()
    });
    assert_eq!(outcomes.iter().filter(|ok| **ok).count(), 2, "{outcomes:?}");
    assert_eq!(r.len(), 2);
    assert_eq!(
        r.pending.load(Ordering::Acquire),
        0,
        "every place was given back"
    );
}

//! Sessions driven without ONNX Runtime: every session here plans with
//! [`FixedNet`](crate::learned::FixedNet), a deterministic goal-seeking net of the shipped
//! model's shape. These tests pin the session's promises (refusals change nothing, a retry
//! gets the same answer, events come in order, a snapshot restores the session); the
//! shipped model's tests in `tests/` stay the integration layer.

use super::error::Result;
use super::*;
use crate::learned::FixedNet;
use chs_api as api;
use chs_api::limits::Limits;
use std::sync::Arc;

fn net() -> Arc<dyn crate::learned::PolicyNet> {
    Arc::new(FixedNet::shipped_shape())
}

fn agent(id: &str, start: (u32, u32), goal: (u32, u32)) -> api::AgentSpec {
    api::AgentSpec {
        id: id.into(),
        start: api::Pos::new(start.0, start.1),
        goal: api::Pos::new(goal.0, goal.1),
        heading: None,
    }
}

/// A 5 x 5 floor with one wall cell at (2, 2).
fn floor() -> api::MapSource {
    let rows = [".....", ".....", "..#..", ".....", "....."];
    api::MapSource::Rows {
        rows: rows.iter().map(|r| r.to_string()).collect(),
    }
}

fn request(world: api::World, agents: Vec<api::AgentSpec>) -> api::CreateSession {
    api::CreateSession {
        name: Some("test".into()),
        world,
        map: floor(),
        agents,
        random_agents: None,
        config: api::SessionConfig::default(),
    }
}

fn two_robots() -> Vec<api::AgentSpec> {
    vec![agent("r1", (0, 0), (0, 4)), agent("r2", (4, 0), (4, 4))]
}

fn create(req: api::CreateSession) -> Result<Session> {
    Session::create(req, net(), &Limits::default(), None)
}

fn external() -> Session {
    create(request(api::World::External, two_robots())).unwrap()
}

fn simulated() -> Session {
    create(request(api::World::Simulated, two_robots())).unwrap()
}

fn report(id: &str, row: u32, col: u32) -> api::AgentReport {
    api::AgentReport {
        id: id.into(),
        position: api::Pos::new(row, col),
        window: None,
        goal: None,
        hold: false,
        heading: None,
    }
}

fn step(seq: u64, agents: Vec<api::AgentReport>) -> api::StepRequest {
    api::StepRequest {
        seq,
        agents,
        cells: Vec::new(),
    }
}

/// The field a refusal names.
fn field_of(e: &SessionError) -> Option<&str> {
    match e {
        SessionError::Invalid { field, .. } => field.as_deref(),
        SessionError::Limit { field, .. } => Some(field),
        _ => None,
    }
}

#[test]
fn create_builds_the_fleet_it_was_asked_for() {
    let s = external();
    let st = s.state();
    assert_eq!(st.session.name.as_deref(), Some("test"));
    assert_eq!((st.session.width, st.session.height), (5, 5));
    assert_eq!(
        (st.session.agents, st.session.seq, st.session.step),
        (2, 0, 0)
    );
    assert_eq!(st.agents[1].id, "r2");
    assert_eq!(st.agents[1].position, api::Pos::new(4, 0));
    assert!(!s.is_simulated() && !s.running());
    // The floor plan's walls are known up front in an external world; free cells are not.
    assert_eq!(s.snapshot().known[2], "??#??");
    assert_eq!(s.snapshot().truth, None);

    let mut req = request(api::World::Simulated, vec![agent("x", (0, 0), (4, 4))]);
    req.random_agents = Some(api::RandomFleet { count: 3, seed: 1 });
    req.config.step_interval_ms = Some(50);
    let s = create(req).unwrap();
    let ids: Vec<String> = s.state().agents.into_iter().map(|a| a.id).collect();
    assert_eq!(ids, ["x", "a0", "a1", "a2"]);
    assert!(s.is_simulated() && s.running());
    assert_eq!(s.interval_ms(), 50);
}

#[test]
fn create_refuses_bad_input_naming_field_and_agent() {
    let ext = api::World::External;
    let sim = api::World::Simulated;
    let refused = |req: api::CreateSession| create(req).err().expect("refused");
    let mut long = request(ext, two_robots());
    long.name = Some("n".repeat(101));
    assert_eq!(field_of(&refused(long)), Some("name"));

    let mut cfg = request(ext, two_robots());
    cfg.config.obs_radius = 0;
    let e = refused(cfg);
    assert_eq!(field_of(&e), Some("config.obs_radius"));
    assert_eq!(e.to_string(), "obs_radius must be in 1..=10, got 0");

    let mut restart = request(ext, two_robots());
    restart.config.on_target = api::OnTarget::Restart;
    assert_eq!(field_of(&refused(restart)), Some("config.on_target"));

    let twice = request(
        ext,
        vec![agent("a", (0, 0), (0, 4)), agent("a", (1, 0), (1, 4))],
    );
    let e = refused(twice);
    assert_eq!(field_of(&e), Some("agents[1].id"));
    assert!(matches!(&e, SessionError::Invalid { agent: Some(a), .. } if a == "a"));

    let wall = refused(request(ext, vec![agent("w", (2, 2), (0, 0))]));
    assert_eq!(wall.to_string(), "start (row 2, col 2) is a blocked cell");
    let same = refused(request(
        ext,
        vec![agent("p", (0, 0), (1, 1)), agent("q", (0, 0), (3, 3))],
    ));
    assert_eq!(field_of(&same), Some("agents[1].start"));

    // A shared goal (a station) is no error, in either world (docs/shared-goals.md).
    for world in [ext, sim] {
        let mut shared = request(
            world,
            vec![agent("p", (0, 0), (3, 3)), agent("q", (1, 0), (3, 3))],
        );
        shared.config.on_target = api::OnTarget::Nothing;
        assert!(create(shared).is_ok());
    }

    let mut crowd = request(sim, Vec::new());
    crowd.random_agents = Some(api::RandomFleet { count: 30, seed: 0 });
    assert_eq!(field_of(&refused(crowd)), Some("random_agents.count"));

    let limits = Limits {
        max_agents: 1,
        ..Limits::default()
    };
    let e = Session::create(request(sim, two_robots()), net(), &limits, None)
        .err()
        .unwrap();
    assert!(
        matches!(&e, SessionError::Limit { field, .. } if field == "agents"),
        "{e:?}"
    );

    let mut bad_row = request(sim, Vec::new());
    bad_row.map = api::MapSource::Rows {
        rows: vec!["..x".into()],
    };
    let e = refused(bad_row);
    assert_eq!(field_of(&e), Some("map.rows[0]"));
}

#[test]
fn a_simulated_goal_behind_walls_is_refused_by_agent() {
    let mut req = request(api::World::Simulated, vec![agent("in", (0, 0), (0, 2))]);
    req.map = api::MapSource::Rows {
        rows: vec![".#.".into()],
    };
    match create(req).err().unwrap() {
        SessionError::Invalid {
            field,
            agent,
            detail,
        } => {
            assert_eq!(field.as_deref(), Some("agents[0]"));
            assert_eq!(agent.as_deref(), Some("in"));
            assert!(detail.starts_with("agent \"in\": "), "{detail}");
        }
        other => panic!("{other:?}"),
    }
}

#[test]
fn a_retry_gets_the_same_answer_and_older_seqs_are_refused() {
    let mut s = external();
    let e = s.step(step(0, Vec::new())).unwrap_err();
    assert_eq!(field_of(&e), Some("seq"));
    let first = s.step(step(1, vec![report("r1", 0, 0)])).unwrap();
    let again = s.step(step(1, vec![report("r1", 0, 0)])).unwrap();
    assert!(
        Arc::ptr_eq(&first, &again),
        "a retry is answered from the cache"
    );
    assert_eq!(s.summary().step, 1);
    let other = s.step(step(1, Vec::new())).unwrap_err();
    assert!(matches!(other, SessionError::Conflict { .. }), "{other:?}");
    for seq in 2..=5 {
        s.step(step(seq, Vec::new())).unwrap();
    }
    let old = s.step(step(3, Vec::new())).unwrap_err();
    assert_eq!(
        old.to_string(),
        "seq 3 is older than the last accepted seq 5; the next seq is 6"
    );
    assert_eq!((s.seq(), s.summary().step), (5, 5));
}

/// `seq` is contiguous: one that skips ahead is refused, names the next one and changes
/// nothing (a gap let a client jump to u64::MAX - 1 and block the session for good).
#[test]
fn a_seq_that_skips_ahead_is_refused_and_names_the_next_one() {
    let mut s = external();
    let e = s.step(step(2, Vec::new())).unwrap_err();
    assert!(matches!(e, SessionError::Conflict { .. }), "{e:?}");
    assert!(e.to_string().contains("the next one is 1"), "{e}");
    s.step(step(1, Vec::new())).unwrap();
    for skip in [3, 7, u64::MAX - 1, u64::MAX] {
        let e = s.step(step(skip, Vec::new())).unwrap_err();
        assert!(matches!(e, SessionError::Conflict { .. }), "{skip}: {e:?}");
        assert!(e.to_string().contains("the next one is 2"), "{e}");
    }
    assert_eq!((s.seq(), s.summary().step), (1, 1));
    s.step(step(2, Vec::new())).unwrap();
}

#[test]
fn a_refused_step_changes_nothing() {
    let mut s = external();
    let before = s.state();
    let cases = [
        (
            vec![report("r1", 0, 1), report("r2", 2, 0)],
            "agents[1].position",
        ),
        (vec![report("r1", 0, 1), report("r1", 0, 1)], "agents[1].id"),
        (vec![report("ghost", 0, 0)], "agents[0].id"),
        (vec![report("r1", 9, 9)], "agents[0].position"),
    ];
    for (reports, field) in cases {
        let e = s.step(step(1, reports)).unwrap_err();
        assert_eq!(field_of(&e), Some(field), "{e:?}");
    }
    let mut window = report("r1", 0, 0);
    window.window = Some(vec!["...".into()]);
    let e = s.step(step(1, vec![window])).unwrap_err();
    assert_eq!(field_of(&e), Some("agents[0].window"));
    let mut cells = step(1, Vec::new());
    cells.cells.push(api::CellUpdate {
        row: 5,
        col: 0,
        blocked: true,
    });
    assert_eq!(field_of(&s.step(cells).unwrap_err()), Some("cells[0]"));
    assert_eq!(s.state(), before);
    assert_eq!(s.metrics().steps, 0);

    let mut sim = simulated();
    let e = sim.step(step(1, vec![report("r1", 0, 0)])).unwrap_err();
    assert_eq!(field_of(&e), Some("agents"));
    assert_eq!(sim.seq(), 0);
}

#[test]
fn a_simulated_session_ticks_to_the_end_of_its_episode() {
    let mut s = simulated();
    let (mut rx, backlog) = s.subscribe_from(None);
    assert!(matches!(
        backlog[0].message(),
        api::ServerMessage::Snapshot { .. }
    ));
    let mut arrived = Vec::new();
    while !s.is_done() {
        let r = s.tick().unwrap();
        arrived.extend(r.arrived.iter().cloned());
        assert!(s.seq() < 50, "the fixed net reaches both goals");
    }
    arrived.sort();
    assert_eq!(arrived, ["r1", "r2"]);
    assert_eq!(s.metrics().arrivals, 2);
    assert!(s.summary().done);
    let over = s.tick().unwrap_err();
    assert!(matches!(over, SessionError::Conflict { .. }), "{over:?}");
    // The last event of a step is its result; an arrival comes before it.
    let mut last = None;
    let mut saw_arrival = false;
    while let Ok(m) = rx.try_recv() {
        if let api::ServerMessage::Arrival { .. } = m.message() {
            saw_arrival = true;
        }
        last = Some(m);
    }
    assert!(saw_arrival);
    assert!(
        matches!(last.as_deref().map(|e| e.message()), Some(api::ServerMessage::StepResult { result, .. }) if result.done)
    );
    assert!(matches!(
        external().tick(),
        Err(SessionError::Conflict { .. })
    ));
}

#[test]
fn the_first_step_switches_every_agent_into_its_mode_before_the_result() {
    let mut s = external();
    let mut rx = s.subscribe_from(Some(0)).0;
    let r = s.step(step(1, Vec::new())).unwrap();
    assert_eq!(r.actions.len(), 2);
    let kinds: Vec<&str> = std::iter::from_fn(|| rx.try_recv().ok())
        .map(|m| match m.message() {
            api::ServerMessage::ModeSwitch { .. } => "switch",
            api::ServerMessage::StepResult { .. } => "result",
            _ => "other",
        })
        .collect();
    assert_eq!(kinds, ["switch", "switch", "result"]);
    // Held for reconnecting clients.
    assert!(s.result_for(1).is_some());
    assert_eq!(s.replay_since(0).map(|v| v.len()), Some(1));
    assert_eq!(s.replay_since(1).map(|v| v.len()), Some(0));
}

#[test]
fn fleet_changes_check_everything_first() {
    let mut s = external();
    let ack = s
        .add_agents(api::AddAgents {
            agents: vec![agent("r3", (1, 1), (3, 3))],
        })
        .unwrap();
    assert_eq!(ack.agents, 3);
    // The second agent is refused, so the first is not added either.
    let e = s
        .add_agents(api::AddAgents {
            agents: vec![agent("r4", (1, 3), (3, 1)), agent("r5", (1, 3), (0, 2))],
        })
        .unwrap_err();
    assert_eq!(field_of(&e), Some("agents[1].start"));
    assert_eq!(s.summary().agents, 3);

    let e = s.set_goal("r1", api::Pos::new(2, 2)).unwrap_err();
    assert_eq!(e.to_string(), "goal (row 2, col 2) is a blocked cell");
    assert!(matches!(
        s.set_goal("nobody", api::Pos::new(0, 0)),
        Err(SessionError::NotFound { .. })
    ));
    s.set_goal("r1", api::Pos::new(0, 3)).unwrap();
    assert_eq!(s.state().agents[0].goal, api::Pos::new(0, 3));

    assert_eq!(s.remove_agent("r3").unwrap().agents, 2);
    assert!(matches!(
        s.remove_agent("r3"),
        Err(SessionError::NotFound { .. })
    ));

    let outside = api::CellUpdates {
        cells: vec![api::CellUpdate {
            row: 0,
            col: 7,
            blocked: true,
        }],
    };
    assert_eq!(
        field_of(&s.update_cells(outside).unwrap_err()),
        Some("cells[0]")
    );
    let version = s.summary().map_version;
    let wall = api::CellUpdates {
        cells: vec![api::CellUpdate {
            row: 3,
            col: 3,
            blocked: true,
        }],
    };
    let mut rx = s.subscribe_from(Some(0)).0;
    assert!(s.update_cells(wall).unwrap().map_version > version);
    assert!(matches!(
        rx.try_recv().unwrap().message(),
        api::ServerMessage::MapDelta(_)
    ));
    let e = s.set_goal("r2", api::Pos::new(3, 3)).unwrap_err();
    assert_eq!(e.to_string(), "goal (row 3, col 3) is known to be blocked");
    let deltas = s.deltas_since(version).unwrap().expect("held");
    assert_eq!(deltas.deltas.len(), 1);
    assert_eq!(
        field_of(&s.deltas_since(deltas.version + 1).unwrap_err()),
        Some("since")
    );
}

#[test]
fn the_clock_runs_simulated_worlds_only_and_checks_before_it_changes() {
    let clock = |running, interval_ms| api::Clock {
        running,
        interval_ms,
    };
    assert!(matches!(
        external().set_clock(clock(true, None)),
        Err(SessionError::Conflict { .. })
    ));
    let mut s = simulated();
    let e = s.set_clock(clock(true, Some(5))).unwrap_err();
    assert_eq!(e.to_string(), "interval_ms must be in 10..=60000, got 5");
    let on = s.set_clock(clock(true, Some(40))).unwrap();
    assert_eq!(on, clock(true, Some(40)));
    assert!(s.running());
    while !s.is_done() {
        s.tick().unwrap();
    }
    assert!(!s.running(), "the clock stops at the end of the episode");
    let e = s.set_clock(clock(true, Some(80))).unwrap_err();
    assert!(matches!(e, SessionError::Conflict { .. }));
    assert_eq!(s.interval_ms(), 40, "a refused change leaves the interval");
}

#[test]
fn a_snapshot_restores_the_session_it_was_taken_of() {
    let req = request(api::World::External, two_robots());
    let mut s = Session::create(req.clone(), net(), &Limits::default(), None).unwrap();
    for seq in [1, 3, 5] {
        let r = s.step(step(seq, Vec::new())).unwrap();
        let reports = r
            .actions
            .iter()
            .map(|a| report(&a.id, a.next.row, a.next.col))
            .collect();
        s.step(step(seq + 1, reports)).unwrap();
    }
    s.remove_agent("r2").unwrap();
    let bytes = s.snapshot_state().encode().unwrap();
    let mut back =
        Session::create_as(req, net(), &Limits::default(), None, s.id, s.created_at).unwrap();
    back.restore(SessionSnapshot::decode(&bytes).unwrap())
        .unwrap();
    // Plans are not part of a snapshot: they are made again at the next step.
    let unplanned = |s: &Session| {
        let mut st = s.state();
        st.agents.iter_mut().for_each(|a| a.path.clear());
        st
    };
    assert_eq!(unplanned(&back), unplanned(&s));
    assert_eq!(back.snapshot(), s.snapshot());
    assert_eq!(back.metrics().arrivals, s.metrics().arrivals);
    // The last step's answer survives: a retry gets it, an older seq is refused.
    let last = s.last_request().cloned().unwrap();
    assert_eq!(back.step(last.clone()).unwrap(), s.step(last).unwrap());
    assert!(matches!(
        back.step(step(2, Vec::new())),
        Err(SessionError::Conflict { .. })
    ));
}

#[test]
fn a_replayed_step_must_give_the_logged_outcome() {
    let mut s = simulated();
    let r = s.tick().unwrap();
    let (req, actions) = (s.last_request().cloned().unwrap(), s.last_actions());
    let mut again = simulated();
    assert_eq!(
        again
            .replay_step(req.clone(), &actions, (*r).clone())
            .unwrap(),
        r
    );
    let mut short = simulated();
    let e = short
        .replay_step(req, &actions[..1], (*r).clone())
        .unwrap_err();
    assert!(matches!(e, SessionError::Internal(_)));
    assert_eq!(
        short.seq(),
        0,
        "a log entry that does not fit changes nothing"
    );
}

/// A simulated session's snapshot decodes and restores (bincode reads no internally
/// tagged enums nor skipped fields: the simulator's state must have neither).
#[test]
fn a_simulated_session_snapshot_round_trips_through_bincode() {
    let req: chs_api::CreateSession = serde_json::from_value(serde_json::json!({
        "world": "simulated", "map": {"kind": "generate", "generator": "random",
        "width": 12, "height": 12, "density": 0.2, "seed": 3},
        "random_agents": {"count": 4, "seed": 3},
        "config": {"on_target": "restart", "max_steps": 0}}))
    .unwrap();
    let net = Arc::new(crate::learned::FixedNet::shipped_shape());
    let limits = chs_api::limits::Limits::default();
    let mut s = Session::create(req.clone(), net.clone(), &limits, None).unwrap();
    for _ in 0..5 {
        s.tick().unwrap();
    }
    let bytes = s.snapshot_state().encode().unwrap();
    let mut back = Session::create_as(req, net, &limits, None, s.id, s.created_at).unwrap();
    back.restore(SessionSnapshot::decode(&bytes).unwrap())
        .unwrap();
    assert_eq!(s.state().session, back.state().session);
}

#[test]
fn the_network_decides_only_when_the_session_asks_for_it() {
    // Every robot counts as crowded (threshold 0, range 10), so each has a policy mode to
    // be decided. By default the planner decides and the network never runs; with
    // `crowd_policy: learned` it breaks the ties among the robots' best moves.
    let inferences = |crowd_policy: api::CrowdPolicy| {
        let mut req = request(api::World::Simulated, Vec::new());
        req.random_agents = Some(api::RandomFleet { count: 6, seed: 2 });
        req.config.crowd_threshold = 0;
        req.config.crowd_range = 10;
        req.config.crowd_policy = crowd_policy;
        let mut s = create(req).unwrap();
        for _ in 0..4 {
            if s.tick().is_err() {
                break; // the episode ended
            }
        }
        let m = s.metrics();
        assert!(m.crowded_steps > 0, "nobody was crowded: {m:?}");
        m.policy_inferences
    };
    assert_eq!(inferences(api::CrowdPolicy::Planner), 0);
    assert!(inferences(api::CrowdPolicy::Learned) > 0);
    assert_eq!(
        api::SessionConfig::default().crowd_policy,
        api::CrowdPolicy::Planner
    );
}

/// Robots that turn: a replay from the log (which holds the commands) turns and moves
/// them as the live steps did, and a snapshot keeps their headings.
#[test]
fn a_rotating_session_replays_its_commands_and_keeps_its_headings() {
    let rotating = || {
        let mut req = request(api::World::Simulated, two_robots());
        req.config.motion = api::Motion::Rotate;
        create(req).unwrap()
    };
    let mut live = rotating();
    let mut again = rotating();
    while !live.is_done() {
        let r = live.tick().unwrap();
        let (req, commands) = (live.last_request().cloned().unwrap(), live.last_actions());
        assert!(
            commands.iter().all(|&c| c <= 3),
            "LoRR's indices: {commands:?}"
        );
        assert_eq!(again.replay_step(req, &commands, (*r).clone()).unwrap(), r);
    }
    assert_eq!(again.state().agents, live.state().agents);
    assert!(live.state().agents.iter().all(|a| a.heading.is_some()));
    let mut back = rotating();
    back.restore(live.snapshot_state()).unwrap();
    let headings = |s: &Session| {
        s.state()
            .agents
            .iter()
            .map(|a| a.heading)
            .collect::<Vec<_>>()
    };
    assert_eq!(headings(&back), headings(&live));
}

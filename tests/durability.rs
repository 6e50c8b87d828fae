//! Durable sessions: the real `chs serve` process, killed with SIGKILL mid-run and
//! restarted on the same store: each test runs on the embedded store (a data directory)
//! and, named `postgres_...`, on a PostgreSQL database when `CHS_TEST_POSTGRES` names a
//! server (`bash scripts/pg.sh cargo test --test durability postgres`; skipped, saying
//! so, without one).

mod common;

use chs::maps::Instance;
use chs::sim::{Env, FleetObs, SimConfig};
use common::process::{start_on, StoreAt};
use common::{apply, pg, reports};
use serde_json::{json, Value};

fn client() -> reqwest::blocking::Client {
    reqwest::blocking::Client::builder()
        .timeout(std::time::Duration::from_secs(30))
        .build()
        .unwrap()
}

fn get(c: &reqwest::blocking::Client, url: String) -> Value {
    c.get(url).send().unwrap().json().unwrap()
}

fn post(c: &reqwest::blocking::Client, url: String, body: &Value) -> (u16, Value) {
    let r = c.post(url).json(body).send().unwrap();
    let st = r.status().as_u16();
    (st, r.json().unwrap_or(Value::Null))
}

#[test]
fn a_killed_server_loses_no_acknowledged_step_and_applies_none_twice() {
    let dir = tempdir("crash");
    killed_server(&StoreAt::Dir(dir.clone()));
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn postgres_a_killed_server_loses_no_acknowledged_step_and_applies_none_twice() {
    if let Some(url) = pg::fresh_database("killed") {
        killed_server(&StoreAt::Postgres(url));
    }
}

fn killed_server(at: &StoreAt) {
    let c = client();
    let p = start_on(at, &[]).unwrap();
    // An external fleet of 8 robots on 16 x 16, lifelong (on_target nothing + new goals).
    let inst = Instance::random(16, 0.2, 8, 21).unwrap();
    let ids: Vec<String> = (0..8).map(|i| format!("r{i}")).collect();
    let agents: Vec<Value> = (0..8)
        .map(|i| {
            json!({"id": ids[i], "start": {"row": inst.starts[i].row, "col": inst.starts[i].col},
            "goal": {"row": inst.goals[i].row, "col": inst.goals[i].col}})
        })
        .collect();
    let (st, v) = post(
        &c,
        format!("{}/v1/sessions", p.base),
        &json!({"map": {"kind": "rows", "rows": vec![".".repeat(16); 16]}, "agents": agents,
                "config": {"on_target": "nothing"}}),
    );
    assert_eq!(st, 201, "{v}");
    let id = v["session"]["id"].as_str().unwrap().to_string();
    // A simulated session beside it, long enough to be snapshotted and compacted.
    let (st, v) = post(
        &c,
        format!("{}/v1/sessions", p.base),
        &json!({"world": "simulated", "map": {"kind": "generate", "generator": "random",
            "width": 20, "height": 20, "density": 0.2, "seed": 3},
            "random_agents": {"count": 10, "seed": 3}, "config": {"on_target": "restart", "max_steps": 0}}),
    );
    assert_eq!(st, 201, "{v}");
    let sim = v["session"]["id"].as_str().unwrap().to_string();
    let keyed = json!({"map": {"kind": "rows", "rows": ["..."]}});
    let k1 = c
        .post(format!("{}/v1/sessions", p.base))
        .header("Idempotency-Key", "order-7")
        .json(&keyed)
        .send()
        .unwrap()
        .json::<Value>()
        .unwrap();
    for seq in 1..=300 {
        let (st, _) = post(
            &c,
            format!("{}/v1/sessions/{sim}/step", p.base),
            &json!({"seq": seq}),
        );
        assert_eq!(st, 200);
    }
    let sim_before = get(&c, format!("{}/v1/sessions/{sim}", p.base));
    let mut env = common::floor(&inst);
    let mut obs = FleetObs::default();
    let mut acked: Vec<Value> = Vec::new();
    let mut bodies: Vec<Value> = Vec::new();
    let mut seq = 0u64;
    // 40 acknowledged steps, with a dynamic obstacle and a new goal among them.
    while seq < 40 {
        seq += 1;
        if seq == 10 {
            let (st, _) = post(
                &c,
                format!("{}/v1/sessions/{id}/cells", p.base),
                &json!({"cells": [{"row": 0, "col": 0, "blocked": true}]}),
            );
            assert_eq!(st, 200);
        }
        if seq == 20 {
            let g = inst.starts[0];
            let r = c
                .put(format!("{}/v1/sessions/{id}/agents/r0/goal", p.base))
                .json(&json!({"goal": {"row": g.row, "col": g.col}}))
                .send()
                .unwrap();
            assert_eq!(r.status(), 200);
        }
        let body = json!({"seq": seq, "agents": reports(&env, &ids, &mut obs)});
        let (st, r) = post(&c, format!("{}/v1/sessions/{id}/step", p.base), &body);
        assert_eq!(st, 200, "{r}");
        apply(&mut env, &r, &ids);
        acked.push(r);
        bodies.push(body);
    }
    let map40 = get(&c, format!("{}/v1/sessions/{id}/map", p.base));
    // Step 41 is sent, and the server is killed while (or right after) it runs.
    seq += 1;
    let inflight = json!({"seq": seq, "agents": reports(&env, &ids, &mut obs)});
    let url = format!("{}/v1/sessions/{id}/step", p.base);
    let body = inflight.clone();
    let sender = std::thread::spawn(move || {
        client()
            .post(url)
            .json(&body)
            .send()
            .ok()
            .map(|r| r.status().as_u16())
    });
    // The kill lands before, during or after the step, depending on timing: each outcome
    // is checked below.
    std::thread::sleep(std::time::Duration::from_micros(300));
    p.kill9();
    let answered41 = sender.join().unwrap() == Some(200);

    let p = start_on(at, &[]).unwrap();
    let state = get(&c, format!("{}/v1/sessions/{id}", p.base));
    let stored = state["session"]["seq"].as_u64().unwrap();
    assert!(
        stored == 40 || stored == 41,
        "acknowledged seq 40, the store has {stored}"
    );
    eprintln!("after the kill the store holds seq {stored} (41 answered: {answered41})");
    assert!(
        stored == 41 || !answered41,
        "seq 41 was acknowledged, the store has {stored}"
    );
    assert_eq!(
        state["session"]["step"].as_u64().unwrap(),
        stored,
        "one step per seq"
    );
    // Every robot is where the acknowledged actions put it (or one step on, if 41 was stored).
    // The retry of the last acknowledged step gives the acknowledged answer.
    if stored == 40 {
        let m = get(&c, format!("{}/v1/sessions/{id}/map", p.base));
        assert_eq!(m, map40, "the shared map survives, version and all");
        let (st, r) = post(
            &c,
            format!("{}/v1/sessions/{id}/step", p.base),
            bodies.last().unwrap(),
        );
        assert_eq!(st, 200);
        assert_eq!(
            &r,
            acked.last().unwrap(),
            "the acknowledged response survives"
        );
    }
    // The controller retries 41 (it never got an answer): applied exactly once either way.
    let (st, r41) = post(&c, format!("{}/v1/sessions/{id}/step", p.base), &inflight);
    assert_eq!(st, 200, "{r41}");
    let (st, again) = post(&c, format!("{}/v1/sessions/{id}/step", p.base), &inflight);
    assert_eq!((st, &again), (200, &r41));
    let state = get(&c, format!("{}/v1/sessions/{id}", p.base));
    assert_eq!(state["session"]["step"], 41);
    for (k, a) in state["agents"].as_array().unwrap().iter().enumerate() {
        let p = env.position(k);
        assert_eq!(
            a["position"],
            json!({"row": p.row, "col": p.col}),
            "robot {k}"
        );
    }
    assert_eq!(
        state["agents"][0]["goal"],
        json!({"row": inst.starts[0].row, "col": inst.starts[0].col})
    );
    apply(&mut env, &r41, &ids);
    // The controller goes on from there.
    for _ in 0..20 {
        seq += 1;
        let body = json!({"seq": seq, "agents": reports(&env, &ids, &mut obs)});
        let (st, r) = post(&c, format!("{}/v1/sessions/{id}/step", p.base), &body);
        assert_eq!(st, 200, "{r}");
        apply(&mut env, &r, &ids);
    }
    // The answered branch, in every run (the kill above lands before, during or after
    // step 41, and mostly before its answer): a step answered 200 and the server killed
    // at once is stored, and its retry gets the answer byte for byte.
    seq += 1;
    let body = json!({"seq": seq, "agents": reports(&env, &ids, &mut obs)});
    let (st, answered) = post(&c, format!("{}/v1/sessions/{id}/step", p.base), &body);
    assert_eq!(st, 200, "{answered}");
    p.kill9();
    let p = start_on(at, &[]).unwrap();
    let state = get(&c, format!("{}/v1/sessions/{id}", p.base));
    assert_eq!(
        (&state["session"]["seq"], &state["session"]["step"]),
        (&json!(seq), &json!(seq)),
        "a step answered right before a kill -9 is stored, once"
    );
    let (st, again) = post(&c, format!("{}/v1/sessions/{id}/step", p.base), &body);
    assert_eq!((st, &again), (200, &answered));
    apply(&mut env, &answered, &ids);
    // A create retried after the restart finds the session made before it.
    let k2 = c
        .post(format!("{}/v1/sessions", p.base))
        .header("Idempotency-Key", "order-7")
        .json(&keyed)
        .send()
        .unwrap();
    assert_eq!(k2.headers()["idempotent-replayed"], "true");
    assert_eq!(
        k2.json::<Value>().unwrap()["session"]["id"],
        k1["session"]["id"]
    );
    // The simulated session came back from its snapshot plus log, exactly.
    let sim_after = get(&c, format!("{}/v1/sessions/{sim}", p.base));
    assert_eq!(sim_after["session"]["seq"], 300);
    for (a, b) in sim_before["agents"]
        .as_array()
        .unwrap()
        .iter()
        .zip(sim_after["agents"].as_array().unwrap())
    {
        assert_eq!((&a["position"], &a["goal"]), (&b["position"], &b["goal"]));
    }
    let (st, _) = post(
        &c,
        format!("{}/v1/sessions/{sim}/step", p.base),
        &json!({"seq": 301}),
    );
    assert_eq!(st, 200);
    // Deleted sessions stay deleted.
    assert_eq!(
        c.delete(format!("{}/v1/sessions/{sim}", p.base))
            .send()
            .unwrap()
            .status(),
        204
    );
    p.kill9();
    let p = start_on(at, &[]).unwrap();
    assert_eq!(
        c.get(format!("{}/v1/sessions/{sim}", p.base))
            .send()
            .unwrap()
            .status(),
        404
    );
    assert_eq!(
        c.get(format!("{}/v1/sessions/{id}", p.base))
            .send()
            .unwrap()
            .status(),
        200
    );
    p.kill9();
}

#[test]
fn a_corrupt_log_entry_is_reported_by_session_and_never_dropped() {
    let dir = tempdir("corrupt");
    // Damage the session's second log entry on disk.
    let damage = |id: &str| {
        let db = redb::Database::open(dir.join("chs.redb")).unwrap();
        let tx = db.begin_write().unwrap();
        {
            let def: redb::TableDefinition<(&str, u64), &[u8]> = redb::TableDefinition::new("log");
            let mut t = tx.open_table(def).unwrap();
            t.insert((id, 1), b"{not json".as_slice()).unwrap();
        }
        tx.commit().unwrap();
    };
    corrupt_entry(&StoreAt::Dir(dir.clone()), damage);
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn postgres_a_corrupt_log_entry_is_reported_by_session_and_never_dropped() {
    let Some(url) = pg::fresh_database("corrupt") else {
        return;
    };
    // As on redb: entry 1 (after the one step) is written, not decodable.
    let damage = |id: &str| {
        pg::exec(
            &url,
            &format!(
                "INSERT INTO chs_log (session, n, entry) \
                 VALUES ('{id}', 1, convert_to('{{not json', 'UTF8')) \
                 ON CONFLICT (session, n) DO UPDATE SET entry = EXCLUDED.entry"
            ),
        );
    };
    corrupt_entry(&StoreAt::Postgres(url.clone()), damage);
    assert_eq!(
        pg::query(
            &url,
            "SELECT count(*) FROM chs_log WHERE entry = convert_to('{not json', 'UTF8')"
        ),
        ["1"],
        "the broken entry stays in the store"
    );
}

fn corrupt_entry(at: &StoreAt, damage: impl FnOnce(&str)) {
    let c = client();
    let p = start_on(at, &[]).unwrap();
    let (st, v) = post(
        &c,
        format!("{}/v1/sessions", p.base),
        &json!({"map": {"kind": "rows", "rows": ["....", "...."]},
                "agents": [{"id": "a", "start": {"row": 0, "col": 0}, "goal": {"row": 1, "col": 3}}]}),
    );
    assert_eq!(st, 201);
    let id = v["session"]["id"].as_str().unwrap().to_string();
    let (st, good) = post(
        &c,
        format!("{}/v1/sessions", p.base),
        &json!({"map": {"kind": "rows", "rows": [".."]}}),
    );
    assert_eq!(st, 201);
    let good = good["session"]["id"].as_str().unwrap().to_string();
    let (st, _) = post(
        &c,
        format!("{}/v1/sessions/{id}/step", p.base),
        &json!({"seq": 1}),
    );
    assert_eq!(st, 200);
    p.kill9();
    damage(&id);
    let err = start_on(at, &[])
        .err()
        .expect("the server refuses to start on a broken store");
    assert!(err.contains(&id), "the error names the session: {err}");
    assert!(err.contains("log entry 1"), "{err}");
    // Told to, it serves the others; the broken session stays in the store.
    let p = start_on(at, &["--skip-broken"]).unwrap();
    assert_eq!(
        c.get(format!("{}/v1/sessions/{good}", p.base))
            .send()
            .unwrap()
            .status(),
        200
    );
    assert_eq!(
        c.get(format!("{}/v1/sessions/{id}", p.base))
            .send()
            .unwrap()
            .status(),
        404
    );
    p.kill9();
    let err = start_on(at, &[]).err().expect("still reported");
    assert!(err.contains(&id));
}

fn tempdir(name: &str) -> std::path::PathBuf {
    let d = std::env::temp_dir().join(format!(
        "chs-{name}-{}-{}",
        std::process::id(),
        rand_suffix()
    ));
    std::fs::create_dir_all(&d).unwrap();
    d
}

fn rand_suffix() -> u64 {
    std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .unwrap()
        .subsec_nanos() as u64
}

#[test]
fn tokens_never_reach_the_logs_or_the_store() {
    let dir = tempdir("tokens");
    let secret = "s3cr3t-token-4711";
    tokens_kept_out(&StoreAt::Dir(dir.clone()), secret);
    let db = std::fs::read(dir.join("chs.redb")).unwrap();
    assert!(
        !db.windows(secret.len()).any(|w| w == secret.as_bytes()),
        "a token reached the store"
    );
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn postgres_tokens_never_reach_the_logs_or_the_store() {
    let Some(url) = pg::fresh_database("tokens") else {
        return;
    };
    let secret = "s3cr3t-token-4712";
    tokens_kept_out(&StoreAt::Postgres(url.clone()), secret);
    let found = pg::query(
        &url,
        &format!(
            "SELECT count(*) FROM chs_sessions \
             WHERE position(convert_to('{secret}', 'UTF8') IN record) > 0"
        ),
    );
    assert_eq!(found, ["0"], "a token reached the store");
    assert_eq!(pg::query(&url, "SELECT count(*) FROM chs_sessions"), ["1"]);
}

fn tokens_kept_out(at: &StoreAt, secret: &str) {
    let p = start_on(at, &["--log-level", "debug", "--token", secret]).unwrap();
    let base = p.base.clone();
    let c = client();
    let r = c
        .post(format!("{base}/v1/sessions"))
        .bearer_auth(secret)
        .json(&json!({"map": {"kind": "rows", "rows": ["...."]}}))
        .send()
        .unwrap();
    let id = common::created(r);
    // The query form (browsers' WebSocket handshake, the one route that takes it; this
    // one has no upgrade headers, so it is refused past authentication), a wrong token,
    // and no token.
    let r = c
        .get(format!("{base}/v1/sessions/{id}/ws?token={secret}"))
        .send()
        .unwrap();
    assert_eq!(r.status(), 400, "authenticated, then refused as no upgrade");
    assert_eq!(
        c.get(format!("{base}/v1/sessions"))
            .bearer_auth("wrong")
            .send()
            .unwrap()
            .status(),
        401
    );
    assert_eq!(
        c.get(format!("{base}/v1/sessions"))
            .send()
            .unwrap()
            .status(),
        401
    );
    let logs = p.logs();
    assert!(logs.contains("request"), "debug logs were written: {logs}");
    assert!(!logs.contains(secret), "a token reached the logs");
}

/// A snapshot of an external session (windows and all) goes through the store's encoding
/// and comes back to the same state, map and last answer.
#[test]
fn an_external_session_snapshot_round_trips() {
    use chs::session::Session;
    let inst = Instance::random(12, 0.2, 4, 8).unwrap();
    let ids: Vec<String> = (0..4).map(|i| format!("r{i}")).collect();
    let req: chs_api::CreateSession = serde_json::from_value(json!({
        "map": {"kind": "rows", "rows": vec![".".repeat(12); 12]},
        "agents": (0..4).map(|i| json!({"id": ids[i],
            "start": {"row": inst.starts[i].row, "col": inst.starts[i].col},
            "goal": {"row": inst.goals[i].row, "col": inst.goals[i].col}})).collect::<Vec<_>>(),
        "config": {"obs_radius": 2}
    }))
    .unwrap();
    let limits = chs_api::limits::Limits::default();
    let mut a = Session::create(req.clone(), common::model(), &limits, None).unwrap();
    let mut env = Env::new(
        &inst,
        SimConfig {
            obs_radius: 2,
            ..SimConfig::default()
        },
    )
    .unwrap();
    let mut obs = FleetObs::default();
    for seq in 1..=12 {
        let body = json!({"seq": seq, "agents": reports(&env, &ids, &mut obs)});
        let r = a.step(serde_json::from_value(body).unwrap()).unwrap();
        apply(&mut env, &serde_json::to_value(&*r).unwrap(), &ids);
    }
    let bytes = a.snapshot_state().encode().unwrap();
    let mut b =
        Session::create_as(req, common::model(), &limits, None, a.id, a.created_at).unwrap();
    b.restore(chs::session::SessionSnapshot::decode(&bytes).unwrap())
        .unwrap();
    let (sa, sb) = (a.state(), b.state());
    assert_eq!(sa.session, sb.session);
    for (x, y) in sa.agents.iter().zip(&sb.agents) {
        assert_eq!(
            (&x.id, x.position, x.goal, x.arrived),
            (&y.id, y.position, y.goal, y.arrived)
        );
    }
    assert_eq!(a.snapshot(), b.snapshot(), "the known map and its version");
    assert_eq!(a.metrics().dstar_steps, b.metrics().dstar_steps);
    let last = a.last_request().cloned().unwrap();
    assert_eq!(
        a.step(last.clone()).unwrap(),
        b.step(last).unwrap(),
        "the last answer"
    );
}

/// One node id, one live process: a second server started on the same database under
/// the node id of one that still runs (a node started twice) waits a lease for it, in
/// case it is a dead earlier life, and then refuses to start, naming the id and the flag;
/// the first serves on, its sessions untouched (the two took each other's sessions in
/// turn, each raising the epoch). After a kill -9, a server started at once under the id
/// waits for the dead one's lease to expire and recovers everything. (Fencing of a node
/// whose lease was taken is `tests/pauses.rs` and the store's tests.)
#[test]
fn postgres_a_second_server_under_a_node_id_in_use_is_refused_and_the_first_serves_on() {
    let Some(url) = pg::fresh_database("twins") else {
        return;
    };
    let at = StoreAt::Postgres(url.clone());
    let c = client();
    let a = start_on(&at, &[]).unwrap();
    let (st, v) = post(
        &c,
        format!("{}/v1/sessions", a.base),
        &json!({"map": {"kind": "rows", "rows": ["......"]},
                "agents": [{"id": "r", "start": {"row": 0, "col": 0}, "goal": {"row": 0, "col": 5}}]}),
    );
    assert_eq!(st, 201, "{v}");
    let id = v["session"]["id"].as_str().unwrap().to_string();
    let step = |base: &str, seq: u64| {
        post(
            &c,
            format!("{base}/v1/sessions/{id}/step"),
            &json!({"seq": seq}),
        )
    };
    assert_eq!(step(&a.base, 1).0, 200);
    let t = std::time::Instant::now();
    let refused = start_on(&at, &[])
        .err()
        .expect("a second live process is refused");
    assert!(
        refused.contains("is in use") && refused.contains("--node-id"),
        "{refused}"
    );
    assert!(
        t.elapsed() >= std::time::Duration::from_secs(3),
        "it waited a lease first"
    );
    let (st, r) = step(&a.base, 2);
    assert_eq!(st, 200, "the first serves on: {r}");
    let leases = pg::query(
        &url,
        &format!("SELECT epoch FROM chs_leases WHERE session = '{id}'"),
    );
    assert_eq!(leases, ["1"], "nobody took the session");
    a.kill9();
    let p = start_on(&at, &[]).unwrap();
    let state = get(&c, format!("{}/v1/sessions/{id}", p.base));
    assert_eq!(
        (&state["session"]["seq"], &state["session"]["step"]),
        (&json!(2), &json!(2))
    );
    assert_eq!(step(&p.base, 3).0, 200);
    p.kill9();
}

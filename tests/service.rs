//! The service end to end: the real server on an ephemeral loopback port, driven by a real
//! HTTP client (reqwest) and a real WebSocket client (tokio-tungstenite).

mod common;

use chs::grid::Cell;
use chs::maps::Instance;
use chs::sim::{CollisionSystem, Env, FleetObs, OnTarget, SimConfig};
use chs_api::limits::Limits;
use common::{apply, reports, rows_map, ws_connect, ws_next, ws_send, Server};
use futures_util::{SinkExt, StreamExt};
use serde_json::{json, Value};
use tokio_tungstenite::tungstenite::Message;

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn simulated_session_steps_until_every_agent_arrives() {
    let s = Server::start().await;
    let id = s
        .create(json!({
            "world": "simulated",
            "map": {"kind": "generate", "generator": "random", "width": 16, "height": 16, "density": 0.15, "seed": 3},
            "random_agents": {"count": 8, "seed": 3}
        }))
        .await;
    let mut seq = 0;
    let mut arrived = 0;
    loop {
        seq += 1;
        let (st, r) = s
            .post(&format!("/v1/sessions/{id}/step"), &json!({"seq": seq}))
            .await;
        assert_eq!(st, 200, "{r}");
        assert_eq!(r["seq"], seq);
        arrived += r["arrived"].as_array().unwrap().len();
        for a in r["actions"].as_array().unwrap() {
            assert!(a["action"].as_u64().unwrap() <= 4);
            assert!(["planner", "policy", "inheritance"].contains(&a["mode"].as_str().unwrap()));
        }
        if r["done"] == true {
            break;
        }
        assert!(seq < 256, "did not finish");
    }
    assert_eq!(arrived, 8);
    let (_, m) = s.get(&format!("/v1/sessions/{id}/metrics")).await;
    assert_eq!(m["arrivals"], 8);
    assert_eq!(m["episode"]["isr"], 1.0);
    assert!(m["dstar_steps"].as_u64().unwrap() > 0);
    let (_, st) = s.get(&format!("/v1/sessions/{id}")).await;
    assert!(st["agents"]
        .as_array()
        .unwrap()
        .iter()
        .all(|a| a["arrived"] == true));
    // The episode is over: another step is a conflict.
    let (code, p) = s
        .post(&format!("/v1/sessions/{id}/step"), &json!({"seq": seq + 1}))
        .await;
    assert_eq!(code, 409, "{p}");
    s.stop().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn external_controller_drives_robots_to_their_goals() {
    let s = Server::start().await;
    let inst = Instance::random(16, 0.2, 10, 5).unwrap();
    let ids: Vec<String> = (0..10).map(|i| format!("robot-{i}")).collect();
    let agents: Vec<Value> = (0..10)
        .map(|i| {
            json!({"id": ids[i],
                "start": {"row": inst.starts[i].row, "col": inst.starts[i].col},
                "goal": {"row": inst.goals[i].row, "col": inst.goals[i].col}})
        })
        .collect();
    // The controller knows only the floor's size: every cell is free on its plan.
    let blank = vec![".".repeat(16); 16];
    let id = s
        .create(
            json!({"map": {"kind": "rows", "rows": blank}, "agents": agents,
            "config": {"on_target": "nothing"}}),
        )
        .await;
    // The robots' world: the engine's simulator stands in for the warehouse floor, as a
    // physical one: the robots move at once, and an arrived robot stays on its cell.
    let floor = SimConfig {
        collision: CollisionSystem::Simultaneous,
        on_target: OnTarget::Nothing,
        ..SimConfig::default()
    };
    let mut env = Env::new(&inst, floor).unwrap();
    let mut obs = FleetObs::default();
    let mut seq = 0;
    while !env.is_done() {
        seq += 1;
        let body = json!({"seq": seq, "agents": reports(&env, &ids, &mut obs)});
        let (st, r) = s.post(&format!("/v1/sessions/{id}/step"), &body).await;
        assert_eq!(st, 200, "{r}");
        apply(&mut env, &r, &ids);
        // The shield: no two robots ever asked into one cell or through each other, and
        // none driven into another.
        assert_eq!(env.metrics().conflicts, 0, "conflict at seq {seq}: {r}");
        assert_eq!(env.metrics().collisions, 0, "collision at seq {seq}: {r}");
        assert!(seq < 256, "did not finish");
    }
    assert_eq!(
        env.metrics().isr,
        1.0,
        "not every robot arrived in {seq} steps"
    );
    // The last report tells the service about the last arrivals.
    seq += 1;
    let (st, r) = s
        .post(
            &format!("/v1/sessions/{id}/step"),
            &json!({"seq": seq, "agents": reports(&env, &ids, &mut obs)}),
        )
        .await;
    assert_eq!(st, 200, "{r}");
    assert_eq!(r["done"], true);
    let (_, m) = s.get(&format!("/v1/sessions/{id}/map")).await;
    assert_eq!(m["kind"], "snapshot");
    let known: String = m["known"]
        .as_array()
        .unwrap()
        .iter()
        .map(|r| r.as_str().unwrap())
        .collect();
    assert!(known.contains('#'), "the robots' windows found obstacles");
    let (_, d) = s.get(&format!("/v1/sessions/{id}/map?since=0")).await;
    assert_eq!(d["kind"], "deltas");
    assert!(!d["deltas"].as_array().unwrap().is_empty());
    s.stop().await;
}

/// A two-robot external session on `rows_map`.
async fn two_robots(s: &Server) -> String {
    s.create(json!({
        "map": rows_map(),
        "agents": [
            {"id": "r1", "start": {"row": 0, "col": 0}, "goal": {"row": 5, "col": 7}},
            {"id": "r2", "start": {"row": 5, "col": 0}, "goal": {"row": 0, "col": 7}}
        ],
        "config": {"obs_radius": 1}
    }))
    .await
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn retries_are_idempotent_and_old_or_skipping_seqs_are_refused() {
    let s = Server::start().await;
    let id = two_robots(&s).await;
    let url = format!("/v1/sessions/{id}/step");
    let (c, p) = s.post(&url, &json!({"seq": 5})).await;
    assert_eq!(c, 409, "seq is contiguous from 1: {p}");
    assert!(
        p["detail"].as_str().unwrap().contains("next one is 1"),
        "{p}"
    );
    for seq in 1..=4 {
        let (c, p) = s.post(&url, &json!({"seq": seq})).await;
        assert_eq!(c, 200, "{p}");
    }
    let body = json!({"seq": 5, "agents": [{"id": "r1", "position": {"row": 0, "col": 0}}]});
    let (a, r1) = s.post(&url, &body).await;
    let (b, r2) = s.post(&url, &body).await;
    assert_eq!((a, b), (200, 200));
    assert_eq!(r1, r2, "a retry returns the same response");
    assert_eq!(r1["step"], 5, "and does not step twice");
    let (_, st) = s.get(&format!("/v1/sessions/{id}")).await;
    assert_eq!(st["session"]["step"], 5);
    assert_eq!(st["session"]["seq"], 5);
    let (c, p) = s.post(&url, &json!({"seq": 5})).await;
    assert_eq!(c, 409, "same seq, another body: {p}");
    let (c, p) = s.post(&url, &json!({"seq": 4})).await;
    assert_eq!(c, 409);
    assert!(p["detail"].as_str().unwrap().contains("older"), "{p}");
    let (c, p) = s.post(&url, &json!({"seq": u64::MAX - 1})).await;
    assert_eq!(c, 409, "a jump to the end is refused: {p}");
    assert!(
        p["detail"].as_str().unwrap().contains("next one is 6"),
        "{p}"
    );
    s.stop().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn racing_clients_on_one_seq_step_once() {
    let s = Server::start().await;
    let id = two_robots(&s).await;
    let url = s.url(&format!("/v1/sessions/{id}/step"));
    let body = json!({"seq": 1});
    let mut tasks = Vec::new();
    for _ in 0..8 {
        let (c, u, b) = (s.client.clone(), url.clone(), body.clone());
        tasks.push(tokio::spawn(async move {
            let r = c.post(u).json(&b).send().await.unwrap();
            (r.status().as_u16(), r.json::<Value>().await.unwrap())
        }));
    }
    let mut results = Vec::new();
    for t in tasks {
        results.push(t.await.unwrap());
    }
    assert!(results.iter().all(|(st, _)| *st == 200));
    assert!(
        results.windows(2).all(|w| w[0].1 == w[1].1),
        "one response for all"
    );
    let (_, st) = s.get(&format!("/v1/sessions/{id}")).await;
    assert_eq!(st["session"]["step"], 1, "exactly one step");
    s.stop().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn contradicting_reports_are_rejected_naming_agent_and_field() {
    let s = Server::start().await;
    let id = two_robots(&s).await;
    let url = format!("/v1/sessions/{id}/step");
    let cases = [
        (
            json!({"seq": 1, "agents": [{"id": "r9", "position": {"row": 0, "col": 0}}]}),
            "agents[0].id",
            "r9",
        ),
        (
            json!({"seq": 1, "agents": [{"id": "r1", "position": {"row": 0, "col": 0}},
                                         {"id": "r2", "position": {"row": 3, "col": 0}}]}),
            "agents[1].position",
            "r2",
        ),
        (
            json!({"seq": 1, "agents": [{"id": "r1", "position": {"row": 0, "col": 9}}]}),
            "agents[0].position",
            "r1",
        ),
        (
            json!({"seq": 1, "agents": [{"id": "r1", "position": {"row": 0, "col": 1},
                                         "window": ["...", "..."]}]}),
            "agents[0].window",
            "r1",
        ),
        (
            json!({"seq": 1, "agents": [{"id": "r1", "position": {"row": 0, "col": 1},
                                         "window": ["...", ".x.", "..."]}]}),
            "agents[0].window[1]",
            "r1",
        ),
        (
            json!({"seq": 1, "agents": [{"id": "r1", "position": {"row": 1, "col": 0}},
                                         {"id": "r1", "position": {"row": 1, "col": 0}}]}),
            "agents[1].id",
            "r1",
        ),
    ];
    for (body, field, agent) in cases {
        let (st, p) = s.post(&url, &body).await;
        assert_eq!(st, 422, "{body} -> {p}");
        assert_eq!(p["field"], field, "{p}");
        assert_eq!(p["agent"], agent, "{p}");
        assert!(p["detail"].as_str().unwrap().len() > 10);
    }
    let (st, p) = s
        .post(
            &url,
            &json!({"seq": 1, "agents": [{"id": "r1", "position": {"row": 1, "col": 0}}],
                    "cells": [{"row": 99, "col": 0, "blocked": true}]}),
        )
        .await;
    assert_eq!(st, 422);
    assert_eq!(p["field"], "cells[0]");
    // Nothing of the refused steps was applied: r1 is still at its start, no step taken.
    let (_, state) = s.get(&format!("/v1/sessions/{id}")).await;
    assert_eq!(state["session"]["seq"], 0);
    assert_eq!(state["session"]["step"], 0);
    assert_eq!(state["agents"][0]["position"], json!({"row": 0, "col": 0}));
    // Wrong types and unknown fields name the field too.
    let (st, p) = s.post(&url, &json!({"seq": "one"})).await;
    assert_eq!(st, 422);
    assert_eq!(p["field"], "seq");
    let (st, p) = s.post(&url, &json!({"seq": 1, "agent": []})).await;
    assert_eq!(st, 422);
    assert!(p["detail"].as_str().unwrap().contains("agent"), "{p}");
    s.stop().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn new_goals_dynamic_obstacles_and_fleet_changes() {
    let s = Server::start().await;
    let id = s
        .create(json!({
            "map": {"kind": "rows", "rows": ["......", "......", "......"]},
            "agents": [{"id": "r1", "start": {"row": 1, "col": 0}, "goal": {"row": 1, "col": 5}}],
            "config": {"obs_radius": 1, "crowd_threshold": 100, "loop_detection": false}
        }))
        .await;
    let step = |seq: u64, row: u32, col: u32| json!({"seq": seq, "agents": [{"id": "r1", "position": {"row": row, "col": col}}]});
    let url = format!("/v1/sessions/{id}/step");
    let (_, r) = s.post(&url, &step(1, 1, 0)).await;
    assert_eq!(r["actions"][0]["action_name"], "right");
    // A pallet appears right in front of the robot: the plan repairs around it.
    let (st, ack) = s
        .post(
            &format!("/v1/sessions/{id}/cells"),
            &json!({"cells": [{"row": 1, "col": 2, "blocked": true}]}),
        )
        .await;
    assert_eq!(st, 200, "{ack}");
    let (_, r) = s.post(&url, &step(2, 1, 1)).await;
    let next = &r["actions"][0]["next"];
    assert_ne!(next, &json!({"row": 1, "col": 2}), "{r}");
    assert_ne!(r["actions"][0]["action_name"], "wait");
    // A new goal behind it.
    let (st, _) = s
        .put(
            &format!("/v1/sessions/{id}/agents/r1/goal"),
            &json!({"goal": {"row": 0, "col": 0}}),
        )
        .await;
    assert_eq!(st, 200);
    let (_, r) = s.post(&url, &step(3, 1, 1)).await;
    let n = &r["actions"][0]["next"];
    assert!(
        n == &json!({"row": 1, "col": 0}) || n == &json!({"row": 0, "col": 1}),
        "{r}"
    );
    // Goals must be free cells inside the map.
    let (st, p) = s
        .put(
            &format!("/v1/sessions/{id}/agents/r1/goal"),
            &json!({"goal": {"row": 1, "col": 2}}),
        )
        .await;
    assert_eq!((st, p["field"].as_str()), (422, Some("goal")), "{p}");
    let (st, _) = s
        .put(
            &format!("/v1/sessions/{id}/agents/r7/goal"),
            &json!({"goal": {"row": 0, "col": 0}}),
        )
        .await;
    assert_eq!(st, 404);
    // Add and remove robots.
    let (st, ack) = s
        .post(
            &format!("/v1/sessions/{id}/agents"),
            &json!({"agents": [{"id": "r2", "start": {"row": 2, "col": 5}, "goal": {"row": 2, "col": 0}}]}),
        )
        .await;
    assert_eq!((st, ack["agents"].as_u64()), (200, Some(2)));
    let (st, p) = s
        .post(
            &format!("/v1/sessions/{id}/agents"),
            &json!({"agents": [{"id": "r3", "start": {"row": 2, "col": 5}, "goal": {"row": 0, "col": 5}}]}),
        )
        .await;
    assert_eq!(st, 422, "start taken: {p}");
    assert_eq!(p["agent"], "r3");
    let (_, r) = s
        .post(
            &url,
            &json!({"seq": 4, "agents": [{"id": "r1", "position": {"row": 1, "col": 1}},
                                          {"id": "r2", "position": {"row": 2, "col": 5}}]}),
        )
        .await;
    assert_eq!(r["actions"].as_array().unwrap().len(), 2);
    let (st, ack) = s.delete(&format!("/v1/sessions/{id}/agents/r2")).await;
    assert_eq!((st, ack["agents"].as_u64()), (200, Some(1)));
    let (st, _) = s
        .post(
            &url,
            &json!({"seq": 5, "agents": [{"id": "r2", "position": {"row": 2, "col": 5}}]}),
        )
        .await;
    assert_eq!(st, 422, "a removed robot is unknown");
    s.stop().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn simulated_dynamic_obstacle_changes_the_true_map() {
    let s = Server::start().await;
    let id = s
        .create(json!({
            "world": "simulated",
            "map": {"kind": "rows", "rows": ["......", "......"]},
            "agents": [{"id": "a", "start": {"row": 0, "col": 0}, "goal": {"row": 0, "col": 5}}]
        }))
        .await;
    let (st, _) = s
        .post(
            &format!("/v1/sessions/{id}/cells"),
            &json!({"cells": [{"row": 0, "col": 3, "blocked": true}]}),
        )
        .await;
    assert_eq!(st, 200);
    let (_, m) = s.get(&format!("/v1/sessions/{id}/map")).await;
    assert_eq!(m["truth"][0], "...#..");
    let mut seq = 0;
    let mut cells = vec![];
    loop {
        seq += 1;
        let (st, r) = s
            .post(&format!("/v1/sessions/{id}/step"), &json!({"seq": seq}))
            .await;
        assert_eq!(st, 200, "{r}");
        let (_, state) = s.get(&format!("/v1/sessions/{id}")).await;
        cells.push(state["agents"][0]["position"].clone());
        if r["done"] == true {
            break;
        }
        assert!(seq < 30);
    }
    assert!(
        cells.iter().all(|c| c != &json!({"row": 0, "col": 3})),
        "walked through: {cells:?}"
    );
    s.stop().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn limits_and_malformed_input_get_problem_documents() {
    let limits = Limits {
        max_body_bytes: 4096,
        max_cells: 400,
        max_agents: 4,
        max_sessions: 2,
        ..Limits::default()
    };
    let s = Server::with(limits, Vec::new()).await;
    let big = json!({"map": {"kind": "rows", "rows": vec!["x".repeat(100); 100]}});
    let (st, p) = s.post("/v1/sessions", &big).await;
    assert_eq!(st, 413, "{p}");
    let (st, p) = s
        .post(
            "/v1/sessions",
            &json!({"map": {"kind": "generate", "generator": "maze", "width": 30, "height": 30}}),
        )
        .await;
    assert_eq!(
        (st, p["type"].as_str()),
        (422, Some("urn:chs:limit")),
        "{p}"
    );
    let (st, p) = s
        .post(
            "/v1/sessions",
            &json!({"world": "simulated", "map": rows_map(), "random_agents": {"count": 5}}),
        )
        .await;
    assert_eq!(st, 422, "{p}");
    assert_eq!(p["field"], "agents");
    let raw = s
        .client
        .post(s.url("/v1/sessions"))
        .header("content-type", "application/json")
        .body("{\"map\": ")
        .send()
        .await
        .unwrap();
    let (st, _) = common::decode(raw).await;
    assert_eq!(st, 400);
    let raw = s
        .client
        .post(s.url("/v1/sessions"))
        .body("map=1")
        .send()
        .await
        .unwrap();
    let (st, _) = common::decode(raw).await;
    assert_eq!(st, 415);
    let (st, p) = s
        .post(
            "/v1/sessions",
            &json!({"map": {"kind": "rows", "rows": ["..", "."]}}),
        )
        .await;
    assert_eq!((st, p["field"].as_str()), (422, Some("map.rows[1]")), "{p}");
    let (st, p) = s
        .post(
            "/v1/sessions",
            &json!({"map": rows_map(), "config": {"obs_radius": 99}}),
        )
        .await;
    assert_eq!(
        (st, p["field"].as_str()),
        (422, Some("config.obs_radius")),
        "{p}"
    );
    let (st, p) = s
        .post(
            "/v1/sessions",
            &json!({"map": rows_map(), "agents": [{"id": "a", "start": {"row": 2, "col": 3}, "goal": {"row": 0, "col": 0}}]}),
        )
        .await;
    assert_eq!(
        (st, p["field"].as_str()),
        (422, Some("agents[0].start")),
        "{p}"
    );
    let (st, _) = s
        .post(
            "/v1/sessions",
            &json!({"map": {"kind": "rows", "rows": [".x"]}}),
        )
        .await;
    assert_eq!(st, 422);
    s.create(json!({"map": rows_map()})).await;
    s.create(json!({"map": rows_map()})).await;
    let (st, p) = s.post("/v1/sessions", &json!({"map": rows_map()})).await;
    assert_eq!(st, 429, "{p}");
    let (st, _) = s.get("/v1/sessions/not-a-uuid").await;
    assert_eq!(st, 404);
    let (st, _) = s
        .get(&format!("/v1/sessions/{}", uuid::Uuid::new_v4()))
        .await;
    assert_eq!(st, 404);
    let (st, _) = s.get("/v1/sessions?limit=0").await;
    assert_eq!(st, 422);
    let (st, _) = s.get("/v1/sessions?limit=abc").await;
    assert_eq!(st, 422);
    let (st, _) = s.get("/nowhere").await;
    assert_eq!(st, 404);
    let (st, l) = s.get("/v1/sessions?limit=1&offset=1").await;
    assert_eq!(
        (
            st,
            l["total"].as_u64(),
            l["sessions"].as_array().unwrap().len()
        ),
        (200, Some(2), 1)
    );
    s.stop().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn tokens_guard_sessions_per_tenant() {
    let s = Server::with(Limits::default(), vec!["alpha".into(), "beta".into()]).await;
    let (st, _) = s.post("/v1/sessions", &json!({"map": rows_map()})).await;
    assert_eq!(st, 401);
    let r = s
        .client
        .post(s.url("/v1/sessions"))
        .bearer_auth("alpha")
        .json(&json!({"map": rows_map()}))
        .send()
        .await
        .unwrap();
    let (st, v) = common::decode(r).await;
    assert_eq!(st, 201);
    let id = v["session"]["id"].as_str().unwrap();
    let get = |tok: &'static str| {
        s.client
            .get(s.url(&format!("/v1/sessions/{id}")))
            .bearer_auth(tok)
            .send()
    };
    assert_eq!(get("alpha").await.unwrap().status(), 200);
    assert_eq!(
        get("beta").await.unwrap().status(),
        404,
        "another tenant's session is absent"
    );
    assert_eq!(get("gamma").await.unwrap().status(), 401);
    let l: Value = s
        .client
        .get(s.url("/v1/sessions"))
        .bearer_auth("beta")
        .send()
        .await
        .unwrap()
        .json()
        .await
        .unwrap();
    assert_eq!(l["total"], 0);
    let (st, _) = s.get("/healthz").await;
    assert_eq!(st, 200, "health needs no token");
    s.stop().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn websocket_controller_and_viewer() {
    let s = Server::start().await;
    let id = two_robots(&s).await;
    let mut viewer = ws_connect(&s, &id).await;
    assert_eq!(ws_next(&mut viewer).await["type"], "hello");
    ws_send(&mut viewer, json!({"type": "subscribe"})).await;
    let snap = ws_next(&mut viewer).await;
    assert_eq!(snap["type"], "snapshot");
    assert_eq!(snap["map"]["width"], 8);
    let mut ctl = ws_connect(&s, &id).await;
    assert_eq!(ws_next(&mut ctl).await["type"], "hello");
    // A controller steps on the socket and gets the result on it.
    let mut pos = [(0u32, 0u32), (5, 0)];
    for seq in 1..=3u64 {
        ws_send(
            &mut ctl,
            json!({"type": "step", "seq": seq, "agents": [
                {"id": "r1", "position": {"row": pos[0].0, "col": pos[0].1}},
                {"id": "r2", "position": {"row": pos[1].0, "col": pos[1].1}}]}),
        )
        .await;
        let r = ws_next(&mut ctl).await;
        assert_eq!(r["type"], "step_result", "{r}");
        assert_eq!(r["result"]["seq"], seq);
        for a in r["result"]["actions"].as_array().unwrap() {
            let k = if a["id"] == "r1" { 0 } else { 1 };
            pos[k] = (
                a["next"]["row"].as_u64().unwrap() as u32,
                a["next"]["col"].as_u64().unwrap() as u32,
            );
        }
    }
    // Errors come back as problems on the socket, naming the field.
    ws_send(&mut ctl, json!({"type": "step", "seq": 4, "agents": [{"id": "zz", "position": {"row": 0, "col": 0}}]})).await;
    let e = ws_next(&mut ctl).await;
    assert_eq!(
        (e["type"].as_str(), e["problem"]["status"].as_u64()),
        (Some("error"), Some(422)),
        "{e}"
    );
    assert_eq!(e["problem"]["agent"], "zz");
    ctl.send(Message::Text("not json".into())).await.unwrap();
    assert_eq!(ws_next(&mut ctl).await["problem"]["status"], 400);
    ws_send(&mut ctl, json!({"type": "ping", "nonce": 7})).await;
    assert_eq!(ws_next(&mut ctl).await, json!({"type": "pong", "nonce": 7}));
    // The viewer saw the three steps as events (mode switches and map deltas between).
    let mut seqs = vec![];
    while seqs.len() < 3 {
        let ev = ws_next(&mut viewer).await;
        assert_ne!(ev["type"], "lagged");
        if ev["type"] == "step_result" {
            assert_eq!(ev["agents"].as_array().unwrap().len(), 2);
            seqs.push(ev["result"]["seq"].as_u64().unwrap());
        }
    }
    assert_eq!(seqs, vec![1, 2, 3]);
    // A viewer that reconnects from seq 1 gets steps 2 and 3 replayed.
    let mut again = ws_connect(&s, &id).await;
    ws_next(&mut again).await;
    ws_send(&mut again, json!({"type": "subscribe", "since_seq": 1})).await;
    assert_eq!(ws_next(&mut again).await["result"]["seq"], 2);
    assert_eq!(ws_next(&mut again).await["result"]["seq"], 3);
    // Deleting the session tells its viewers.
    s.delete(&format!("/v1/sessions/{id}")).await;
    loop {
        let ev = ws_next(&mut again).await;
        if ev["type"] == "session_closed" {
            break;
        }
    }
    s.stop().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_slow_viewer_is_told_it_lagged_and_resyncs() {
    let s = Server::with(
        Limits {
            ws_buffer: 4,
            ..Limits::default()
        },
        Vec::new(),
    )
    .await;
    // 64 agents: every step sends a burst of events (mode switches, deltas, the result),
    // far more than the 4 a viewer may have queued.
    let id = s
        .create(json!({"world": "simulated", "map": {"kind": "generate", "generator": "random",
            "width": 24, "height": 24, "density": 0.1, "seed": 1},
            "random_agents": {"count": 64, "seed": 1}, "config": {"max_steps": 0, "on_target": "restart"}}))
        .await;
    // A viewer with a tiny receive buffer, so that the server's socket backs up.
    let sock = tokio::net::TcpSocket::new_v4().unwrap();
    sock.set_recv_buffer_size(2048).unwrap();
    let stream = sock.connect(s.addr).await.unwrap();
    let (mut viewer, _) = tokio_tungstenite::client_async(
        format!("ws://{}/v1/sessions/{id}/ws", s.addr),
        tokio_tungstenite::MaybeTlsStream::Plain(stream),
    )
    .await
    .unwrap();
    ws_next(&mut viewer).await;
    ws_send(&mut viewer, json!({"type": "subscribe"})).await;
    assert_eq!(ws_next(&mut viewer).await["type"], "snapshot");
    // The viewer reads nothing while 60 steps go by; the session does not wait for it.
    let t = std::time::Instant::now();
    for seq in 1..=60 {
        let r = s
            .client
            .post(s.url(&format!("/v1/sessions/{id}/step")))
            .json(&json!({"seq": seq}))
            .send()
            .await;
        match r {
            Ok(r) => assert_eq!(r.status(), 200),
            Err(e) => panic!("step {seq} failed: {e:?}"),
        }
    }
    assert!(
        t.elapsed() < std::time::Duration::from_secs(20),
        "steps waited for the viewer"
    );
    let mut lagged = None;
    for _ in 0..100_000 {
        let ev = ws_next(&mut viewer).await;
        if ev["type"] == "lagged" {
            lagged = ev["missed"].as_u64();
            break;
        }
    }
    assert!(
        lagged.unwrap_or(0) > 0,
        "the viewer was told it missed events"
    );
    ws_send(&mut viewer, json!({"type": "resync"})).await;
    loop {
        let ev = ws_next(&mut viewer).await;
        if ev["type"] == "snapshot" {
            assert_eq!(ev["state"]["session"]["seq"], 60);
            break;
        }
    }
    s.stop().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn clock_runs_a_simulated_session_and_pauses() {
    let s = Server::start().await;
    let id = s
        .create(
            json!({"world": "simulated", "map": {"kind": "generate", "generator": "warehouse",
            "width": 30, "height": 20}, "random_agents": {"count": 10, "seed": 2},
            "config": {"step_interval_ms": 20, "on_target": "restart", "max_steps": 0}}),
        )
        .await;
    let mut ws = ws_connect(&s, &id).await;
    ws_next(&mut ws).await;
    ws_send(&mut ws, json!({"type": "subscribe"})).await;
    let mut steps = 0;
    while steps < 5 {
        if ws_next(&mut ws).await["type"] == "step_result" {
            steps += 1;
        }
    }
    let (st, c) = s
        .put(
            &format!("/v1/sessions/{id}/clock"),
            &json!({"running": false}),
        )
        .await;
    assert_eq!((st, c["running"].as_bool()), (200, Some(false)));
    tokio::time::sleep(std::time::Duration::from_millis(100)).await;
    let (_, a) = s.get(&format!("/v1/sessions/{id}")).await;
    tokio::time::sleep(std::time::Duration::from_millis(200)).await;
    let (_, b) = s.get(&format!("/v1/sessions/{id}")).await;
    assert_eq!(a["session"]["step"], b["session"]["step"], "paused");
    assert!(a["session"]["step"].as_u64().unwrap() >= 5);
    // A single step over the socket.
    ws_send(&mut ws, json!({"type": "tick"})).await;
    loop {
        let ev = ws_next(&mut ws).await;
        if ev["type"] == "step_result" {
            assert_eq!(
                ev["result"]["step"].as_u64(),
                a["session"]["step"].as_u64().map(|x| x + 1)
            );
            break;
        }
    }
    let (st, _) = s
        .put(
            &format!("/v1/sessions/{id}/clock"),
            &json!({"running": true, "interval_ms": 5}),
        )
        .await;
    assert_eq!(st, 422);
    s.stop().await;
}

#[tokio::test]
async fn openapi_file_matches_the_code() {
    let generated = chs::http::openapi::document();
    let path = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("openapi/openapi.json");
    let committed = std::fs::read_to_string(&path).unwrap_or_default();
    assert!(
        committed == generated,
        "openapi/openapi.json is out of date: run `cargo run -- openapi > openapi/openapi.json`"
    );
    let doc: Value = serde_json::from_str(&generated).unwrap();
    assert!(doc["openapi"].as_str().unwrap().starts_with("3.1"));
    for p in [
        "/v1/sessions",
        "/v1/sessions/{id}/step",
        "/v1/sessions/{id}/ws",
        "/healthz",
    ] {
        assert!(doc["paths"][p].is_object(), "{p} missing");
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn server_serves_its_document_and_metrics() {
    let s = Server::start().await;
    let (st, doc) = s.get("/openapi.json").await;
    assert_eq!(st, 200);
    assert_eq!(
        doc,
        serde_json::from_str::<Value>(&chs::http::openapi::document()).unwrap()
    );
    let id = two_robots(&s).await;
    s.post(&format!("/v1/sessions/{id}/step"), &json!({"seq": 1}))
        .await;
    let text = s.text("/metrics").await;
    assert!(text.contains("chs_sessions 1"), "{text}");
    assert!(text.contains("chs_steps_total 1"));
    assert!(text.contains("route=\"/v1/sessions/{id}/step\""));
    assert!(text.contains("chs_step_duration_seconds_count 1"));
    let (st, r) = s.get("/readyz").await;
    assert_eq!((st, r["status"].as_str()), (200, Some("ready")));
    let r = s.client.get(s.url("/healthz")).send().await.unwrap();
    assert!(r.headers().contains_key("x-request-id"));
    s.stop().await;
}

#[test]
fn cells_helper_matches_engine() {
    // Guards the test helper itself: windows read '#' where the engine sees obstacles.
    let inst = Instance::random(8, 0.3, 1, 1).unwrap();
    let env = Env::new(
        &inst,
        SimConfig {
            obs_radius: 1,
            ..SimConfig::default()
        },
    )
    .unwrap();
    let mut obs = FleetObs::default();
    let r = reports(&env, &["x".into()], &mut obs);
    let p = env.position(0);
    let w = r[0]["window"].as_array().unwrap();
    let up_blocked = p.row == 0 || inst.grid.blocked_at(Cell::new(p.row - 1, p.col));
    assert_eq!(w[0].as_str().unwrap().as_bytes()[1] == b'#', up_blocked);
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn slow_clients_are_disconnected() {
    use tokio::io::{AsyncReadExt, AsyncWriteExt};
    let s = Server::with(
        Limits {
            header_timeout_ms: 300,
            ..Limits::default()
        },
        Vec::new(),
    )
    .await;
    let mut c = tokio::net::TcpStream::connect(s.addr).await.unwrap();
    // Half a request line, then nothing.
    c.write_all(b"GET /healthz HT").await.unwrap();
    let mut buf = Vec::new();
    let t = std::time::Instant::now();
    let read =
        tokio::time::timeout(std::time::Duration::from_secs(5), c.read_to_end(&mut buf)).await;
    assert!(
        read.is_ok(),
        "the server kept a slow client's connection open"
    );
    assert!(t.elapsed() < std::time::Duration::from_secs(3));
    let text = String::from_utf8_lossy(&buf);
    assert!(buf.is_empty() || text.starts_with("HTTP/1.1 408"), "{text}");
    // A body that trickles in too slowly is answered 408.
    let id = two_robots(&s).await;
    let code = raw(
        s.addr,
        format!("POST /v1/sessions/{id}/step HTTP/1.1\r\nHost: x\r\nContent-Type: application/json\r\nContent-Length: 40\r\n\r\n{{\"seq\"").as_bytes(),
    )
    .await;
    assert_eq!(code, Some(408));
    // The server still serves everyone else.
    let (st, _) = s.get("/healthz").await;
    assert_eq!(st, 200);
    s.stop().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn agent_cells_are_bounded() {
    let s = Server::with(
        Limits {
            max_agent_cells: 48 * 10,
            ..Limits::default()
        },
        Vec::new(),
    )
    .await;
    let (st, p) = s
        .post(
            "/v1/sessions",
            &json!({"world": "simulated", "map": rows_map(), "random_agents": {"count": 11}}),
        )
        .await;
    assert_eq!(
        (st, p["type"].as_str()),
        (422, Some("urn:chs:limit")),
        "{p}"
    );
    let id = s
        .create(json!({"world": "simulated", "map": rows_map(), "random_agents": {"count": 10}}))
        .await;
    let (st, p) = s
        .post(
            &format!("/v1/sessions/{id}/agents"),
            &json!({"agents": [{"id": "x", "start": {"row": 0, "col": 0}, "goal": {"row": 5, "col": 5}}]}),
        )
        .await;
    assert_eq!(st, 422, "{p}");
    s.stop().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn shutdown_finishes_the_step_in_flight() {
    let s = Server::start().await;
    let id = s
        .create(json!({"world": "simulated",
            "map": {"kind": "generate", "generator": "random", "width": 96, "height": 96, "density": 0.2, "seed": 9},
            "random_agents": {"count": 512, "seed": 9}}))
        .await;
    let url = s.url(&format!("/v1/sessions/{id}/step"));
    let c = s.client.clone();
    let inflight = tokio::spawn(async move { c.post(url).json(&json!({"seq": 1})).send().await });
    tokio::time::sleep(std::time::Duration::from_millis(20)).await;
    s.stop().await;
    let r = inflight
        .await
        .unwrap()
        .expect("the in-flight step was answered");
    assert_eq!(r.status(), 200);
    let v: Value = r.json().await.unwrap();
    assert_eq!(v["seq"], 1);
}

/// Sends raw bytes and returns the status line's code, or `None` when the server closed
/// the connection without an answer.
async fn raw(addr: std::net::SocketAddr, bytes: &[u8]) -> Option<u16> {
    use tokio::io::{AsyncReadExt, AsyncWriteExt};
    let mut c = tokio::net::TcpStream::connect(addr).await.unwrap();
    let _ = c.write_all(bytes).await;
    let mut buf = Vec::new();
    let _ = tokio::time::timeout(std::time::Duration::from_secs(5), c.read_to_end(&mut buf)).await;
    let text = String::from_utf8_lossy(&buf);
    text.strip_prefix("HTTP/1.1 ")
        .and_then(|r| r[..3].parse().ok())
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn hostile_input_gets_4xx_or_a_closed_connection_never_5xx() {
    let s = Server::with(
        Limits {
            max_body_bytes: 64 * 1024,
            header_timeout_ms: 500,
            ..Limits::default()
        },
        Vec::new(),
    )
    .await;
    let id = two_robots(&s).await;
    let post = |path: &str, ct: &str, body: &[u8]| {
        let mut r = format!(
            "POST {path} HTTP/1.1\r\nHost: x\r\nContent-Type: {ct}\r\nContent-Length: {}\r\nConnection: close\r\n\r\n",
            body.len()
        )
        .into_bytes();
        r.extend_from_slice(body);
        r
    };
    let step = format!("/v1/sessions/{id}/step");
    let nested = format!("{}{}", "[".repeat(100_000), "]".repeat(100_000));
    let cases: Vec<(&str, Vec<u8>)> = vec![
        ("invalid UTF-8", post(&step, "application/json", b"{\"seq\": \xff\xfe}")),
        ("deep nesting", post(&step, "application/json", format!("{{\"seq\":1,\"agents\":{}}}", &nested[..60_000]).as_bytes())),
        ("huge number", post(&step, "application/json", b"{\"seq\": 1e999999}")),
        ("negative seq", post(&step, "application/json", b"{\"seq\": -5}")),
        ("u64 overflow", post(&step, "application/json", b"{\"seq\": 18446744073709551616}")),
        ("null body", post(&step, "application/json", b"null")),
        ("array body", post(&step, "application/json", b"[1,2,3]")),
        ("empty body", post(&step, "application/json", b"")),
        ("wrong type", post(&step, "application/json", b"{\"seq\": 1, \"agents\": \"all\"}")),
        ("string row", post(&step, "application/json", b"{\"seq\": 1, \"agents\": [{\"id\": \"r1\", \"position\": {\"row\": \"0\", \"col\": 0}}]}")),
        ("NUL in id", post(&step, "application/json", b"{\"seq\": 1, \"agents\": [{\"id\": \"r\\u0000\", \"position\": {\"row\": 0, \"col\": 0}}]}")),
        ("oversized", post("/v1/sessions", "application/json", &vec![b' '; 200_000])),
        ("lying length", b"POST /v1/sessions HTTP/1.1\r\nHost: x\r\nContent-Type: application/json\r\nContent-Length: 99999999999\r\n\r\n{}".to_vec()),
        ("bad chunking", b"POST /v1/sessions HTTP/1.1\r\nHost: x\r\nContent-Type: application/json\r\nTransfer-Encoding: chunked\r\n\r\nzz\r\n{}\r\n0\r\n\r\n".to_vec()),
        ("garbage", b"\x16\x03\x01\x02\x00\x01\x00\x01\xfc\x03\x03 not http at all\r\n\r\n".to_vec()),
        ("long path", format!("GET /v1/sessions/{} HTTP/1.1\r\nHost: x\r\nConnection: close\r\n\r\n", "a".repeat(60_000)).into_bytes()),
        ("many headers", {
            let mut r = b"GET /healthz HTTP/1.1\r\nHost: x\r\n".to_vec();
            for i in 0..500 {
                r.extend_from_slice(format!("X-H{i}: v\r\n").as_bytes());
            }
            r.extend_from_slice(b"\r\n");
            r
        }),
        ("bad ws upgrade", format!("GET /v1/sessions/{id}/ws HTTP/1.1\r\nHost: x\r\nConnection: close\r\n\r\n").into_bytes()),
        ("bad method", format!("PATCH /v1/sessions/{id} HTTP/1.1\r\nHost: x\r\nConnection: close\r\n\r\n").into_bytes()),
    ];
    for (what, bytes) in cases {
        match raw(s.addr, &bytes).await {
            None => {}
            Some(code) => assert!((400..500).contains(&code), "{what}: answered {code}"),
        }
    }
    // A huge WebSocket message closes that socket, nothing else.
    let mut ws = ws_connect(&s, &id).await;
    ws_next(&mut ws).await;
    let _ = ws.send(Message::Text("x".repeat(200_000).into())).await;
    let closed = tokio::time::timeout(std::time::Duration::from_secs(5), async {
        loop {
            match ws.next().await {
                None | Some(Err(_)) | Some(Ok(Message::Close(_))) => break,
                _ => {}
            }
        }
    })
    .await;
    assert!(closed.is_ok(), "an oversized message closes the socket");
    // The session is unharmed.
    let (st, state) = s.get(&format!("/v1/sessions/{id}")).await;
    assert_eq!((st, state["session"]["seq"].as_u64()), (200, Some(0)));
    s.stop().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn an_idempotency_key_makes_session_creation_safe_to_retry() {
    let s = Server::start().await;
    let body = json!({"map": rows_map(), "name": "hall"});
    let create = |key: &'static str, body: Value| {
        s.client
            .post(s.url("/v1/sessions"))
            .header("Idempotency-Key", key)
            .json(&body)
            .send()
    };
    let a = create("k-1", body.clone()).await.unwrap();
    assert_eq!(a.headers()["idempotent-replayed"], "false");
    let a: Value = a.json().await.unwrap();
    // The answer was lost; the client retries, twice at once.
    let (b, c) = tokio::join!(create("k-1", body.clone()), create("k-1", body.clone()));
    let (b, c) = (b.unwrap(), c.unwrap());
    assert_eq!((b.status().as_u16(), c.status().as_u16()), (201, 201));
    assert_eq!(b.headers()["idempotent-replayed"], "true");
    let b: Value = b.json().await.unwrap();
    assert_eq!(a["session"]["id"], b["session"]["id"]);
    let (_, l) = s.get("/v1/sessions").await;
    assert_eq!(l["total"], 1, "one session for three calls");
    let (st, p) = common::decode(
        create("k-1", json!({"map": rows_map(), "name": "other"}))
            .await
            .unwrap(),
    )
    .await;
    assert_eq!(
        (st, p["field"].as_str()),
        (422, Some("Idempotency-Key")),
        "{p}"
    );
    let (st, _) = common::decode(create("bad key", body.clone()).await.unwrap()).await;
    assert_eq!(st, 422);
    let id = a["session"]["id"].as_str().unwrap();
    s.delete(&format!("/v1/sessions/{id}")).await;
    let (st, _) = common::decode(create("k-1", body).await.unwrap()).await;
    assert_eq!(st, 409, "the keyed session was deleted");
    s.stop().await;
}

/// A MovingAI text whose header declares more cells than it holds (here 4 billion rows in
/// about 150 bytes) is a 422 naming the map text, and the server keeps serving.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_map_header_larger_than_its_text_is_refused_and_the_server_lives() {
    let s = Server::start().await;
    let text = "type octile\nheight 4294967295\nwidth 4294967295\nmap\n..\n..\n";
    let body = json!({
        "map": {"kind": "movingai", "text": text},
        "agents": [{"id": "r1", "start": {"row": 0, "col": 0}, "goal": {"row": 1, "col": 1}}],
    });
    let (st, p) = s.post("/v1/sessions", &body).await;
    assert_eq!(st, 422, "{p}");
    assert_eq!(p["field"], "map.text", "{p}");
    assert!(p["detail"].as_str().unwrap().contains("declares"), "{p}");
    let (st, _) = s.get("/v1/sessions").await;
    assert_eq!(st, 200, "the server still answers");
    s.stop().await;
}

/// WebSockets have a bound of their own (`--max-websockets`): one more is answered 503
/// naming the flag, and a closed socket frees its place. (Sockets live outside the
/// request concurrency limit, and nothing bounded them.)
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn websockets_beyond_their_limit_are_refused_and_a_closed_one_frees_its_place() {
    let s = Server::with(
        Limits {
            max_websockets: 2,
            ..Limits::default()
        },
        Vec::new(),
    )
    .await;
    let id = s
        .create(json!({"map": {"kind": "rows", "rows": ["...."]}}))
        .await;
    let mut first = ws_connect(&s, &id).await;
    let _second = ws_connect(&s, &id).await;
    ws_next(&mut first).await;
    let url = format!("ws://{}/v1/sessions/{id}/ws", s.addr);
    match tokio_tungstenite::connect_async(&url).await {
        Err(tokio_tungstenite::tungstenite::Error::Http(r)) => {
            assert_eq!(r.status(), 503);
            let body = String::from_utf8_lossy(r.body().as_deref().unwrap_or_default()).to_string();
            assert!(body.contains("--max-websockets"), "{body}");
        }
        other => panic!("a third socket: {:?}", other.map(|_| ())),
    }
    first.close(None).await.unwrap();
    drop(first);
    let mut again = None;
    for _ in 0..50 {
        if let Ok((ws, _)) = tokio_tungstenite::connect_async(&url).await {
            again = Some(ws);
            break;
        }
        tokio::time::sleep(std::time::Duration::from_millis(50)).await;
    }
    ws_next(
        again
            .as_mut()
            .expect("a closed socket's place is free again"),
    )
    .await;
}

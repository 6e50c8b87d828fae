//! External sessions plan for physical robots, on the real server: an arrived robot keeps
//! its cell, a held robot stands still and is never entered, a robot parked on its goal or
//! held is not taken for a looping one (nor is a robot waiting behind it), goals travel
//! in the step, every move into an occupied cell names the robot it waits for, and no
//! robot is driven into another whichever robots fail to move (and each action's `mode`
//! says who chose it); a simulated `block_both` session never proposes a move its
//! simulator refuses.

mod common;

use chs::grid::{Action, Cell};
use chs::maps::Instance;
use chs::sim::{CollisionSystem, Delays, Env, FleetObs, OnTarget, SimConfig};
use common::{reports, Server};
use serde_json::{json, Value};
use std::collections::HashMap;

/// A corridor one cell wide and 7 long, between walls.
fn corridor() -> Value {
    json!({"kind": "rows", "rows": ["#######", ".......", "#######"]})
}

fn pos(v: &Value) -> (u64, u64) {
    (v["row"].as_u64().unwrap(), v["col"].as_u64().unwrap())
}

/// The action of `id` in a step response.
fn action<'a>(r: &'a Value, id: &str) -> Option<&'a Value> {
    r["actions"]
        .as_array()
        .unwrap()
        .iter()
        .find(|a| a["id"] == id)
}

/// A controller whose robots carry out every action they are given.
struct Floor {
    at: HashMap<String, (u64, u64)>,
    seq: u64,
}

impl Floor {
    fn new(robots: &[(&str, (u64, u64))]) -> Floor {
        Floor {
            at: robots.iter().map(|(id, p)| (id.to_string(), *p)).collect(),
            seq: 0,
        }
    }

    fn reports(&self, extra: &HashMap<&str, Value>) -> Vec<Value> {
        let mut ids: Vec<&String> = self.at.keys().collect();
        ids.sort();
        ids.into_iter()
            .map(|id| {
                let (row, col) = self.at[id];
                let mut r = json!({"id": id, "position": {"row": row, "col": col}});
                if let Some(Value::Object(more)) = extra.get(id.as_str()) {
                    for (k, v) in more {
                        r[k] = v.clone();
                    }
                }
                r
            })
            .collect()
    }

    /// One step: report, get the answer, move every robot as told.
    async fn step(&mut self, s: &Server, id: &str, extra: &HashMap<&str, Value>) -> Value {
        self.seq += 1;
        let body = json!({"seq": self.seq, "agents": self.reports(extra)});
        let (st, r) = s.post(&format!("/v1/sessions/{id}/step"), &body).await;
        assert_eq!(st, 200, "{r}");
        for a in r["actions"].as_array().unwrap() {
            self.at
                .insert(a["id"].as_str().unwrap().to_string(), pos(&a["next"]));
        }
        r
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn an_arrived_robot_keeps_its_cell_until_it_is_removed() {
    let s = Server::start().await;
    let id = s
        .create(json!({"map": corridor(), "agents": [
            {"id": "a", "start": {"row": 1, "col": 2}, "goal": {"row": 1, "col": 3}},
            {"id": "b", "start": {"row": 1, "col": 0}, "goal": {"row": 1, "col": 6}}]}))
        .await;
    let mut floor = Floor::new(&[("a", (1, 2)), ("b", (1, 0))]);
    let none = HashMap::new();
    let mut arrived = false;
    for _ in 0..12 {
        let r = floor.step(&s, &id, &none).await;
        if arrived {
            assert!(
                action(&r, "a").is_none(),
                "a finished: no more actions: {r}"
            );
        }
        arrived |= r["arrived"].as_array().unwrap().contains(&json!("a"));
        assert_ne!(
            floor.at["b"], floor.at["a"],
            "b was sent into a's cell: {r}"
        );
    }
    assert!(arrived);
    assert_eq!(floor.at["a"], (1, 3), "a arrived and stays");
    assert_eq!(floor.at["b"], (1, 2), "b waits behind a, in the corridor");
    // The POGEMA way of vanishing: the controller removes the robot.
    let (st, r) = s.delete(&format!("/v1/sessions/{id}/agents/a")).await;
    assert!(st == 200 || st == 204, "{st} {r}");
    floor.at.remove("a");
    for _ in 0..12 {
        floor.step(&s, &id, &none).await;
    }
    assert_eq!(floor.at["b"], (1, 6), "the way is free once a is gone");
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_held_robot_is_never_entered_and_neither_it_nor_the_one_waiting_behind_it_loops() {
    let s = Server::start().await;
    let id = s
        .create(json!({"map": corridor(), "agents": [
            {"id": "a", "start": {"row": 1, "col": 3}, "goal": {"row": 1, "col": 6}},
            {"id": "b", "start": {"row": 1, "col": 0}, "goal": {"row": 1, "col": 5}}]}))
        .await;
    let mut floor = Floor::new(&[("a", (1, 3)), ("b", (1, 0))]);
    let hold = HashMap::from([("a", json!({"hold": true}))]);
    let mut last = Value::Null;
    for _ in 0..10 {
        last = floor.step(&s, &id, &hold).await;
        let a = action(&last, "a").unwrap();
        assert_eq!(a["action_name"], "wait", "{last}");
        assert_ne!(a["reason"], "loop", "a held robot is not looping: {last}");
        assert_eq!(floor.at["a"], (1, 3));
        assert_ne!(
            floor.at["b"],
            (1, 3),
            "b was sent into the held robot: {last}"
        );
    }
    assert_eq!(floor.at["b"], (1, 2));
    let b = action(&last, "b").unwrap();
    assert_eq!(b["action_name"], "wait", "{last}");
    assert_eq!(
        (&b["mode"], &b["reason"]),
        (&json!("planner"), &json!("dstar")),
        "b waits behind the held robot: waiting, not looping: {last}"
    );
    // Released, a goes on and b follows.
    for _ in 0..8 {
        floor.step(&s, &id, &HashMap::new()).await;
    }
    assert_eq!((floor.at["a"], floor.at["b"]), ((1, 6), (1, 5)));
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_robot_parked_on_its_goal_is_not_looping() {
    let s = Server::start().await;
    let open = json!({"kind": "rows", "rows": [".....", ".....", "....."]});
    let id = s
        .create(
            json!({"map": open, "config": {"on_target": "nothing"}, "agents": [
            {"id": "a", "start": {"row": 0, "col": 0}, "goal": {"row": 0, "col": 1}}]}),
        )
        .await;
    let mut floor = Floor::new(&[("a", (0, 0))]);
    for k in 0..8 {
        let r = floor.step(&s, &id, &HashMap::new()).await;
        if k > 0 {
            let a = action(&r, "a").unwrap();
            assert_eq!(a["action_name"], "wait", "{r}");
            assert_eq!(a["reason"], "dstar", "parked on its goal: {r}");
        }
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_new_goal_travels_in_the_step_and_a_bad_one_changes_nothing() {
    let s = Server::start().await;
    let id = s
        .create(json!({"map": corridor(), "agents": [
            {"id": "a", "start": {"row": 1, "col": 2}, "goal": {"row": 1, "col": 3}}]}))
        .await;
    let mut floor = Floor::new(&[("a", (1, 2))]);
    let r = floor.step(&s, &id, &HashMap::new()).await;
    assert_eq!(floor.at["a"], (1, 3), "{r}");
    let r = floor.step(&s, &id, &HashMap::new()).await;
    assert_eq!(r["arrived"], json!(["a"]), "{r}");
    assert!(action(&r, "a").is_none(), "arrived under finish: {r}");
    // A goal on a wall: refused, naming the report's field; nothing changes.
    let bad = json!({"seq": floor.seq + 1, "agents": [
        {"id": "a", "position": {"row": 1, "col": 3}, "goal": {"row": 0, "col": 3}}]});
    let (st, p) = s.post(&format!("/v1/sessions/{id}/step"), &bad).await;
    assert_eq!(st, 422, "{p}");
    assert_eq!(p["field"], "agents[0].goal", "{p}");
    assert_eq!(p["agent"], "a", "{p}");
    let (_, st_) = s.get(&format!("/v1/sessions/{id}")).await;
    assert_eq!(st_["agents"][0]["goal"], json!({"row": 1, "col": 3}));
    // The next task in the step itself: one round trip.
    let next = HashMap::from([("a", json!({"goal": {"row": 1, "col": 0}}))]);
    let r = floor.step(&s, &id, &next).await;
    let a = action(&r, "a").expect("planned again");
    assert_eq!(a["action_name"], "left", "{r}");
    let (_, st_) = s.get(&format!("/v1/sessions/{id}")).await;
    assert_eq!(st_["agents"][0]["goal"], json!({"row": 1, "col": 0}));
    assert_eq!(st_["agents"][0]["active"], true);
}

/// Robots that fail to move at random (and four frozen for 20 steps each) on a physical
/// floor that honours `after`: nobody is ever driven into another robot, and every move
/// into a cell occupied at the start of the step names that cell's robot.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn with_delays_and_freezes_no_robot_is_driven_into_another() {
    let s = Server::start().await;
    for (delay, freeze, seed) in [(0.3, 0, 7), (0.0, 4, 8)] {
        let inst = Instance::random(16, 0.2, 12, seed).unwrap();
        let ids: Vec<String> = (0..12).map(|i| format!("r{i}")).collect();
        let agents: Vec<Value> = (0..12)
            .map(|i| {
                json!({"id": ids[i],
                    "start": {"row": inst.starts[i].row, "col": inst.starts[i].col},
                    "goal": {"row": inst.goals[i].row, "col": inst.goals[i].col}})
            })
            .collect();
        let id = s
            .create(
                json!({"map": {"kind": "rows", "rows": vec![".".repeat(16); 16]},
                "agents": agents, "config": {"on_target": "nothing"}}),
            )
            .await;
        let floor = SimConfig {
            collision: CollisionSystem::Simultaneous,
            on_target: OnTarget::Nothing,
            max_steps: 200,
            seed,
            ..SimConfig::default()
        };
        let mut env = Env::new(&inst, floor).unwrap();
        let mut delays = Delays::new(delay, freeze, 12, 200, seed).unwrap();
        let mut obs = FleetObs::default();
        let mut seq = 0;
        let mut waited_for = 0;
        let mut overridden = 0;
        while !env.is_done() {
            seq += 1;
            let body = json!({"seq": seq, "agents": reports(&env, &ids, &mut obs)});
            let (st, r) = s.post(&format!("/v1/sessions/{id}/step"), &body).await;
            assert_eq!(st, 200, "{r}");
            let at: HashMap<Cell, usize> = (0..12).map(|i| (env.position(i), i)).collect();
            let mut actions = vec![Action::Wait; 12];
            for a in r["actions"].as_array().unwrap() {
                let i = ids.iter().position(|x| *x == a["id"]).unwrap();
                actions[i] = Action::from_index(a["action"].as_u64().unwrap() as u8).unwrap();
                let (row, col) = pos(&a["next"]);
                let next = Cell::new(row as u32, col as u32);
                let after: Vec<&str> = a["after"]
                    .as_array()
                    .unwrap()
                    .iter()
                    .map(|v| v.as_str().unwrap())
                    .collect();
                // Honest labels: who chose the executed action, and whether that overrode
                // the agent's own proposal.
                let (mode, reason) = (a["mode"].as_str().unwrap(), a["reason"].as_str().unwrap());
                assert_eq!(a["shielded"] == true, mode == "inheritance", "{a}");
                match mode {
                    "planner" => assert_eq!(reason, "dstar", "{a}"),
                    "policy" => assert_ne!(reason, "dstar", "{a}"),
                    _ => overridden += 1,
                }
                match at.get(&next) {
                    Some(&j) if j != i => {
                        assert_eq!(after, [ids[j].as_str()], "seq {seq}: {a}");
                        waited_for += 1;
                    }
                    _ => assert!(after.is_empty(), "seq {seq}: {a}"),
                }
            }
            let failed = delays.draw(env.step_count(), 12).to_vec();
            env.step_failing(&actions, &failed);
            assert_eq!(env.metrics().collisions, 0, "seq {seq}: {r}");
        }
        assert!(
            waited_for > 0,
            "some trains formed (delay {delay}, freeze {freeze})"
        );
        assert!(overridden > 0, "the inheritance overrode some proposals");
        if delay > 0.0 {
            assert!(env.metrics().failed_moves > 0);
        }
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_block_both_simulation_is_never_asked_for_a_move_it_refuses() {
    let s = Server::start().await;
    let id = s
        .create(json!({
            "world": "simulated",
            "map": {"kind": "generate", "generator": "random", "width": 16, "height": 16,
                    "density": 0.2, "seed": 5},
            "random_agents": {"count": 24, "seed": 5},
            "config": {"collision": "block_both", "max_steps": 120}
        }))
        .await;
    for seq in 1..=120 {
        let (st, r) = s
            .post(&format!("/v1/sessions/{id}/step"), &json!({"seq": seq}))
            .await;
        assert_eq!(st, 200, "{r}");
        if r["done"] == true {
            break;
        }
    }
    let (_, m) = s.get(&format!("/v1/sessions/{id}/metrics")).await;
    assert_eq!(m["episode"]["blocked_moves"], 0, "{m}");
    assert!(m["episode"]["isr"].as_f64().unwrap() > 0.5, "{m}");
    // An external world's setting, refused on a simulated one.
    let (st, p) = s
        .post(
            "/v1/sessions",
            &json!({"world": "simulated", "map": common::rows_map(),
                "random_agents": {"count": 2}, "config": {"execution": "sequential"}}),
        )
        .await;
    assert_eq!(st, 422, "{p}");
    assert_eq!(p["field"], "config.execution");
}

/// Two robots whose goals lie one behind the other in a dead-end corridor, the robot for
/// the inner goal coming second, arrived robots staying (`nothing`): under both executions
/// both end on their goals (the outer one steps aside and comes back), and the answers,
/// the session's metrics and `/metrics` say that the never-stuck fallback drove them.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_goal_behind_a_goal_is_reached_under_both_executions_and_the_fallback_says_so() {
    let s = Server::start().await;
    for execution in ["simultaneous", "sequential"] {
        let id = s
            .create(json!({
                "map": {"kind": "rows", "rows": ["......", "###.##", "###.##", "###.##"]},
                "agents": [
                    {"id": "a", "start": {"row": 0, "col": 2}, "goal": {"row": 1, "col": 3}},
                    {"id": "b", "start": {"row": 0, "col": 0}, "goal": {"row": 3, "col": 3}}],
                "config": {"on_target": "nothing", "execution": execution, "obs_radius": 2}}))
            .await;
        let mut floor = Floor::new(&[("a", (0, 2)), ("b", (0, 0))]);
        let none = HashMap::new();
        let mut fallback = false;
        let mut home = false;
        for _ in 0..120 {
            let r = floor.step(&s, &id, &none).await;
            for a in r["actions"].as_array().unwrap() {
                if a["mode"] == "fallback" {
                    assert_eq!(a["reason"], "stall", "{r}");
                    fallback = true;
                }
            }
            assert_ne!(
                floor.at["a"], floor.at["b"],
                "{execution}: a collision: {r}"
            );
            if floor.at["a"] == (1, 3) && floor.at["b"] == (3, 3) {
                home = true;
                break;
            }
        }
        assert!(home, "{execution}: not both home: {:?}", floor.at);
        assert!(fallback, "{execution}: no action came from the fallback");
        let (_, m) = s.get(&format!("/v1/sessions/{id}/metrics")).await;
        assert!(m["stall_steps"].as_u64().unwrap() > 0, "{m}");
    }
    let text = s.text("/metrics").await;
    let searches = text
        .lines()
        .find_map(|l| l.strip_prefix("chs_fallback_searches_total "))
        .expect("the counter is exposed");
    assert!(searches.trim().parse::<u64>().unwrap() >= 2, "{text}");
    s.stop().await;
}

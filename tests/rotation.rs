//! Robots that turn (`config.motion: "rotate"`), on the real server: a controller whose
//! robots drive only the way they face and turn a quarter a step gets them through a
//! corridor swap (one ducks into a bay) and turns a whole train around, under both
//! executions, with no two robots ever in one cell, no swap, and every `forward` the way
//! the robot faces; a station that four turning robots share serves each in turn; a
//! simulated session reports headings and commands; a heading where robots do not turn is
//! refused, naming the field.

mod common;

use common::Server;
use serde_json::{json, Value};
use std::collections::HashMap;

/// A robot of the controller: its cell and heading.
#[derive(Clone, Copy, Debug, PartialEq)]
struct Body {
    at: (i64, i64),
    heading: char,
}

fn ahead(b: Body) -> (i64, i64) {
    let (r, c) = b.at;
    match b.heading {
        'N' => (r - 1, c),
        'E' => (r, c + 1),
        'S' => (r + 1, c),
        _ => (r, c - 1),
    }
}

fn turned(h: char, cw: bool) -> char {
    let order = ['N', 'E', 'S', 'W'];
    let k = order.iter().position(|&x| x == h).unwrap();
    order[(k + if cw { 1 } else { 3 }) % 4]
}

/// A controller of robots that turn: reports cells and headings, carries out each
/// command (in the session's agent order, as the `sequential` rule does, or all at once)
/// and checks the joint action it is given.
struct Fleet {
    ids: Vec<String>,
    bodies: HashMap<String, Body>,
    /// New goals to send in the next report (a robot's next errand).
    next_goals: HashMap<String, (i64, i64)>,
    seq: u64,
}

impl Fleet {
    fn new(robots: &[(&str, (i64, i64), char)]) -> Fleet {
        Fleet {
            ids: robots.iter().map(|r| r.0.to_string()).collect(),
            bodies: robots
                .iter()
                .map(|&(id, at, heading)| (id.to_string(), Body { at, heading }))
                .collect(),
            next_goals: HashMap::new(),
            seq: 0,
        }
    }

    /// One step: report, get the answer, check it, carry it out. Returns the answer.
    async fn step(&mut self, s: &Server, id: &str) -> Value {
        self.seq += 1;
        let agents: Vec<Value> = self
            .ids
            .iter()
            .map(|i| {
                let b = self.bodies[i];
                let mut r = json!({"id": i, "position": {"row": b.at.0, "col": b.at.1},
                       "heading": b.heading.to_string()});
                if let Some(g) = self.next_goals.remove(i) {
                    r["goal"] = json!({"row": g.0, "col": g.1});
                }
                r
            })
            .collect();
        let (st, r) = s
            .post(
                &format!("/v1/sessions/{id}/step"),
                &json!({"seq": self.seq, "agents": agents}),
            )
            .await;
        assert_eq!(st, 200, "{r}");
        let before = self.bodies.clone();
        for a in r["actions"].as_array().unwrap() {
            let rid = a["id"].as_str().unwrap().to_string();
            let b = before[&rid];
            let name = a["action_name"].as_str().unwrap();
            let next = (
                a["next"]["row"].as_i64().unwrap(),
                a["next"]["col"].as_i64().unwrap(),
            );
            let after = match name {
                "forward" => {
                    assert_eq!(next, ahead(b), "{rid} drives only the way it faces: {r}");
                    Body {
                        at: next,
                        heading: b.heading,
                    }
                }
                "turn_cw" | "turn_ccw" | "wait" => {
                    assert_eq!(next, b.at, "{rid} stays while it turns or waits: {r}");
                    let h = match name {
                        "turn_cw" => turned(b.heading, true),
                        "turn_ccw" => turned(b.heading, false),
                        _ => b.heading,
                    };
                    Body {
                        at: b.at,
                        heading: h,
                    }
                }
                other => panic!("{rid}: {other} is no rotation action: {r}"),
            };
            assert_eq!(
                a["heading"].as_str().unwrap(),
                after.heading.to_string(),
                "{r}"
            );
            self.bodies.insert(rid, after);
        }
        self.check_no_collision(&before, &r);
        r
    }

    /// No two robots in one cell, no swap, and a robot enters a cell only if its robot
    /// left it in the same step.
    fn check_no_collision(&self, before: &HashMap<String, Body>, r: &Value) {
        let ids = &self.ids;
        for a in ids {
            for b in ids {
                if a == b {
                    continue;
                }
                let (a0, b0) = (before[a].at, before[b].at);
                let (a1, b1) = (self.bodies[a].at, self.bodies[b].at);
                assert_ne!(a1, b1, "{a} and {b} in one cell: {r}");
                assert!(!(a1 == b0 && b1 == a0), "{a} and {b} swapped: {r}");
                assert!(!(a1 == b0 && b1 == b0), "{a} drove into {b}: {r}");
            }
        }
    }
}

/// A robot of a new session: id, start, heading, goal.
type Robot<'a> = (&'a str, (i64, i64), char, (i64, i64));

async fn rotating_session(
    s: &Server,
    rows: &[&str],
    robots: &[Robot<'_>],
    execution: &str,
) -> String {
    let agents: Vec<Value> = robots
        .iter()
        .map(|&(id, at, h, goal)| {
            json!({"id": id, "start": {"row": at.0, "col": at.1},
                   "goal": {"row": goal.0, "col": goal.1}, "heading": h.to_string()})
        })
        .collect();
    s.create(
        json!({"map": {"kind": "rows", "rows": rows}, "agents": agents,
                    "config": {"motion": "rotate", "execution": execution,
                               "on_target": "nothing"}}),
    )
    .await
}

/// Steps until every robot stands on its goal (at most `limit` steps).
async fn until_all_home(
    s: &Server,
    id: &str,
    fleet: &mut Fleet,
    goals: &HashMap<String, (i64, i64)>,
    limit: u32,
) -> u32 {
    for t in 1..=limit {
        fleet.step(s, id).await;
        if goals.iter().all(|(rid, g)| fleet.bodies[rid].at == *g) {
            return t;
        }
    }
    panic!("not home after {limit} steps: {:?}", fleet.bodies);
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn two_rotating_robots_swap_ends_of_a_corridor_with_a_bay() {
    let s = Server::start().await;
    let rows = ["###.###", ".......", "#######"];
    for execution in ["simultaneous", "sequential"] {
        let robots = [("a", (1, 0), 'E', (1, 6)), ("b", (1, 6), 'W', (1, 0))];
        let id = rotating_session(&s, &rows, &robots, execution).await;
        let mut fleet = Fleet::new(&[("a", (1, 0), 'E'), ("b", (1, 6), 'W')]);
        let goals = robots
            .iter()
            .map(|r| (r.0.to_string(), r.3))
            .collect::<HashMap<_, _>>();
        let t = until_all_home(&s, &id, &mut fleet, &goals, 80).await;
        assert!(
            t >= 8,
            "{execution}: {t} steps is faster than driving allows"
        );
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_train_facing_the_wrong_way_turns_around_and_drives_home() {
    let s = Server::start().await;
    let rows = ["..........", "..........", ".........."];
    for execution in ["simultaneous", "sequential"] {
        // Four robots in a row facing east; their goals are at the west end, same order.
        let robots = [
            ("a", (1, 6), 'E', (1, 0)),
            ("b", (1, 7), 'E', (1, 1)),
            ("c", (1, 8), 'E', (1, 2)),
            ("d", (1, 9), 'E', (1, 3)),
        ];
        let id = rotating_session(&s, &rows, &robots, execution).await;
        let mut fleet = Fleet::new(&robots.map(|r| (r.0, r.1, r.2)));
        let goals = robots
            .iter()
            .map(|r| (r.0.to_string(), r.3))
            .collect::<HashMap<_, _>>();
        until_all_home(&s, &id, &mut fleet, &goals, 80).await;
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_station_shared_by_turning_robots_serves_each_in_turn() {
    let s = Server::start().await;
    let rows = ["......."; 5];
    let station = (2, 3);
    // Robots, where they start facing which way, and their home (the next errand).
    let robots = [
        ("a", (0, 0), 'S', (0, 1)),
        ("b", (0, 6), 'W', (0, 5)),
        ("c", (4, 0), 'N', (4, 1)),
        ("d", (4, 6), 'E', (4, 5)),
    ];
    for execution in ["simultaneous", "sequential"] {
        let specs = robots.map(|r| (r.0, r.1, r.2, station));
        let id = rotating_session(&s, &rows, &specs, execution).await;
        let mut fleet = Fleet::new(&robots.map(|r| (r.0, r.1, r.2)));
        let mut served: Vec<&str> = Vec::new();
        let home = |f: &Fleet| robots.iter().all(|r| f.bodies[r.0].at == r.3);
        for _ in 0..150 {
            fleet.step(&s, &id).await;
            for (rid, _, _, h) in robots {
                if fleet.bodies[rid].at == station && !served.contains(&rid) {
                    // Served: its next errand is home.
                    served.push(rid);
                    fleet.next_goals.insert(rid.to_string(), h);
                }
            }
            if served.len() == robots.len() && home(&fleet) {
                break;
            }
        }
        let mut each = served.clone();
        each.sort_unstable();
        assert_eq!(each, ["a", "b", "c", "d"], "{execution}: served {served:?}");
        assert!(
            home(&fleet),
            "{execution}: not all home: {:?}",
            fleet.bodies
        );
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_simulated_rotating_session_answers_with_commands_and_headings() {
    let s = Server::start().await;
    let id = s
        .create(
            json!({"map": {"kind": "generate", "generator": "random", "width": 16, "height": 16,
                               "density": 0.1, "seed": 3},
                       "world": "simulated", "random_agents": {"count": 12, "seed": 1},
                       "config": {"motion": "rotate"}}),
        )
        .await;
    let mut turns = 0;
    for seq in 1..=40 {
        let (st, r) = s
            .post(&format!("/v1/sessions/{id}/step"), &json!({"seq": seq}))
            .await;
        assert_eq!(st, 200, "{r}");
        if r["done"] == true {
            break;
        }
        for a in r["actions"].as_array().unwrap() {
            let name = a["action_name"].as_str().unwrap();
            assert!(
                ["forward", "turn_cw", "turn_ccw", "wait"].contains(&name),
                "{r}"
            );
            turns += name.starts_with("turn") as u32;
            assert!(a["heading"].is_string(), "{r}");
        }
    }
    assert!(
        turns > 0,
        "robots that start facing north must turn somewhere"
    );
    let (st, v) = s.get(&format!("/v1/sessions/{id}")).await;
    assert_eq!(st, 200);
    assert!(v["agents"][0]["heading"].is_string(), "{v}");
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_heading_where_robots_do_not_turn_is_refused_naming_the_field() {
    let s = Server::start().await;
    let (st, v) = s
        .post(
            "/v1/sessions",
            &json!({"map": {"kind": "rows", "rows": ["...."]},
                    "agents": [{"id": "a", "start": {"row": 0, "col": 0},
                                "goal": {"row": 0, "col": 3}, "heading": "E"}]}),
        )
        .await;
    assert_eq!(st, 422, "{v}");
    assert_eq!(v["field"], "agents[0].heading", "{v}");
    assert!(v["detail"].as_str().unwrap().contains("rotate"), "{v}");
    let id = s
        .create(json!({"map": {"kind": "rows", "rows": ["...."]},
                       "agents": [{"id": "a", "start": {"row": 0, "col": 0},
                                   "goal": {"row": 0, "col": 3}}]}))
        .await;
    let (st, v) = s
        .post(
            &format!("/v1/sessions/{id}/step"),
            &json!({"seq": 1, "agents": [{"id": "a", "position": {"row": 0, "col": 0},
                                          "heading": "N"}]}),
        )
        .await;
    assert_eq!(st, 422, "{v}");
    assert_eq!(v["field"], "agents[0].heading", "{v}");
}

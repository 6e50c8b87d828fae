//! Shared goals on the real server (a station several robots deliver to,
//! `docs/shared-goals.md`): create and step reports accept them alike and refuse a bad goal
//! alike; robots queue at a held station and are served in turn, under both executions,
//! instead of pushing the holder off every step; a simulated station drains where arrived
//! robots leave.

mod common;

use common::Server;
use serde_json::{json, Value};
use std::collections::HashMap;

/// An open 5 x 7 floor with the station in the middle.
fn floor_map() -> Value {
    json!({"kind": "rows", "rows": [".......", ".......", ".......", ".......", "......."]})
}

const STATION: (u64, u64) = (2, 3);

fn pos(v: &Value) -> (u64, u64) {
    (v["row"].as_u64().unwrap(), v["col"].as_u64().unwrap())
}

fn at(p: (u64, u64)) -> Value {
    json!({"row": p.0, "col": p.1})
}

/// A cell, (row, col).
type Rc = (u64, u64);

/// Robots, their start and where each goes once served (its home).
const ROBOTS: [(&str, Rc, Rc); 4] = [
    ("a", (0, 0), (0, 1)),
    ("b", (0, 6), (0, 5)),
    ("c", (4, 0), (4, 1)),
    ("d", (4, 6), (4, 5)),
];

/// A warehouse controller: robots carry out their actions; a robot that has stood on the
/// station for `service` steps is sent home in its next report (its errand is done).
struct Controller {
    at: HashMap<&'static str, (u64, u64)>,
    on_station: HashMap<&'static str, u32>,
    served: Vec<&'static str>,
    sent_home: Vec<&'static str>,
    seq: u64,
}

impl Controller {
    fn new() -> Controller {
        Controller {
            at: ROBOTS.iter().map(|(id, s, _)| (*id, *s)).collect(),
            on_station: HashMap::new(),
            served: Vec::new(),
            sent_home: Vec::new(),
            seq: 0,
        }
    }

    fn reports(&mut self, service: u32) -> Vec<Value> {
        let mut out = Vec::new();
        for (id, _, home) in ROBOTS {
            let mut r = json!({"id": id, "position": at(self.at[id])});
            if self.on_station.get(id) == Some(&service) && !self.sent_home.contains(&id) {
                r["goal"] = at(home);
                self.sent_home.push(id);
            }
            out.push(r);
        }
        out
    }

    async fn step(&mut self, s: &Server, sid: &str, service: u32) -> Value {
        self.seq += 1;
        let body = json!({"seq": self.seq, "agents": self.reports(service)});
        let (st, r) = s.post(&format!("/v1/sessions/{sid}/step"), &body).await;
        assert_eq!(st, 200, "{r}");
        for a in r["actions"].as_array().unwrap() {
            let id = ROBOTS.iter().find(|x| x.0 == a["id"]).unwrap().0;
            self.at.insert(id, pos(&a["next"]));
        }
        let cells: std::collections::HashSet<_> = self.at.values().collect();
        assert_eq!(
            cells.len(),
            ROBOTS.len(),
            "two robots on a cell: {:?}",
            self.at
        );
        for (id, _, _) in ROBOTS {
            if self.at[id] == STATION {
                let n = self.on_station.entry(id).or_insert(0);
                if *n == 0 {
                    self.served.push(id);
                }
                *n += 1;
            }
        }
        r
    }
}

async fn station_session(s: &Server, execution: &str) -> String {
    let agents: Vec<Value> = ROBOTS
        .iter()
        .map(|(id, start, _)| json!({"id": id, "start": at(*start), "goal": at(STATION)}))
        .collect();
    s.create(json!({"map": floor_map(), "agents": agents,
        "config": {"on_target": "nothing", "execution": execution, "obs_radius": 2}}))
        .await
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_held_station_is_kept_and_its_queue_waits_near_it() {
    let s = Server::start().await;
    for execution in ["simultaneous", "sequential"] {
        let sid = station_session(&s, execution).await;
        let mut c = Controller::new();
        let mut arrivals = Vec::new();
        // Nobody is ever sent home: the first robot on the station keeps it.
        for _ in 0..40 {
            let r = c.step(&s, &sid, u32::MAX).await;
            arrivals.extend(r["arrived"].as_array().unwrap().iter().cloned());
        }
        assert_eq!(
            c.served.len(),
            1,
            "{execution}: the station changed hands: {:?}",
            c.served
        );
        assert_eq!(
            arrivals.len(),
            1,
            "{execution}: one arrival, kept: {arrivals:?}"
        );
        let holder = c.served[0];
        assert_eq!(c.at[holder], STATION);
        for (id, _, _) in ROBOTS.iter().filter(|r| r.0 != holder) {
            let (r, col) = c.at[id];
            let d = r.abs_diff(STATION.0) + col.abs_diff(STATION.1);
            assert!(
                d <= 2,
                "{execution}: {id} waits far from the station: {:?}",
                c.at
            );
        }
        let (_, st) = s.get(&format!("/v1/sessions/{sid}")).await;
        let arrived: Vec<&Value> = st["agents"]
            .as_array()
            .unwrap()
            .iter()
            .filter(|a| a["arrived"] == true)
            .collect();
        assert_eq!(arrived.len(), 1, "only the holder counts as arrived: {st}");
    }
    s.stop().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_station_queue_is_served_in_turn() {
    let s = Server::start().await;
    for execution in ["simultaneous", "sequential"] {
        let sid = station_session(&s, execution).await;
        let mut c = Controller::new();
        for _ in 0..80 {
            c.step(&s, &sid, 2).await;
            let home = ROBOTS.iter().all(|(id, _, h)| c.at[id] == *h);
            if home && c.served.len() == ROBOTS.len() {
                break;
            }
        }
        let mut served = c.served.clone();
        served.sort_unstable();
        assert_eq!(
            served,
            vec!["a", "b", "c", "d"],
            "{execution}: each served once: {:?}",
            c.served
        );
        for (id, _, h) in ROBOTS {
            assert_eq!(c.at[id], h, "{execution}: {id} is not home: {:?}", c.at);
        }
    }
    s.stop().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn create_and_step_reports_check_goals_alike() {
    let s = Server::start().await;
    let map = json!({"kind": "rows", "rows": ["....", ".#..", "...."]});
    let shared = |world: &str, on_target: &str| {
        json!({"world": world, "map": map, "config": {"on_target": on_target}, "agents": [
            {"id": "a", "start": {"row": 0, "col": 0}, "goal": {"row": 2, "col": 3}},
            {"id": "b", "start": {"row": 2, "col": 0}, "goal": {"row": 2, "col": 3}}]})
    };
    // A shared goal is accepted in every mode and world, as step reports accept it.
    for world in ["external", "simulated"] {
        for on_target in ["nothing", "finish", "restart"] {
            if world == "external" && on_target == "restart" {
                continue; // restart draws goals in a simulated world only
            }
            let (st, r) = s.post("/v1/sessions", &shared(world, on_target)).await;
            assert_eq!(st, 201, "{world} {on_target}: {r}");
        }
    }
    let sid = s.create(shared("external", "nothing")).await;
    let step = |seq: u64, goal: Value| {
        json!({"seq": seq, "agents": [
            {"id": "a", "position": {"row": 0, "col": 0}, "goal": goal},
            {"id": "b", "position": {"row": 2, "col": 0}}]})
    };
    let (st, r) = s
        .post(
            &format!("/v1/sessions/{sid}/step"),
            &step(1, json!({"row": 2, "col": 3})),
        )
        .await;
    assert_eq!(st, 200, "{r}");
    // A goal on a wall: refused by both, naming the field, with the same words.
    let mut bad = shared("external", "nothing");
    bad["agents"][1]["goal"] = json!({"row": 1, "col": 1});
    let (st, create) = s.post("/v1/sessions", &bad).await;
    assert_eq!(st, 422, "{create}");
    assert_eq!(create["field"], "agents[1].goal", "{create}");
    let (st, report) = s
        .post(
            &format!("/v1/sessions/{sid}/step"),
            &step(2, json!({"row": 1, "col": 1})),
        )
        .await;
    assert_eq!(st, 422, "{report}");
    assert_eq!(report["field"], "agents[0].goal", "{report}");
    let words = |p: &Value| p["detail"].as_str().unwrap().to_string();
    assert!(
        words(&create).contains("goal (row 1, col 1) is a blocked cell"),
        "{create}"
    );
    assert!(
        words(&report).contains("goal (row 1, col 1) is a blocked cell"),
        "{report}"
    );
    s.stop().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_simulated_station_drains_where_arrived_robots_leave() {
    let s = Server::start().await;
    let agents: Vec<Value> = ROBOTS
        .iter()
        .map(|(id, start, _)| json!({"id": id, "start": at(*start), "goal": at(STATION)}))
        .collect();
    let sid = s
        .create(
            json!({"world": "simulated", "map": floor_map(), "agents": agents,
            "config": {"on_target": "finish"}}),
        )
        .await;
    let mut arrived = 0;
    for seq in 1..=64 {
        let (st, r) = s
            .post(&format!("/v1/sessions/{sid}/step"), &json!({"seq": seq}))
            .await;
        assert_eq!(st, 200, "{r}");
        arrived += r["arrived"].as_array().unwrap().len();
        if r["done"] == true {
            break;
        }
    }
    assert_eq!(
        arrived,
        ROBOTS.len(),
        "every robot reached the station in turn"
    );
    s.stop().await;
}

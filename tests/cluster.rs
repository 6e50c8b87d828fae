//! The cluster on loopback, for real: a PostgreSQL server (`CHS_TEST_POSTGRES`, from
//! `bash scripts/pg.sh`), three `chs serve` processes sharing it and HAProxy in front of
//! them with the deployment's configuration (`docker/haproxy.cfg`). Sixteen external
//! sessions are stepped through the proxy while, every 10 s for 60 s, the node holding the
//! most sessions is killed with SIGKILL (and started again, under the same node id, 5 s
//! later). Checked: every acknowledged step is in the store, with the answer that was
//! acknowledged; no step was applied twice (each session's step count is its seq, and its
//! log has one entry per seq); every session steps again after each failover; a WebSocket
//! watcher reconnects through the proxy and resyncs. The failover pause (the longest wait
//! of a session on the killed node between two acknowledged steps) is printed, p50 / p99.
//!
//! A second test pauses a node (SIGSTOP) past its lease: it stops serving on its own, the
//! other node takes its session over, and once resumed it redirects there. A third kills
//! the node of a simulated world stepping on its clock, which nobody asks for: another
//! node adopts it and its clock runs on there.
//!
//! `bash scripts/cluster-test.sh` runs them (installing HAProxy when missing); without
//! PostgreSQL or HAProxy it prints why it skips.

mod common;

use common::haproxy;
use common::pg;
use common::process::{start_port, Proc, StoreAt};
use futures_util::{SinkExt, StreamExt};
use serde_json::{json, Value};
use std::collections::BTreeMap;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};
use tokio_tungstenite::tungstenite::Message;

const SESSIONS: usize = 16;
/// A kill every this often, this many times.
const KILL_EVERY: Duration = Duration::from_secs(10);
const KILLS: usize = 6;
/// A killed node starts again this long after its kill (beyond the 3 s lease: the other
/// nodes take its sessions over meanwhile).
const RESTART_AFTER: Duration = Duration::from_secs(5);
/// Each client steps at most this often (20 Hz), so that 16 of them leave the 2-core CI
/// machine room for the nodes, the database and the proxy.
const STEP_EVERY: Duration = Duration::from_millis(50);

/// What one client saw: `(when, seq, response)` of each acknowledged step.
type Acks = Vec<(Instant, u64, Value)>;

struct Node {
    id: String,
    port: u16,
    proc: Option<Proc>,
}

impl Node {
    fn start(&mut self, at: &StoreAt) {
        let advertise = format!("http://127.0.0.1:{}", self.port);
        let args = ["--node-id", &self.id, "--advertise", &advertise];
        // The port of a killed node may take a moment to be free again.
        let mut tries = 0;
        self.proc = loop {
            match start_port(at, self.port, &args) {
                Ok(p) => break Some(p),
                Err(e) if tries < 20 => {
                    tries += 1;
                    eprintln!("node {} did not start ({e}); again", self.id);
                    std::thread::sleep(Duration::from_millis(250));
                }
                Err(e) => panic!("node {} does not start: {e}", self.id),
            }
        };
    }
}

fn client() -> reqwest::blocking::Client {
    reqwest::blocking::Client::builder()
        .timeout(Duration::from_secs(5))
        .build()
        .unwrap()
}

/// Steps session `id` through the proxy until `stop`, retrying a step until it is
/// answered 200 (the same seq: a step the server applied but whose answer was lost is
/// answered again from the store, never applied twice).
fn drive(base: String, id: String, stop: Arc<AtomicBool>, acks: Arc<Mutex<Acks>>) {
    let c = client();
    let mut seq = 1;
    let mut next = Instant::now();
    while !stop.load(Ordering::Acquire) {
        std::thread::sleep(next.saturating_duration_since(Instant::now()));
        let r = c
            .post(format!("{base}/v1/sessions/{id}/step"))
            .json(&json!({"seq": seq}))
            .send();
        match r {
            Ok(r) if r.status() == 200 => {
                let v: Value = r.json().unwrap();
                assert_eq!(v["seq"], seq, "{id}: the answer is for the step sent");
                acks.lock().unwrap().push((Instant::now(), seq, v));
                seq += 1;
                next = Instant::now() + STEP_EVERY;
            }
            // Refused connections, 503 while a lease is held by a dead node, timeouts:
            // the same step again, soon.
            Ok(r) => {
                let st = r.status().as_u16();
                assert!(
                    st == 503 || st == 502 || st == 504 || st == 307,
                    "{id} seq {seq}: unexpected {st}: {}",
                    r.text().unwrap_or_default()
                );
                next = Instant::now() + Duration::from_millis(20);
            }
            Err(_) => next = Instant::now() + Duration::from_millis(20),
        }
    }
}

/// A node on `port` advertising its own address, with a 1.5 s lease renewed every 0.5 s
/// (so that a lease lapses within the tests' waits), plus `extra` flags.
fn fast_node(at: &StoreAt, id: &str, port: u16, extra: &[&str]) -> Proc {
    let advertise = format!("http://127.0.0.1:{port}");
    let mut args = vec!["--node-id", id, "--advertise", &advertise];
    args.extend(["--lease-ttl-ms", "1500", "--renew-ms", "500"]);
    args.extend(extra);
    start_port(at, port, &args).unwrap()
}

/// The cluster tests' small session: one robot on a 1 x 6 floor.
fn one_robot() -> Value {
    json!({"map": {"kind": "rows", "rows": ["......"]},
        "agents": [{"id": "r", "start": {"row": 0, "col": 0}, "goal": {"row": 0, "col": 5}}]})
}

/// Step `seq`, sent to `url` (a session's step route, on some node).
fn step_at(c: &reqwest::blocking::Client, url: &str, seq: u64) -> reqwest::blocking::Response {
    c.post(url).json(&json!({"seq": seq})).send().unwrap()
}

/// A client that shows redirects instead of following them.
fn no_redirects() -> reqwest::blocking::Client {
    reqwest::blocking::Client::builder()
        .timeout(Duration::from_secs(10))
        .redirect(reqwest::redirect::Policy::none())
        .build()
        .unwrap()
}

/// What the WebSocket watcher saw.
#[derive(Default)]
struct Watched {
    connections: usize,
    /// `(connection, seq of the snapshot)` of each `snapshot` received.
    snapshots: Vec<(usize, u64)>,
    /// Step results by seq (each must be the same every time it is sent).
    results: BTreeMap<u64, Value>,
    /// The highest seq heard on each connection.
    last_by_connection: Vec<u64>,
}

/// Watches session `id` over a WebSocket through the proxy: subscribes (from the last seq
/// heard), asks for a `resync`, and reconnects whenever the socket ends.
async fn watch(addr: String, id: String, stop: Arc<AtomicBool>, seen: Arc<Mutex<Watched>>) {
    while !stop.load(Ordering::Acquire) {
        let url = format!("ws://{addr}/v1/sessions/{id}/ws");
        let connected = tokio::time::timeout(
            Duration::from_secs(2),
            tokio_tungstenite::connect_async(url),
        )
        .await;
        let Ok(Ok((mut ws, _))) = connected else {
            tokio::time::sleep(Duration::from_millis(100)).await;
            continue;
        };
        let (conn, since) = {
            let mut s = seen.lock().unwrap();
            s.connections += 1;
            s.last_by_connection.push(0);
            (s.connections, s.results.keys().last().copied())
        };
        let sub = json!({"type": "subscribe", "since_seq": since}).to_string();
        let resync = json!({"type": "resync"}).to_string();
        if ws.send(Message::Text(sub.into())).await.is_err()
            || ws.send(Message::Text(resync.into())).await.is_err()
        {
            continue;
        }
        loop {
            if stop.load(Ordering::Acquire) {
                return;
            }
            let m = match tokio::time::timeout(Duration::from_secs(3), ws.next()).await {
                Ok(Some(Ok(m))) => m,
                _ => break, // closed, failed, or silent: reconnect
            };
            let Message::Text(t) = m else { continue };
            let v: Value = serde_json::from_str(&t).unwrap();
            let mut s = seen.lock().unwrap();
            match v["type"].as_str().unwrap_or("") {
                "snapshot" => {
                    let seq = v["state"]["session"]["seq"].as_u64().unwrap();
                    s.snapshots.push((conn, seq));
                }
                "step_result" => {
                    let seq = v["result"]["seq"].as_u64().unwrap();
                    if let Some(prev) = s.results.get(&seq) {
                        assert_eq!(prev, &v["result"], "seq {seq} sent twice, differently");
                    }
                    s.results.insert(seq, v["result"].clone());
                    let last = s.last_by_connection.last_mut().unwrap();
                    *last = (*last).max(seq);
                }
                _ => {}
            }
        }
    }
}

fn percentile(sorted: &[f64], p: f64) -> f64 {
    sorted[((p * sorted.len() as f64).ceil() as usize).clamp(1, sorted.len()) - 1]
}

#[test]
fn three_nodes_behind_haproxy_lose_no_step_when_one_is_killed_every_ten_seconds() {
    let Some(bin) = haproxy::binary() else {
        eprintln!("SKIP the cluster test: no haproxy (install Debian's haproxy package)");
        return;
    };
    let Some(url) = pg::fresh_database("cluster") else {
        return;
    };
    let at = StoreAt::Postgres(url.clone());
    let mut nodes: Vec<Node> = (1..=3)
        .map(|i| Node {
            id: format!("chs{i}"),
            port: haproxy::free_port(),
            proc: None,
        })
        .collect();
    for n in &mut nodes {
        n.start(&at);
    }
    let addrs: [String; 3] = std::array::from_fn(|i| format!("127.0.0.1:{}", nodes[i].port));
    let proxy = haproxy::start(&bin, haproxy::free_port(), &addrs);
    let c = client();

    // 16 external sessions (4 robots on an 8 x 8 floor), created through the proxy.
    let ids: Vec<String> = (0..SESSIONS)
        .map(|i| {
            let r = c
                .post(format!("{}/v1/sessions", proxy.base))
                .json(
                    &json!({"map": {"kind": "rows", "rows": vec!["........"; 8]},
                    "agents": (0..4).map(|a| json!({"id": format!("r{a}"),
                        "start": {"row": a, "col": (i + a) % 8}, "goal": {"row": 7 - a, "col": 7}}))
                        .collect::<Vec<_>>(),
                    "config": {"on_target": "nothing"}}),
                )
                .send()
                .unwrap();
            common::created(r)
        })
        .collect();
    let spread = pg::query(
        &url,
        "SELECT node || ':' || count(*) FROM chs_leases GROUP BY node ORDER BY node",
    );
    eprintln!("sessions by node after the creates: {spread:?}");

    let stop = Arc::new(AtomicBool::new(false));
    let acks: Vec<Arc<Mutex<Acks>>> = (0..SESSIONS).map(|_| Arc::default()).collect();
    let drivers: Vec<_> = ids
        .iter()
        .zip(&acks)
        .map(|(id, a)| {
            let (base, id, stop, a) = (proxy.base.clone(), id.clone(), stop.clone(), a.clone());
            std::thread::spawn(move || drive(base, id, stop, a))
        })
        .collect();
    let watched = Arc::new(Mutex::new(Watched::default()));
    let watcher = {
        let (addr, id) = (
            proxy.base.trim_start_matches("http://").to_string(),
            ids[0].clone(),
        );
        let (stop, seen) = (stop.clone(), watched.clone());
        std::thread::spawn(move || {
            tokio::runtime::Builder::new_current_thread()
                .enable_all()
                .build()
                .unwrap()
                .block_on(watch(addr, id, stop, seen))
        })
    };

    // The kills: the first one at the node holding the watched session, then always the
    // node holding the most sessions.
    let start = Instant::now();
    let mut kills: Vec<(Instant, String, Vec<String>)> = Vec::new();
    for k in 0..KILLS {
        std::thread::sleep(
            (start + KILL_EVERY * k as u32 + KILL_EVERY / 2)
                .saturating_duration_since(Instant::now()),
        );
        let victim = if k == 0 {
            pg::query(
                &url,
                &format!("SELECT node FROM chs_leases WHERE session = '{}'", ids[0]),
            )
            .remove(0)
        } else {
            pg::query(
                &url,
                "SELECT node FROM chs_leases GROUP BY node ORDER BY count(*) DESC, node LIMIT 1",
            )
            .remove(0)
        };
        let held = pg::query(
            &url,
            &format!("SELECT session FROM chs_leases WHERE node = '{victim}'"),
        );
        let n = nodes
            .iter_mut()
            .find(|n| n.id == victim)
            .expect("a node of ours");
        n.proc.take().expect("running").kill9();
        let when = Instant::now();
        eprintln!(
            "{:>5.1} s: kill -9 {victim} ({} sessions)",
            (when - start).as_secs_f64(),
            held.len()
        );
        kills.push((when, victim.clone(), held));
        std::thread::sleep(RESTART_AFTER);
        n.start(&at);
        eprintln!(
            "{:>5.1} s: {victim} started again",
            start.elapsed().as_secs_f64()
        );
    }
    // The last failover gets its 10 s too.
    std::thread::sleep(
        (start + KILL_EVERY * KILLS as u32 + KILL_EVERY / 2)
            .saturating_duration_since(Instant::now()),
    );
    let end = Instant::now();
    stop.store(true, Ordering::Release);
    for d in drivers {
        d.join().expect("a client failed (its message above)");
    }
    watcher.join().expect("the WebSocket watcher failed");

    // Every session stepped after each failover, before the next kill (or the end).
    let mut pauses = Vec::new();
    for (k, (when, victim, held)) in kills.iter().enumerate() {
        let until = kills.get(k + 1).map_or(end, |n| n.0);
        for (id, a) in ids.iter().zip(&acks) {
            let a = a.lock().unwrap();
            assert!(
                a.iter().any(|(t, _, _)| t > when && *t < until),
                "session {id} did not step between kill {} ({victim}) and the next",
                k + 1
            );
            if held.contains(id) {
                // The pause: from the last acknowledged step before the kill to the first
                // after it.
                let before = a.iter().rev().find(|(t, _, _)| t <= when).map(|x| x.0);
                let after = a.iter().find(|(t, _, _)| t > when).map(|x| x.0);
                if let (Some(b), Some(f)) = (before, after) {
                    pauses.push((f - b).as_secs_f64());
                }
            }
        }
    }
    // Every acknowledged step is in the store, with its acknowledged answer; none twice.
    let (mut total, mut compared) = (0, 0);
    for (id, a) in ids.iter().zip(&acks) {
        let a = a.lock().unwrap();
        let last = a.last().map_or(0, |x| x.1);
        total += a.len();
        let counted = pg::query(
            &url,
            &format!(
                "SELECT greatest((SELECT max(n) + 1 FROM chs_log WHERE session = '{id}'),
                    (SELECT upto FROM chs_snapshots WHERE session = '{id}'), 0)"
            ),
        );
        assert_eq!(counted, [last.to_string()], "{id}: one log entry per step");
        compared += pg::check_stored_answers(&c, &proxy.base, &url, id, last, |seq| {
            a[seq as usize - 1].2.clone()
        });
    }
    assert!(
        compared > 0,
        "no log entry was compared with its acknowledgement"
    );
    // The watcher reconnected after its node's kill, resynced, and heard later steps.
    let w = watched.lock().unwrap();
    assert!(w.connections >= 2, "the WebSocket never reconnected");
    assert!(
        w.snapshots.iter().any(|(conn, _)| *conn >= 2),
        "no resync snapshot after a reconnect: {:?}",
        w.snapshots
    );
    let first = *w.last_by_connection.first().unwrap();
    assert!(
        w.last_by_connection.iter().skip(1).any(|&s| s > first),
        "no step heard after the reconnect: {:?}",
        w.last_by_connection
    );

    pauses.sort_by(f64::total_cmp);
    assert!(!pauses.is_empty());
    let secs = (end - start).as_secs_f64();
    println!(
        "cluster: {KILLS} kills in {secs:.0} s, {total} steps acknowledged ({:.0}/s), \
         WebSocket reconnected {} times; failover pause over {} sessions on killed nodes: \
         p50 {:.2} s, p99 {:.2} s, max {:.2} s",
        total as f64 / secs,
        w.connections - 1,
        pauses.len(),
        percentile(&pauses, 0.5),
        percentile(&pauses, 0.99),
        pauses.last().unwrap()
    );
    drop(proxy);
}

/// A node paused (SIGSTOP) past its lease stops serving by itself when it resumes, before
/// it renews: its session, taken over meanwhile by the other node, is never answered from
/// its memory; once it renews it redirects to the new holder. Requests for a session held
/// elsewhere are redirected (307, same path) while its holder's lease is fresh; an unknown
/// session is 404 on every node.
#[test]
fn a_node_paused_past_its_lease_stops_serving_and_its_session_moves() {
    let Some(url) = pg::fresh_database("paused") else {
        return;
    };
    let at = StoreAt::Postgres(url.clone());
    let start = |id: &str, port: u16| fast_node(&at, id, port, &[]);
    let (pa, pb) = (haproxy::free_port(), haproxy::free_port());
    let a = start("a", pa);
    let b = start("b", pb);
    let c = no_redirects();
    let r = c
        .post(format!("{}/v1/sessions", a.base))
        .json(&one_robot())
        .send()
        .unwrap();
    let id = common::created(r);
    let step =
        |base: &str, seq: u64| step_at(&c, &format!("{base}/v1/sessions/{id}/step?x=1"), seq);
    assert_eq!(step(&a.base, 1).status(), 200);
    let moved = step(&b.base, 2);
    assert_eq!(moved.status(), 307, "held by a, fresh");
    assert_eq!(
        moved.headers()["location"],
        format!("{}/v1/sessions/{id}/step?x=1", a.base).as_str()
    );
    let unknown = "7f3c1f9e-0a4b-4a8e-9a53-2f6f1b1e2c3d";
    for base in [&a.base, &b.base] {
        let r = c
            .get(format!("{base}/v1/sessions/{unknown}"))
            .send()
            .unwrap();
        assert_eq!(r.status(), 404);
    }

    a.signal("STOP");
    std::thread::sleep(Duration::from_millis(2500));
    let r = step(&b.base, 2);
    assert_eq!(
        r.status(),
        200,
        "b took the session over: {}",
        r.text().unwrap()
    );
    a.signal("CONT");
    // Resumed, a still has the session in memory, and must not answer from it.
    let r = step(&a.base, 3);
    assert!(
        r.status() == 503 || r.status() == 307,
        "a answered {} after its lease lapsed",
        r.status()
    );
    let t = Instant::now();
    loop {
        let r = step(&a.base, 3);
        if r.status() == 307 {
            assert!(r.headers()["location"]
                .to_str()
                .unwrap()
                .starts_with(&b.base));
            break;
        }
        assert_eq!(r.status(), 503, "a, before it renews");
        assert!(t.elapsed() < Duration::from_secs(5), "a never renewed");
        std::thread::sleep(Duration::from_millis(100));
    }
    assert_eq!(
        c.get(format!("{}/readyz", a.base)).send().unwrap().status(),
        200,
        "a is ready again"
    );
    assert_eq!(step(&b.base, 3).status(), 200);
    let state: Value = c
        .get(format!("{}/v1/sessions/{id}", b.base))
        .send()
        .unwrap()
        .json()
        .unwrap();
    assert_eq!(
        (&state["session"]["seq"], &state["session"]["step"]),
        (&json!(3), &json!(3))
    );
    let logs = a.logs();
    assert!(
        logs.contains("leases not renewed in time"),
        "a said it stopped serving: {logs}"
    );
    assert_eq!(
        pg::query(
            &url,
            &format!("SELECT node || ' ' || epoch FROM chs_leases WHERE session = '{id}'")
        ),
        ["b 2"]
    );
    b.kill9();
}

/// A simulated world stepping on its own clock is asked for by nobody: when its node dies,
/// a live node adopts it once the dead node has been expired for a lease more, and its
/// clock runs on there (its log grows with no request); then it answers there, every step
/// once.
#[test]
fn a_clock_driven_session_of_a_dead_node_is_adopted_and_steps_on() {
    let Some(url) = pg::fresh_database("adopted") else {
        return;
    };
    let at = StoreAt::Postgres(url.clone());
    let start = |id: &str, port: u16| fast_node(&at, id, port, &[]);
    let a = start("a", haproxy::free_port());
    let b = start("b", haproxy::free_port());
    let c = client();
    let r = c
        .post(format!("{}/v1/sessions", a.base))
        .json(
            &json!({"world": "simulated", "map": {"kind": "generate", "generator": "random",
            "width": 16, "height": 16, "density": 0.2, "seed": 5},
            "random_agents": {"count": 6, "seed": 5},
            "config": {"on_target": "restart", "max_steps": 0, "step_interval_ms": 50}}),
        )
        .send()
        .unwrap();
    let id = common::created(r);
    let logged = || {
        pg::query(
            &url,
            &format!(
                "SELECT greatest((SELECT max(n) + 1 FROM chs_log WHERE session = '{id}'),
                    (SELECT upto FROM chs_snapshots WHERE session = '{id}'), 0)"
            ),
        )[0]
        .parse::<u64>()
        .unwrap()
    };
    let holder = || {
        pg::query(
            &url,
            &format!("SELECT node FROM chs_leases WHERE session = '{id}'"),
        )
    };
    std::thread::sleep(Duration::from_millis(500));
    assert!(logged() > 0, "its clock steps it on a");
    a.kill9();
    let killed = Instant::now();
    let at_kill = logged();
    // Lease (1.5 s after a's last renewal) plus the grace of one more lease, plus a
    // renewal round of b: about 3.5 s.
    while holder() != ["b"] {
        assert!(
            killed.elapsed() < Duration::from_secs(10),
            "b never adopted the session"
        );
        std::thread::sleep(Duration::from_millis(100));
    }
    let adopted_after = killed.elapsed();
    std::thread::sleep(Duration::from_millis(1000));
    let later = logged();
    assert!(
        later > at_kill + 5,
        "its clock runs on b with no request: {at_kill} entries at the kill, {later} now"
    );
    let state: Value = c
        .get(format!("{}/v1/sessions/{id}", b.base))
        .send()
        .unwrap()
        .json()
        .unwrap();
    let seq = state["session"]["seq"].as_u64().unwrap();
    assert!(
        seq >= later,
        "b serves it from where it stepped: seq {seq}, logged {later}"
    );
    assert_eq!(
        state["session"]["step"], state["session"]["seq"],
        "every step once"
    );
    eprintln!(
        "adopted {:.1} s after the kill; {at_kill} entries then, {later} 1 s after",
        adopted_after.as_secs_f64()
    );
    b.kill9();
}

/// Issue 31's tenant leak: a node asked for a session it does not hold checks the
/// session's owner in the store before it redirects or takes anything over. Another
/// tenant's request is a 404 whether the holder is alive (no 307 that tells it where the
/// session is) or dead (no takeover it could force), and the owner's requests go on as
/// before (307, then the takeover). Fails without the check (a 307, then a takeover).
#[test]
fn another_tenants_session_is_neither_redirected_nor_taken_over() {
    let Some(url) = pg::fresh_database("tenants") else {
        return;
    };
    let at = StoreAt::Postgres(url.clone());
    let start =
        |id: &str, port: u16| fast_node(&at, id, port, &["--token", "tenant-one,tenant-two"]);
    let (pa, pb) = (haproxy::free_port(), haproxy::free_port());
    let a = start("a", pa);
    let b = start("b", pb);
    let c = no_redirects();
    let r = c
        .post(format!("{}/v1/sessions", a.base))
        .bearer_auth("tenant-one")
        .json(&one_robot())
        .send()
        .unwrap();
    let id = common::created(r);
    let ask = |base: &str, token: &str| {
        c.get(format!("{base}/v1/sessions/{id}"))
            .bearer_auth(token)
            .send()
            .unwrap()
            .status()
            .as_u16()
    };
    let holder = || {
        pg::query(
            &url,
            &format!("SELECT node FROM chs_leases WHERE session = '{id}'"),
        )
    };
    assert_eq!(
        ask(&b.base, "tenant-two"),
        404,
        "no redirect for another tenant"
    );
    assert_eq!(
        ask(&b.base, "tenant-one"),
        307,
        "the owner is redirected to a"
    );
    a.kill9();
    std::thread::sleep(Duration::from_millis(2500)); // past a's lease
    assert_eq!(
        ask(&b.base, "tenant-two"),
        404,
        "no takeover for another tenant"
    );
    assert_eq!(holder(), ["a"], "b took nothing over for tenant two");
    assert_eq!(
        ask(&b.base, "tenant-one"),
        200,
        "the owner's request takes it over"
    );
    assert_eq!(holder(), ["b"]);
    b.kill9();
}

/// Issue 31's missing bound: a node at `--max-sessions` takes no session over (nor adopts
/// one): the request is answered 503 naming the limit, and the session's lease stays
/// where it was for another node to take. Fails without the bound (b takes it over and
/// holds two).
#[test]
fn a_full_node_takes_no_session_over() {
    let Some(url) = pg::fresh_database("full") else {
        return;
    };
    let at = StoreAt::Postgres(url.clone());
    let start = |id: &str, port: u16, max: &str| fast_node(&at, id, port, &["--max-sessions", max]);
    let (pa, pb) = (haproxy::free_port(), haproxy::free_port());
    let a = start("a", pa, "4");
    let b = start("b", pb, "1");
    let c = no_redirects();
    let create = |base: &str| {
        let r = c
            .post(format!("{base}/v1/sessions"))
            .json(&one_robot())
            .send()
            .unwrap();
        common::created(r)
    };
    let on_a = create(&a.base);
    let _on_b = create(&b.base);
    a.kill9();
    std::thread::sleep(Duration::from_millis(2000)); // past a's lease, before adoption
    let r = c
        .get(format!("{}/v1/sessions/{on_a}", b.base))
        .send()
        .unwrap();
    assert_eq!(r.status(), 503, "b is full");
    let body = r.text().unwrap();
    assert!(body.contains("--max-sessions"), "{body}");
    let holder = pg::query(
        &url,
        &format!("SELECT node FROM chs_leases WHERE session = '{on_a}'"),
    );
    assert_eq!(holder, ["a"], "b took nothing over");
    b.kill9();
}

/// A node stopped gracefully (SIGTERM) gives its sessions up as it goes: once it has
/// finished its requests it expires its leases in the store, so another node takes a
/// session over on its very next request (no redirect to the stopped node, no wait for
/// the lease), and a restart under the same node id starts at once. (Without it, a planned
/// restart paused its sessions for the rest of the lease.)
#[test]
fn a_node_stopped_gracefully_hands_its_sessions_over_at_once() {
    let Some(url) = pg::fresh_database("retired") else {
        return;
    };
    let at = StoreAt::Postgres(url.clone());
    let (pa, pb) = (haproxy::free_port(), haproxy::free_port());
    let a = fast_node(&at, "a", pa, &["--log-level", "info"]);
    let b = fast_node(&at, "b", pb, &[]);
    let c = no_redirects();
    let r = c
        .post(format!("{}/v1/sessions", a.base))
        .json(&one_robot())
        .send()
        .unwrap();
    let id = common::created(r);
    let step = |base: &str, seq: u64| step_at(&c, &format!("{base}/v1/sessions/{id}/step"), seq);
    assert_eq!(step(&a.base, 1).status(), 200);
    assert_eq!(step(&b.base, 2).status(), 307, "held by a");
    a.signal("TERM");
    let t = Instant::now();
    while c.get(format!("{}/healthz", a.base)).send().is_ok() {
        assert!(t.elapsed() < Duration::from_secs(10), "a did not stop");
        std::thread::sleep(Duration::from_millis(20));
    }
    let r = step(&b.base, 2);
    assert_eq!(
        r.status(),
        200,
        "b takes the session over at once: {}",
        r.text().unwrap_or_default()
    );
    let logs = a.logs();
    assert!(logs.contains("this node's leases expired"), "{logs}");
    let a = fast_node(&at, "a", pa, &[]);
    assert_eq!(step(&a.base, 3).status(), 307, "b holds it now");
    assert_eq!(step(&b.base, 3).status(), 200);
}

//! Pauses in the cluster, for real: a PostgreSQL server (`CHS_TEST_POSTGRES`, from `bash
//! scripts/pg.sh`), three `chs serve` nodes with short leases (1.5 s, renewed every 0.5 s)
//! and HAProxy in front of them (`docker/haproxy.cfg`). Ten times, the node holding the
//! most sessions is paused with SIGSTOP (not killed) past its lease and resumed with
//! SIGCONT, while controllers step every session without pause, each step sent at once
//! through the proxy and straight to one of the nodes (a 307 is followed), and a WebSocket
//! watches one of the paused node's sessions on that node itself.
//!
//! Exists because a paused node is the case fencing is for: it wakes up with sessions in
//! memory that other nodes took meanwhile, possibly in the middle of a step. Checked: no
//! seq is accepted twice (the two copies of a step get the same answer, and each session's
//! step count is its seq), none is lost (every acknowledged step is in the store with the
//! answer acknowledged), and the woken node serves nothing stale: asked directly, it
//! answers 503, a redirect, or a state at least as new as the last acknowledged step, and
//! its WebSocket is closed with 1012 (connect again) having sent no step result that was
//! not acknowledged. `bash scripts/cluster-test.sh` runs it.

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

const SESSIONS: usize = 8;
const ROUNDS: usize = 10;
/// How long a node stays paused: past its 1.5 s lease.
const PAUSE: Duration = Duration::from_millis(2500);
/// After a resume, how long the woken node is asked directly for stale answers.
const WATCH_AFTER: Duration = Duration::from_millis(1500);
/// Between rounds, for the sessions to settle on their new nodes.
const SETTLE: Duration = Duration::from_millis(2000);

/// The answers one session's controller got: by seq, the acknowledged response and when.
type Acks = BTreeMap<u64, (Instant, Value)>;

fn client(redirects: bool) -> reqwest::blocking::Client {
    let policy = match redirects {
        true => reqwest::redirect::Policy::limited(4),
        false => reqwest::redirect::Policy::none(),
    };
    reqwest::blocking::Client::builder()
        .timeout(Duration::from_secs(3))
        .redirect(policy)
        .build()
        .unwrap()
}

/// One copy of a step: its answer when 200, after checking that anything else is a
/// status a client retries on.
fn send_step(c: &reqwest::blocking::Client, base: &str, id: &str, seq: u64) -> Option<Value> {
    let r = c
        .post(format!("{base}/v1/sessions/{id}/step"))
        .json(&json!({"seq": seq}))
        .send()
        .ok()?;
    let st = r.status().as_u16();
    if st == 200 {
        let v: Value = r.json().unwrap();
        assert_eq!(v["seq"], seq, "{id}: the answer is for the step sent");
        return Some(v);
    }
    assert!(
        matches!(st, 502..=504 | 307),
        "{id} seq {seq} at {base}: unexpected {st}: {}",
        r.text().unwrap_or_default()
    );
    None
}

/// Steps session `id` until `stop`: each seq is sent at once through the proxy and to one
/// of the nodes (in turn), again until at least one copy is answered 200. Every 200 for a
/// seq must be the same answer: a step is accepted once.
fn drive(
    proxy: String,
    nodes: Vec<String>,
    id: String,
    stop: Arc<AtomicBool>,
    acks: Arc<Mutex<Acks>>,
) {
    let c = client(true);
    let mut seq = 1;
    let mut turn = 0;
    while !stop.load(Ordering::Acquire) {
        turn += 1;
        let direct = nodes[turn % nodes.len()].clone();
        let answers: Vec<Value> = std::thread::scope(|s| {
            let copies: Vec<_> = [&proxy, &direct]
                .into_iter()
                .map(|base| s.spawn(|| send_step(&c, base, &id, seq)))
                .collect();
            copies
                .into_iter()
                .filter_map(|t| t.join().unwrap())
                .collect()
        });
        let Some(first) = answers.first() else {
            std::thread::sleep(Duration::from_millis(20));
            continue;
        };
        for other in &answers[1..] {
            assert_eq!(
                first, other,
                "{id}: seq {seq} was answered twice, differently"
            );
        }
        let mut a = acks.lock().unwrap();
        if let Some((_, earlier)) = a.get(&seq) {
            assert_eq!(earlier, first, "{id}: seq {seq} was accepted twice");
        }
        a.insert(seq, (Instant::now(), first.clone()));
        seq += 1;
        drop(a);
        std::thread::sleep(Duration::from_millis(40));
    }
}

/// What the WebSocket on the paused node saw.
#[derive(Default)]
struct Watched {
    /// Step results by seq.
    results: BTreeMap<u64, Value>,
    /// The close frame's code, when the server closed the socket.
    closed_with: Option<u16>,
    ended: bool,
}

/// Watches session `id` on the node at `addr` (not through the proxy), once: subscribes
/// and records step results until the socket ends or `stop`.
async fn watch(addr: String, id: String, stop: Arc<AtomicBool>, seen: Arc<Mutex<Watched>>) {
    let url = format!("ws://{addr}/v1/sessions/{id}/ws");
    let (mut ws, _) = tokio_tungstenite::connect_async(url)
        .await
        .expect("a socket");
    let sub = json!({"type": "subscribe"}).to_string();
    ws.send(Message::Text(sub.into())).await.unwrap();
    while !stop.load(Ordering::Acquire) {
        let m = match tokio::time::timeout(Duration::from_millis(200), ws.next()).await {
            Err(_) => continue,
            Ok(Some(Ok(m))) => m,
            Ok(_) => break,
        };
        let mut s = seen.lock().unwrap();
        match m {
            Message::Text(t) => {
                let v: Value = serde_json::from_str(&t).unwrap();
                if v["type"] == "step_result" {
                    let seq = v["result"]["seq"].as_u64().unwrap();
                    s.results.insert(seq, v["result"].clone());
                }
            }
            Message::Close(frame) => {
                s.closed_with = frame.map(|f| u16::from(f.code));
                break;
            }
            _ => {}
        }
    }
    seen.lock().unwrap().ended = true;
}

fn start_node(at: &StoreAt, id: &str, port: u16) -> Proc {
    let advertise = format!("http://127.0.0.1:{port}");
    let args = [
        "--node-id",
        id,
        "--advertise",
        &advertise,
        "--lease-ttl-ms",
        "1500",
        "--renew-ms",
        "500",
    ];
    start_port(at, port, &args).unwrap()
}

/// Asks the woken node `base` directly, again and again for [`WATCH_AFTER`], for each of
/// `sessions`: it may answer 503 (not serving yet) or redirect, or answer a state at least
/// as new as the last step acknowledged before the question; never an older one.
fn nothing_stale(
    base: &str,
    sessions: &[String],
    ids: &[String],
    acks: &[Arc<Mutex<Acks>>],
) -> usize {
    let c = client(false);
    let t = Instant::now();
    let mut asked = 0;
    while t.elapsed() < WATCH_AFTER {
        for id in sessions {
            let k = ids.iter().position(|i| i == id).unwrap();
            let known = acks[k].lock().unwrap().keys().last().copied().unwrap_or(0);
            let Ok(r) = c.get(format!("{base}/v1/sessions/{id}")).send() else {
                continue;
            };
            asked += 1;
            match r.status().as_u16() {
                503 | 307 => {}
                200 => {
                    let v: Value = r.json().unwrap();
                    let seq = v["session"]["seq"].as_u64().unwrap();
                    assert!(
                        seq >= known,
                        "{id}: the woken node answered seq {seq}, and {known} was acknowledged"
                    );
                }
                st => panic!("{id}: the woken node answered {st}"),
            }
        }
        std::thread::sleep(Duration::from_millis(50));
    }
    asked
}

/// About 80 lines because it is one scenario (ten rounds of pause, watch and resume, then
/// the store read back), whose parts share the nodes, the controllers and their answers.
#[test]
fn pausing_the_busiest_node_ten_times_loses_no_step_and_serves_nothing_stale() {
    let Some(url) = pg::fresh_database("pauses") else {
        return;
    };
    // With a database (scripts/cluster-test.sh), the proxy is required too.
    let bin = haproxy::binary()
        .expect("no haproxy: install Debian's haproxy package (scripts/cluster-test.sh does)");
    let at = StoreAt::Postgres(url.clone());
    let names = ["p1", "p2", "p3"];
    let ports: Vec<u16> = names.iter().map(|_| haproxy::free_port()).collect();
    let procs: Vec<Proc> = names
        .iter()
        .zip(&ports)
        .map(|(n, &p)| start_node(&at, n, p))
        .collect();
    let bases: Vec<String> = procs.iter().map(|p| p.base.clone()).collect();
    let addrs: [String; 3] = std::array::from_fn(|i| format!("127.0.0.1:{}", ports[i]));
    let proxy = haproxy::start(&bin, haproxy::free_port(), &addrs);
    let c = client(true);
    let ids: Vec<String> = (0..SESSIONS)
        .map(|i| {
            let r = c
                .post(format!("{}/v1/sessions", bases[i % 3]))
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
    let stop = Arc::new(AtomicBool::new(false));
    let acks: Vec<Arc<Mutex<Acks>>> = (0..SESSIONS).map(|_| Arc::default()).collect();
    let drivers: Vec<_> = ids
        .iter()
        .zip(&acks)
        .map(|(id, a)| {
            let (p, n, id, s, a) = (
                proxy.base.clone(),
                bases.clone(),
                id.clone(),
                stop.clone(),
                a.clone(),
            );
            std::thread::spawn(move || drive(p, n, id, s, a))
        })
        .collect();
    std::thread::sleep(SETTLE);

    let (mut asked, mut closes) = (0, 0);
    for round in 0..ROUNDS {
        let victim = pg::query(
            &url,
            "SELECT l.node FROM chs_leases l JOIN chs_nodes n USING (node) WHERE n.expires_at > now()
             GROUP BY l.node ORDER BY count(*) DESC, l.node LIMIT 1",
        )
        .remove(0);
        let v = names.iter().position(|n| *n == victim).unwrap();
        let held = pg::query(
            &url,
            &format!("SELECT session FROM chs_leases WHERE node = '{victim}'"),
        );
        // A WebSocket on the victim itself, on one of its sessions.
        let seen = Arc::new(Mutex::new(Watched::default()));
        let wstop = Arc::new(AtomicBool::new(false));
        let watcher = {
            let (addr, id, s, w) = (
                addrs[v].clone(),
                held[0].clone(),
                wstop.clone(),
                seen.clone(),
            );
            std::thread::spawn(move || {
                tokio::runtime::Builder::new_current_thread()
                    .enable_all()
                    .build()
                    .unwrap()
                    .block_on(watch(addr, id, s, w))
            })
        };
        std::thread::sleep(Duration::from_millis(300));
        procs[v].signal("STOP");
        std::thread::sleep(PAUSE);
        procs[v].signal("CONT");
        asked += nothing_stale(&bases[v], &held, &ids, &acks);
        std::thread::sleep(SETTLE.saturating_sub(WATCH_AFTER));
        wstop.store(true, Ordering::Release);
        watcher.join().expect("the watcher failed");
        let w = seen.lock().unwrap();
        let k = ids.iter().position(|i| *i == held[0]).unwrap();
        let a = acks[k].lock().unwrap();
        for (seq, r) in &w.results {
            let acked = a.get(seq).map(|x| &x.1);
            assert!(acked.is_none() || acked == Some(r), "round {round}: the paused node's socket sent seq {seq} unlike its acknowledged answer");
        }
        assert!(
            w.ended,
            "round {round}: the paused node's socket stayed open"
        );
        assert_eq!(
            w.closed_with,
            Some(1012),
            "round {round}: closed, telling the client to connect again"
        );
        closes += 1;
        eprintln!(
            "round {round}: paused {victim} ({} sessions), {} step results on its socket",
            held.len(),
            w.results.len()
        );
    }
    stop.store(true, Ordering::Release);
    for d in drivers {
        d.join().expect("a controller failed (its message above)");
    }

    // None lost, none twice: the store has every acknowledged step with its answer.
    let mut total = 0;
    for (id, a) in ids.iter().zip(&acks) {
        let a = a.lock().unwrap();
        let last = a.keys().last().copied().unwrap_or(0);
        total += a.len();
        assert_eq!(
            a.len() as u64,
            last,
            "{id}: every seq up to the last acknowledged"
        );
        pg::check_stored_answers(&c, &proxy.base, &url, id, last, |seq| a[&seq].1.clone());
    }
    println!(
        "pauses: {ROUNDS} rounds, {total} steps acknowledged, the woken node asked {asked} times \
         (nothing stale), {closes} sockets closed with 1012"
    );
    drop(proxy);
}

//! The crash test of the durability promise, on the real `chs serve` process: the server is
//! killed with SIGKILL at random moments while 8 controllers step 7 external sessions (two
//! of them race on the same seq of one session) and a WebSocket subscriber watches each
//! session. After every restart on the same data directory:
//!
//! - every step a controller saw acknowledged is in the store (the stored seq is at least
//!   the last acknowledged one), and re-sending it returns the same answer;
//! - no step is applied twice (the session's step count equals its seq);
//! - nothing a subscriber received is missing: the stored seq and map version are at
//!   least what it was sent, and the step results held for reconnecting subscribers give
//!   the same results it received;
//! - the two racing controllers always got the same answer for the same seq.
//!
//! `CHS_CRASH_KILLS` sets the number of kills (20 by default). The test runs on the
//! embedded store and, as `postgres_...`, on a PostgreSQL database when `CHS_TEST_POSTGRES`
//! names a server (`bash scripts/pg.sh cargo test --test crash postgres`; skipped, saying
//! so, without one).
//!
//! `power_loss_...` is the same with the data directory on `lossyfs` (a FUSE filesystem that
//! holds every write until it is fsynced): after each kill the power goes too, everything
//! not synced is dropped (writes, and names whose directory was not synced), the
//! filesystem is mounted again and the server restarted on it. It needs FUSE, so it runs
//! where `CHS_TEST_FUSE=1` (`bash scripts/powerloss-test.sh`; skipped, saying so, without).

mod common;

use chs::maps::Instance;
use chs::sim::{Env, FleetObs};
use common::process::{start_on, StoreAt};
use common::{apply, pg, reports};
use futures_util::{SinkExt, StreamExt};
use serde_json::{json, Value};
use std::collections::BTreeMap;
use std::sync::{Arc, Mutex};
use std::time::Duration;
use tokio_tungstenite::tungstenite::Message;

const SESSIONS: usize = 7;
const ROBOTS: usize = 6;

/// What one session's controller knows: its floor, and what it was told.
struct Controller {
    id: String,
    ids: Vec<String>,
    env: Env,
    obs: FleetObs,
    /// The last acknowledged step: `(request, response)`.
    acked: Option<(Value, Value)>,
    /// A step sent and not answered (the kill came first).
    inflight: Option<Value>,
    /// Every acknowledged response, by seq.
    answers: BTreeMap<u64, Value>,
}

impl Controller {
    fn seq(&self) -> u64 {
        self.acked
            .as_ref()
            .map_or(0, |(b, _)| b["seq"].as_u64().unwrap())
    }

    /// The next request: the unanswered one again, or a new one.
    fn next(&mut self) -> Value {
        if let Some(b) = &self.inflight {
            return b.clone();
        }
        let body =
            json!({"seq": self.seq() + 1, "agents": reports(&self.env, &self.ids, &mut self.obs)});
        self.inflight = Some(body.clone());
        body
    }

    fn ack(&mut self, body: Value, resp: Value) {
        let seq = body["seq"].as_u64().unwrap();
        assert_eq!(resp["seq"], seq, "{resp}");
        if let Some(prev) = self.answers.get(&seq) {
            assert_eq!(
                prev, &resp,
                "seq {seq} of {} answered twice, differently",
                self.id
            );
            return;
        }
        apply(&mut self.env, &resp, &self.ids);
        self.answers.insert(seq, resp.clone());
        self.acked = Some((body, resp));
        self.inflight = None;
    }
}

/// What one session's subscriber was sent.
#[derive(Default)]
struct Seen {
    results: BTreeMap<u64, Value>,
    map_version: u64,
}

fn http() -> reqwest::Client {
    reqwest::Client::builder()
        .timeout(Duration::from_secs(30))
        .build()
        .unwrap()
}

/// Steps until the server dies. `racing`: every step is sent twice at once, on two
/// connections, and both answers must be the same.
async fn drive(base: String, c: Arc<Mutex<Controller>>, racing: bool) {
    let (a, b) = (http(), http());
    loop {
        let (id, body) = {
            let mut c = c.lock().unwrap();
            (c.id.clone(), c.next())
        };
        let url = format!("{base}/v1/sessions/{id}/step");
        let send = |client: &reqwest::Client| {
            let r = client.post(&url).json(&body).send();
            async move {
                let r = r.await.ok()?;
                let status = r.status().as_u16();
                let v: Value = r.json().await.ok()?;
                Some((status, v))
            }
        };
        let answers = if racing {
            let (x, y) = tokio::join!(send(&a), send(&b));
            vec![x, y]
        } else {
            vec![send(&a).await]
        };
        let mut dead = false;
        for got in answers {
            match got {
                Some((200, v)) => c.lock().unwrap().ack(body.clone(), v),
                Some((status, v)) => panic!("step {body} of {id}: {status} {v}"),
                None => dead = true,
            }
        }
        if dead {
            return;
        }
    }
}

/// Records what the session's WebSocket sends until the server dies.
async fn watch(addr: String, id: String, seen: Arc<Mutex<Seen>>) {
    let Ok((mut ws, _)) =
        tokio_tungstenite::connect_async(format!("ws://{addr}/v1/sessions/{id}/ws")).await
    else {
        return;
    };
    let since = seen.lock().unwrap().results.keys().last().copied();
    let sub = json!({"type": "subscribe", "since_seq": since}).to_string();
    if ws.send(Message::Text(sub.into())).await.is_err() {
        return;
    }
    while let Some(Ok(m)) = ws.next().await {
        let Message::Text(t) = m else { continue };
        let v: Value = serde_json::from_str(&t).unwrap();
        let mut s = seen.lock().unwrap();
        match v["type"].as_str().unwrap_or("") {
            "step_result" => {
                let seq = v["result"]["seq"].as_u64().unwrap();
                if let Some(prev) = s.results.get(&seq) {
                    assert_eq!(
                        prev, &v["result"],
                        "seq {seq} of {id} sent twice, differently"
                    );
                }
                s.map_version = s
                    .map_version
                    .max(v["result"]["map_version"].as_u64().unwrap());
                s.results.insert(seq, v["result"].clone());
            }
            "map_delta" => {
                s.map_version = s.map_version.max(v["version"].as_u64().unwrap_or(0));
            }
            _ => {}
        }
    }
}

/// The held step results after `since` (what a reconnecting subscriber is replayed).
async fn held_since(addr: &str, id: &str, since: u64) -> Vec<Value> {
    let (mut ws, _) = tokio_tungstenite::connect_async(format!("ws://{addr}/v1/sessions/{id}/ws"))
        .await
        .unwrap();
    let sub = json!({"type": "subscribe", "since_seq": since}).to_string();
    ws.send(Message::Text(sub.into())).await.unwrap();
    // Then a ping: its pong marks the end of the backlog.
    let ping = json!({"type": "ping", "nonce": 77}).to_string();
    ws.send(Message::Text(ping.into())).await.unwrap();
    let mut out = Vec::new();
    loop {
        let m = tokio::time::timeout(Duration::from_secs(20), ws.next())
            .await
            .expect("the backlog in time")
            .expect("socket open")
            .unwrap();
        let Message::Text(t) = m else { continue };
        let v: Value = serde_json::from_str(&t).unwrap();
        match v["type"].as_str().unwrap_or("") {
            "pong" => return out,
            "step_result" => out.push(v["result"].clone()),
            _ => {}
        }
    }
}

fn tempdir() -> std::path::PathBuf {
    // Under the target directory, on the disk the build uses (fsync is real there).
    let d = std::path::Path::new(env!("CARGO_TARGET_TMPDIR")).join(format!(
        "crash-{}-{}",
        std::process::id(),
        std::time::SystemTime::now()
            .duration_since(std::time::UNIX_EPOCH)
            .unwrap()
            .subsec_nanos()
    ));
    std::fs::create_dir_all(&d).unwrap();
    d
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn kill_nine_twenty_times_loses_no_acknowledged_step_and_no_event() {
    let dir = tempdir();
    kill_nine(&StoreAt::Dir(dir.clone()), &mut |_| {}).await;
    let _ = std::fs::remove_dir_all(&dir);
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn postgres_kill_nine_twenty_times_loses_no_acknowledged_step_and_no_event() {
    if let Some(url) = pg::fresh_database("crash") {
        kill_nine(&StoreAt::Postgres(url), &mut |_| {}).await;
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn power_loss_twenty_times_loses_no_acknowledged_step_and_no_event() {
    if std::env::var("CHS_TEST_FUSE").as_deref() != Ok("1") {
        eprintln!("SKIP: set CHS_TEST_FUSE=1 to mount FUSE (bash scripts/powerloss-test.sh)");
        return;
    }
    let root = tempdir();
    let (disk, mnt) = (root.join("disk"), root.join("mnt"));
    std::fs::create_dir_all(&disk).unwrap();
    std::fs::create_dir_all(&mnt).unwrap();
    let mut fs = Some(lossyfs::Mounted::mount(&disk, &mnt).unwrap_or_else(|e| panic!("{e}")));
    let (mut bytes, mut rounds_with_loss) = (0, 0);
    // The server makes its data directory (and must sync the one above it).
    kill_nine(&StoreAt::Dir(mnt.join("data")), &mut |round| {
        let f = fs.take().unwrap();
        let lost = f.power_loss();
        f.unmount().unwrap();
        if lost != lossyfs::Lost::default() {
            eprintln!("round {round}: the power loss dropped {lost:?}");
            rounds_with_loss += 1;
        }
        bytes += lost.bytes;
        fs = Some(lossyfs::Mounted::mount(&disk, &mnt).unwrap_or_else(|e| panic!("{e}")));
    })
    .await;
    eprintln!("{rounds_with_loss} power losses dropped unsynced writes, {bytes} bytes in all");
    drop(fs);
    let _ = std::fs::remove_dir_all(&root);
}

/// Kills the server again and again; `power_loss(round)` runs after each kill, before the
/// restart.
async fn kill_nine(at: &StoreAt, power_loss: &mut dyn FnMut(usize)) {
    let kills: usize = std::env::var("CHS_CRASH_KILLS")
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(20);
    let mut p = start_on(at, &[]).unwrap();
    let c = http();
    let mut controllers = Vec::new();
    for k in 0..SESSIONS {
        let inst = Instance::random(12, 0.15, ROBOTS, 40 + k as u64).unwrap();
        let ids: Vec<String> = (0..ROBOTS).map(|i| format!("r{i}")).collect();
        let agents: Vec<Value> = (0..ROBOTS)
            .map(|i| {
                json!({"id": ids[i], "start": {"row": inst.starts[i].row, "col": inst.starts[i].col},
                       "goal": {"row": inst.goals[i].row, "col": inst.goals[i].col}})
            })
            .collect();
        let r = c
            .post(format!("{}/v1/sessions", p.base))
            .json(
                &json!({"map": {"kind": "rows", "rows": vec![".".repeat(12); 12]},
                          "agents": agents, "config": {"on_target": "nothing"}}),
            )
            .send()
            .await
            .unwrap();
        assert_eq!(r.status(), 201);
        let v: Value = r.json().await.unwrap();
        let env = common::floor(&inst);
        controllers.push(Arc::new(Mutex::new(Controller {
            id: v["session"]["id"].as_str().unwrap().to_string(),
            ids,
            env,
            obs: FleetObs::default(),
            acked: None,
            inflight: None,
            answers: BTreeMap::new(),
        })));
    }
    let seen: Vec<Arc<Mutex<Seen>>> = (0..SESSIONS).map(|_| Arc::default()).collect();
    let mut rng = 0x9e37_79b9_7f4a_7c15u64;
    let mut total_acked = 0;
    // Kills that landed after a step was stored and before it was answered.
    let mut stored_unanswered = 0;
    for round in 0..kills {
        let addr = p.base.trim_start_matches("http://").to_string();
        let mut tasks = Vec::new();
        for (k, ctl) in controllers.iter().enumerate() {
            let id = ctl.lock().unwrap().id.clone();
            tasks.push(tokio::spawn(watch(addr.clone(), id, seen[k].clone())));
            // Session 0 has the two racing controllers: 8 controllers in all.
            tasks.push(tokio::spawn(drive(p.base.clone(), ctl.clone(), k == 0)));
        }
        rng ^= rng << 13;
        rng ^= rng >> 7;
        rng ^= rng << 17;
        tokio::time::sleep(Duration::from_millis(150 + rng % 500)).await;
        p.kill9();
        for t in tasks {
            t.await.expect("a client task failed");
        }
        power_loss(round);
        p = start_on(at, &[]).unwrap();
        let addr = p.base.trim_start_matches("http://").to_string();
        for (k, ctl) in controllers.iter().enumerate() {
            let (id, acked_seq) = {
                let c = ctl.lock().unwrap();
                (c.id.clone(), c.seq())
            };
            let r = c
                .get(format!("{}/v1/sessions/{id}", p.base))
                .send()
                .await
                .unwrap();
            let status = r.status();
            let state: Value = r.json().await.unwrap();
            assert_eq!(
                status, 200,
                "round {round}, session {k}: seq {acked_seq} was acknowledged and the \
                 session is answered {status} {state}"
            );
            let stored = state["session"]["seq"].as_u64().unwrap();
            assert!(
                stored >= acked_seq,
                "round {round}, session {k}: seq {acked_seq} was acknowledged, the store has {stored}"
            );
            assert!(
                stored <= acked_seq + 1,
                "round {round}, session {k}: the store has seq {stored}, past the one in flight"
            );
            assert_eq!(state["session"]["step"], stored, "one step per seq");
            let (seen_seq, seen_version) = {
                let s = seen[k].lock().unwrap();
                (s.results.keys().last().copied().unwrap_or(0), s.map_version)
            };
            assert!(
                stored >= seen_seq,
                "round {round}, session {k}: a subscriber was sent seq {seen_seq}, the store has {stored}"
            );
            assert!(
                state["session"]["map_version"].as_u64().unwrap() >= seen_version,
                "round {round}, session {k}: a subscriber was sent map version {seen_version}"
            );
            // The held results replay what the subscriber was sent.
            let since = seen_seq.saturating_sub(40);
            for r in held_since(&addr, &id, since).await {
                let seq = r["seq"].as_u64().unwrap();
                if let Some(got) = seen[k].lock().unwrap().results.get(&seq) {
                    assert_eq!(got, &r, "round {round}, session {k}: seq {seq} changed");
                }
                if let Some(got) = ctl.lock().unwrap().answers.get(&seq) {
                    assert_eq!(got, &r, "round {round}, session {k}: seq {seq} changed");
                }
            }
            // The last acknowledged step again gives the same answer; the one in flight is
            // answered once, whether or not it was stored before the kill.
            let resend = |body: Value| {
                let (c, url) = (c.clone(), format!("{}/v1/sessions/{id}/step", p.base));
                async move {
                    let r = c.post(url).json(&body).send().await.unwrap();
                    assert_eq!(r.status(), 200);
                    r.json::<Value>().await.unwrap()
                }
            };
            let acked = ctl.lock().unwrap().acked.clone();
            if stored == acked_seq {
                if let Some((body, resp)) = acked {
                    assert_eq!(resend(body).await, resp, "round {round}, session {k}");
                }
            } else {
                stored_unanswered += 1;
                let body = ctl
                    .lock()
                    .unwrap()
                    .inflight
                    .clone()
                    .expect("a step in flight");
                let r = resend(body.clone()).await;
                ctl.lock().unwrap().ack(body, r);
            }
        }
        total_acked = controllers
            .iter()
            .map(|c| c.lock().unwrap().seq())
            .sum::<u64>();
        eprintln!("round {round}: {total_acked} steps acknowledged in all");
    }
    let watched: usize = seen.iter().map(|s| s.lock().unwrap().results.len()).sum();
    eprintln!(
        "{kills} kills: {total_acked} steps acknowledged, {watched} step results watched, \
         {stored_unanswered} steps stored and not answered before a kill"
    );
    assert!(
        total_acked > 20 * kills as u64 && watched as u64 > 10 * kills as u64,
        "the clients made too little progress to test anything ({total_acked} steps, \
         {watched} watched)"
    );
    p.kill9();
}

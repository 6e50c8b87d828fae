//! Service benchmark on loopback (what `docs/performance.md` reports):
//!
//! 1. HTTP step round trip of one external session with 128 robots (reports with
//!    positions and windows, the engine's simulator standing in for the floor): p50 / p99,
//!    and the six slowest steps with their seq (where the tail comes from).
//! 2. The same session driven over one WebSocket: steps per second.
//! 3. `--sessions` simulated sessions of `--agents` agents, each stepped by its own client
//!    as fast as it answers (closed loop), or with `--rate HZ` every 1/HZ s on a fixed
//!    schedule (open loop: latency counts from the scheduled time, so a late answer also
//!    delays the next ones' clocks): p50 / p99 step latency, steps per second, CPU use.
//!
//! 4. `--warehouse N` robots in one external session on a generated LoRR-style 140 x 500
//!    warehouse (`config.step_budget_ms` = `--budget MS`, default 500), stepped `--steps`
//!    times over HTTP with positions and windows: round trip p50 / p99 / max, the request's
//!    size, the budget's fallbacks and the process's peak memory. Run it with `--parts 4`.
//!
//! 5. Part 1's session stepped in this process, without HTTP: the mean time per step of
//!    decoding the request, the session's step (report checks, fusing, planning, the
//!    answer) and encoding the answer, so that part 1's round trip can be split into the
//!    server's work and the transport. Run it with `--parts 5`.
//!
//! `--budget MS` also gives the sessions of parts 1 and 2 that step budget (default: none).
//!
//! `--pool N` sets the inference sessions of the model (0: one per core), `--workers N` the
//! session operations the server runs at once (0: its default), `--durable 1` commits every
//! step to a redb store under `target/tmp` (default: memory only); `--parts 3` runs
//! part 3 only (digits name the parts to run).
//!
//! ```sh
//! cargo run --release --example loadtest -- --steps 300 --sessions 100 --agents 64 --seconds 20
//! cargo run --release --example loadtest -- --parts 3 --sessions 100 --agents 64 --seconds 60 --rate 5
//! ```
//! The server runs in this process on its own runtime; clients on another.

use chs::learned::onnx::{LoadOptions, PolicyModel};
use chs::maps::Instance;
use chs::sim::{Env, FleetObs, SimConfig};
use chs_api::limits::Limits;
use futures_util::{SinkExt, StreamExt};
use serde_json::{json, Value};
use std::sync::Arc;
use std::time::{Duration, Instant};
use tokio_tungstenite::tungstenite::Message;

struct Args {
    steps: usize,
    sessions: usize,
    agents: usize,
    seconds: u64,
    fleet: usize,
    pool: usize,
    workers: usize,
    durable: usize,
    rate: usize,
    parts: String,
    warehouse: usize,
    budget: usize,
}

fn args() -> Args {
    let mut a = Args {
        steps: 300,
        sessions: 100,
        agents: 64,
        seconds: 20,
        fleet: 128,
        pool: 0,
        workers: 0,
        durable: 0,
        rate: 0,
        parts: "123".into(),
        warehouse: 10_000,
        budget: 0,
    };
    let v: Vec<String> = std::env::args().skip(1).collect();
    for w in v.chunks(2) {
        let n: usize = w
            .get(1)
            .and_then(|x| x.parse().ok())
            .expect("a number after each flag");
        match w[0].as_str() {
            "--steps" => a.steps = n,
            "--sessions" => a.sessions = n,
            "--agents" => a.agents = n,
            "--seconds" => a.seconds = n as u64,
            "--fleet" => a.fleet = n,
            "--pool" => a.pool = n,
            "--workers" => a.workers = n,
            "--durable" => a.durable = n,
            "--rate" => a.rate = n,
            "--parts" => a.parts = n.to_string(),
            "--warehouse" => a.warehouse = n,
            "--budget" => a.budget = n,
            f => panic!("unknown flag {f}"),
        }
    }
    a
}

fn pct(v: &mut [f64], p: f64) -> f64 {
    v.sort_by(|a, b| a.total_cmp(b));
    if v.is_empty() {
        return 0.0;
    }
    v[((v.len() as f64 - 1.0) * p).round() as usize]
}

fn cpu_seconds() -> f64 {
    let stat = std::fs::read_to_string("/proc/self/stat").unwrap_or_default();
    let after = stat.rsplit(')').next().unwrap_or("");
    let f: Vec<&str> = after.split_whitespace().collect();
    let tick = 100.0;
    let ut: f64 = f.get(11).and_then(|x| x.parse().ok()).unwrap_or(0.0);
    let st: f64 = f.get(12).and_then(|x| x.parse().ok()).unwrap_or(0.0);
    (ut + st) / tick
}

fn reports(env: &Env, ids: &[String], obs: &mut FleetObs) -> Vec<Value> {
    chs::session::reports_of(env, ids, obs)
        .into_iter()
        .map(|r| serde_json::to_value(r).unwrap())
        .collect()
}

/// The controller's side of a step: the answer decoded into its type, as a client would,
/// and once (decoding it into a `Value` first cost the round trip 0.24 ms of 1.6 for 128
/// robots); `chs::session::apply_response` then carries it out on the floor.
fn decode(body: &[u8]) -> chs_api::StepResponse {
    serde_json::from_slice(body).expect("a step answer")
}

/// A 64 x 64 floor at 20 % obstacles with `n` robots, lifelong goals; `budget_ms` > 0
/// sets `config.step_budget_ms`.
fn external_session(n: usize, budget_ms: usize) -> (Instance, Value, Vec<String>) {
    let inst = Instance::random(64, 0.2, n, 11).unwrap();
    let ids: Vec<String> = (0..n).map(|i| format!("r{i}")).collect();
    let agents: Vec<Value> = (0..n)
        .map(|i| {
            json!({"id": ids[i], "start": {"row": inst.starts[i].row, "col": inst.starts[i].col},
            "goal": {"row": inst.goals[i].row, "col": inst.goals[i].col}})
        })
        .collect();
    let rows = vec![".".repeat(64); 64];
    let mut body = json!({"map": {"kind": "rows", "rows": rows}, "agents": agents,
        "config": {"on_target": "nothing"}});
    if budget_ms > 0 {
        body["config"]["step_budget_ms"] = json!(budget_ms);
    }
    (inst, body, ids)
}

/// Part 5: part 1's session and requests, stepped in this process (no HTTP).
fn in_process(a: &Args, model: Arc<PolicyModel>, limits: &Limits) {
    let (inst, body, ids) = external_session(a.fleet, a.budget);
    let req: chs_api::CreateSession = serde_json::from_value(body).unwrap();
    let mut s = chs::session::Session::create(req, model, limits, None).unwrap();
    let sim = SimConfig {
        on_target: chs::sim::OnTarget::Nothing,
        max_steps: u32::MAX,
        ..SimConfig::default()
    };
    let mut env = Env::new(&inst, sim).unwrap();
    let mut obs = FleetObs::default();
    let (mut decode, mut step, mut encode) = (0.0, 0.0, 0.0);
    let mut steps = Vec::new();
    for seq in 1..=a.steps as u64 {
        let text = json!({"seq": seq, "agents": reports(&env, &ids, &mut obs)}).to_string();
        let t0 = Instant::now();
        let r: chs_api::StepRequest = serde_json::from_str(&text).unwrap();
        let t1 = Instant::now();
        let resp = s.step(r).unwrap();
        let t2 = Instant::now();
        let out = serde_json::to_vec(&*resp).unwrap();
        let t3 = Instant::now();
        let ms = |a: Instant, b: Instant| (b - a).as_secs_f64() * 1e3;
        (decode, step, encode) = (decode + ms(t0, t1), step + ms(t1, t2), encode + ms(t2, t3));
        steps.push((seq, ms(t1, t2)));
        assert!(!out.is_empty());
        chs::session::apply_response(&mut env, &resp, &ids);
    }
    let n = a.steps as f64;
    steps.sort_by(|x, y| y.1.total_cmp(&x.1));
    let slowest: Vec<String> = steps
        .iter()
        .take(6)
        .map(|(seq, ms)| format!("seq {seq} {ms:.1} ms"))
        .collect();
    println!("in process, slowest session steps: {}", slowest.join(", "));
    println!(
        "in process, no HTTP, {} robots, {} steps: per step decode {:.3} ms, session step {:.3} ms, encode {:.3} ms",
        a.fleet, a.steps, decode / n, step / n, encode / n
    );
}

fn main() {
    let a = args();
    let model = Arc::new(
        PolicyModel::load(std::path::Path::new(chs::learned::onnx::SHIPPED_MODEL), &{
            let mut o = LoadOptions::default();
            if a.pool > 0 {
                o.sessions = a.pool;
            }
            o
        })
        .expect("the shipped model loads (run scripts/setup.sh)"),
    );
    let pool = model.sessions();
    let server_rt = tokio::runtime::Builder::new_multi_thread()
        .enable_all()
        .build()
        .unwrap();
    let limits = Limits {
        max_sessions: (a.sessions as u64 + 16).max(256),
        ..Limits::default()
    };
    if a.parts.contains('5') {
        in_process(&a, model.clone(), &limits);
    }
    // `--durable 1`: every step committed (fsync) to a redb store under target/tmp.
    let dir = std::path::PathBuf::from(format!("target/tmp/loadtest-{}", std::process::id()));
    let registry = if a.durable > 0 {
        let _ = std::fs::remove_dir_all(&dir);
        let rt = tokio::runtime::Runtime::new().unwrap();
        let _guard = rt.enter();
        chs::session::registry::Registry::open(model, limits, Some(&dir), false)
            .expect("the store opens")
            .0
    } else {
        chs::session::registry::Registry::new(model, limits)
    };
    let workers = if a.workers > 0 {
        a.workers
    } else {
        chs::http::default_workers()
    };
    let state = chs::http::AppState::new(
        registry,
        Vec::new(),
        chs::learned::onnx::SHIPPED_MODEL.into(),
    )
    .with_workers(workers);
    let listener = server_rt
        .block_on(tokio::net::TcpListener::bind("127.0.0.1:0"))
        .unwrap();
    let addr = listener.local_addr().unwrap();
    server_rt.spawn(chs::http::serve(listener, state, std::future::pending()));
    let client_rt = tokio::runtime::Builder::new_multi_thread()
        .worker_threads(2)
        .enable_all()
        .build()
        .unwrap();
    let base = format!("http://{addr}");
    println!(
        "machine: {} cores; server and clients in one process on loopback; {} inference session(s)",
        std::thread::available_parallelism()
            .map(|n| n.get())
            .unwrap_or(1),
        pool
    );
    client_rt.block_on(async move {
        let c = reqwest::Client::new();
        if a.parts.contains('1') {
        // 1. HTTP round trip, external session.
        let (inst, body, ids) = external_session(a.fleet, a.budget);
        let r: Value = c.post(format!("{base}/v1/sessions")).json(&body).send().await.unwrap().json().await.unwrap();
        let id = r["session"]["id"].as_str().unwrap().to_string();
        let mut env = Env::new(&inst, SimConfig { on_target: chs::sim::OnTarget::Nothing, max_steps: u32::MAX, ..SimConfig::default() }).unwrap();
        let mut obs = FleetObs::default();
        let mut rtt = Vec::new();
        let mut bytes = 0;
        for seq in 1..=a.steps as u64 {
            let req = json!({"seq": seq, "agents": reports(&env, &ids, &mut obs)});
            let text = req.to_string();
            bytes = text.len();
            let t = Instant::now();
            let body = c.post(format!("{base}/v1/sessions/{id}/step"))
                .header("content-type", "application/json").body(text).send().await.unwrap().bytes().await.unwrap();
            let resp = decode(&body);
            rtt.push(t.elapsed().as_secs_f64() * 1e3);
            chs::session::apply_response(&mut env, &resp, &ids);
        }
        let m: Value = c.get(format!("{base}/v1/sessions/{id}/metrics")).send().await.unwrap().json().await.unwrap();
        let mut slowest: Vec<(usize, f64)> = rtt.iter().copied().enumerate().map(|(i, ms)| (i + 1, ms)).collect();
        slowest.sort_by(|x, y| y.1.total_cmp(&x.1));
        let slowest: Vec<String> = slowest.iter().take(6).map(|(seq, ms)| format!("seq {seq} {ms:.1} ms")).collect();
        println!("HTTP step round trip, slowest steps: {}", slowest.join(", "));
        println!(
            "HTTP step round trip, {} robots, {} steps, request {} KB: p50 {:.2} ms, p99 {:.2} ms (planning inside: mean {:.2} ms, max {:.2} ms){}",
            a.fleet, a.steps, bytes / 1024, pct(&mut rtt.clone(), 0.5), pct(&mut rtt, 0.99),
            m["step_ms_mean"].as_f64().unwrap_or(0.0), m["step_ms_max"].as_f64().unwrap_or(0.0),
            if a.budget > 0 { format!("; step budget {} ms, fallbacks {}", a.budget, m["budget"]) } else { String::new() }
        );
        }
        if a.parts.contains('2') {
        // 2. WebSocket throughput, same kind of session.
        let (inst, body, ids) = external_session(a.fleet, a.budget);
        let r: Value = c.post(format!("{base}/v1/sessions")).json(&body).send().await.unwrap().json().await.unwrap();
        let id = r["session"]["id"].as_str().unwrap().to_string();
        let mut obs = FleetObs::default();
        let mut env = Env::new(&inst, SimConfig { on_target: chs::sim::OnTarget::Nothing, max_steps: u32::MAX, ..SimConfig::default() }).unwrap();
        let (mut ws, _) = tokio_tungstenite::connect_async(format!("ws://{addr}/v1/sessions/{id}/ws")).await.unwrap();
        ws.next().await; // hello
        let t = Instant::now();
        for seq in 1..=a.steps as u64 {
            let req = json!({"type": "step", "seq": seq, "agents": reports(&env, &ids, &mut obs)});
            ws.send(Message::Text(req.to_string().into())).await.unwrap();
            loop {
                let Some(Ok(Message::Text(t))) = ws.next().await else { panic!("socket closed") };
                let v: Value = serde_json::from_str(&t).unwrap();
                if v["type"] == "step_result" {
                    let r = serde_json::from_value(v["result"].clone()).expect("a step answer");
                    chs::session::apply_response(&mut env, &r, &ids);
                    break;
                }
                assert_ne!(v["type"], "error", "{v}");
            }
        }
        let secs = t.elapsed().as_secs_f64();
        println!("WebSocket, {} robots, one controller: {:.0} steps/s ({} steps in {:.2} s)", a.fleet, a.steps as f64 / secs, a.steps, secs);
        }
        if a.parts.contains('4') {
        // 4. A warehouse fleet in one external session under a step budget.
        let floor = chs::maps::lorr_warehouse(&chs::maps::LorrSpec::large(1)).unwrap();
        let (starts, goals) = floor.place(a.warehouse, 1).unwrap();
        let inst = Instance { grid: floor.grid, starts, goals };
        let ids: Vec<String> = (0..a.warehouse).map(|i| format!("r{i}")).collect();
        let agents: Vec<Value> = (0..a.warehouse)
            .map(|i| json!({"id": ids[i], "start": {"row": inst.starts[i].row, "col": inst.starts[i].col},
                "goal": {"row": inst.goals[i].row, "col": inst.goals[i].col}}))
            .collect();
        let rows: Vec<String> = inst.grid.to_ascii_rows().iter().map(|r| r.replace('@', "#")).collect();
        let budget = if a.budget > 0 { a.budget } else { 500 };
        let body = json!({"map": {"kind": "rows", "rows": rows}, "agents": agents,
            "config": {"on_target": "nothing", "step_budget_ms": budget}});
        let t = Instant::now();
        let resp = c.post(format!("{base}/v1/sessions")).json(&body).send().await.unwrap();
        assert!(resp.status().is_success(), "the warehouse session is refused: {}", resp.text().await.unwrap());
        let r: Value = resp.json().await.unwrap();
        let created_ms = t.elapsed().as_secs_f64() * 1e3;
        let id = r["session"]["id"].as_str().unwrap().to_string();
        let mut env = Env::new(&inst, SimConfig { on_target: chs::sim::OnTarget::Nothing, max_steps: u32::MAX, ..SimConfig::default() }).unwrap();
        let mut obs = FleetObs::default();
        let (mut rtt, mut bytes, mut arrived) = (Vec::new(), 0, 0usize);
        for seq in 1..=a.steps as u64 {
            let text = json!({"seq": seq, "agents": reports(&env, &ids, &mut obs)}).to_string();
            bytes = text.len();
            let t = Instant::now();
            let resp = c.post(format!("{base}/v1/sessions/{id}/step"))
                .header("content-type", "application/json").body(text).send().await.unwrap();
            assert!(resp.status().is_success(), "step {seq}: {}", resp.text().await.unwrap());
            let resp = decode(&resp.bytes().await.unwrap());
            rtt.push(t.elapsed().as_secs_f64() * 1e3);
            arrived += resp.arrived.len();
            chs::session::apply_response(&mut env, &resp, &ids);
        }
        let m: Value = c.get(format!("{base}/v1/sessions/{id}/metrics")).send().await.unwrap().json().await.unwrap();
        let max = rtt.iter().copied().fold(0.0, f64::max);
        println!(
            "warehouse over HTTP, {} robots on 140 x 500, budget {} ms, {} steps, request {} KB: created in {:.0} ms; round trip p50 {:.0} ms, p99 {:.0} ms, max {:.0} ms (planning inside: mean {:.0} ms, max {:.0} ms); {} arrivals; fallbacks {}; peak RSS {} MB",
            a.warehouse, budget, a.steps, bytes / 1024, created_ms, pct(&mut rtt.clone(), 0.5), pct(&mut rtt, 0.99), max,
            m["step_ms_mean"].as_f64().unwrap_or(0.0), m["step_ms_max"].as_f64().unwrap_or(0.0), arrived,
            m["budget"], chs::bench::peak_rss_bytes().unwrap_or(0) / 1_000_000
        );
        }
        if !a.parts.contains('3') {
            return;
        }
        // 3. Concurrent simulated sessions.
        let mut ids = Vec::new();
        for k in 0..a.sessions {
            let r: Value = c.post(format!("{base}/v1/sessions")).json(&json!({
                "world": "simulated",
                "map": {"kind": "generate", "generator": "random", "width": 40, "height": 40, "density": 0.2, "seed": k},
                "random_agents": {"count": a.agents, "seed": k},
                "config": {"on_target": "restart", "max_steps": 0}
            })).send().await.unwrap().json().await.unwrap();
            ids.push(r["session"]["id"].as_str().unwrap().to_string());
        }
        let cpu0 = cpu_seconds();
        let t0 = Instant::now();
        let deadline = t0 + Duration::from_secs(a.seconds);
        let mut tasks = Vec::new();
        let sessions = ids.len();
        let period = (a.rate > 0).then(|| Duration::from_secs_f64(1.0 / a.rate as f64));
        for (k, id) in ids.into_iter().enumerate() {
            let c = c.clone();
            let base = base.clone();
            tasks.push(tokio::spawn(async move {
                let mut lat = Vec::new();
                let mut errors = 0u64;
                let mut seq = 0u64;
                // Open loop: session k's steps are due at t0 + k/sessions of a period, then
                // every period.
                let mut due = period.map(|p| t0 + p.mul_f64(k as f64 / sessions as f64));
                while Instant::now() < deadline {
                    seq += 1;
                    if let (Some(d), Some(p)) = (due.as_mut(), period) {
                        tokio::time::sleep_until((*d).into()).await;
                        if *d >= deadline {
                            break;
                        }
                        *d += p;
                    }
                    let t = due.map(|d| d - period.unwrap()).unwrap_or_else(Instant::now);
                    match c.post(format!("{base}/v1/sessions/{id}/step")).json(&json!({"seq": seq})).send().await {
                        Ok(r) if r.status().is_success() => { let _ = r.bytes().await; lat.push(t.elapsed().as_secs_f64() * 1e3) }
                        _ => errors += 1,
                    }
                }
                (lat, errors)
            }));
        }
        let mut all = Vec::new();
        let mut errors = 0;
        for t in tasks {
            let (l, e) = t.await.unwrap();
            all.extend(l);
            errors += e;
        }
        let wall = t0.elapsed().as_secs_f64();
        let cpu = cpu_seconds() - cpu0;
        let n = all.len();
        println!(
            "{} concurrent simulated sessions x {} agents, {}, {:.0} s: {} steps ({:.0} steps/s), latency p50 {:.1} ms, p99 {:.1} ms, max {:.1} ms, {} errors; CPU {:.0} % of one core (process, clients included)",
            a.sessions, a.agents,
            if a.rate > 0 { format!("open loop at {} Hz each", a.rate) } else { "closed loop".to_string() },
            wall, n, n as f64 / wall, pct(&mut all.clone(), 0.5), pct(&mut all.clone(), 0.99), pct(&mut all, 1.0), errors, 100.0 * cpu / wall
        );
    });
}

//! A bounded load test on loopback: N WebSocket clients, each driving its own simulated
//! session (32 agents, 32 x 32) step after step for a fixed time, against a server with a
//! durable store (every step committed before its answer). Reports p50 / p99 step round
//! trip, throughput and errors; fails on any error.
//!
//! CI runs it short; `docs/reliability.md` has the 60 s run:
//! `CHS_LOAD_CLIENTS=32 CHS_LOAD_SECONDS=60 cargo test --release --test load -- --nocapture`

mod common;

use chs::http::AppState;
use chs::session::registry::Registry;
use chs_api::limits::Limits;
use futures_util::{SinkExt, StreamExt};
use serde_json::{json, Value};
use std::time::{Duration, Instant};
use tokio_tungstenite::tungstenite::Message;

fn env(name: &str, default: u64) -> u64 {
    std::env::var(name)
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(default)
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn websocket_clients_step_under_load_without_errors() {
    let clients = env("CHS_LOAD_CLIENTS", 16) as usize;
    let seconds = env("CHS_LOAD_SECONDS", 8);
    // Under the target directory, on the disk the build uses: its fsyncs are real.
    let dir = std::path::Path::new(env!("CARGO_TARGET_TMPDIR"))
        .join(format!("chs-load-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    let store = chs::session::store::Store::open(&dir).unwrap();
    let registry = Registry::with_store(common::model(), Limits::default(), store);
    let state = AppState::new(
        registry,
        Vec::new(),
        chs::learned::onnx::SHIPPED_MODEL.into(),
    );
    let listener = tokio::net::TcpListener::bind("127.0.0.1:0").await.unwrap();
    let addr = listener.local_addr().unwrap();
    let (stop_tx, stop_rx) = tokio::sync::oneshot::channel::<()>();
    let server = tokio::spawn(chs::http::serve(listener, state, async move {
        let _ = stop_rx.await;
    }));
    let http = reqwest::Client::new();
    let mut ids = Vec::new();
    for k in 0..clients {
        let r: Value = http
            .post(format!("http://{addr}/v1/sessions"))
            .json(&json!({"world": "simulated",
                "map": {"kind": "generate", "generator": "random", "width": 32, "height": 32, "density": 0.2, "seed": k},
                "random_agents": {"count": 32, "seed": k},
                "config": {"on_target": "restart", "max_steps": 0}}))
            .send()
            .await
            .unwrap()
            .json()
            .await
            .unwrap();
        ids.push(r["session"]["id"].as_str().unwrap().to_string());
    }
    let deadline = Instant::now() + Duration::from_secs(seconds);
    let mut tasks = Vec::new();
    for id in ids {
        tasks.push(tokio::spawn(async move {
            let (mut ws, _) =
                tokio_tungstenite::connect_async(format!("ws://{addr}/v1/sessions/{id}/ws"))
                    .await
                    .unwrap();
            let mut lat = Vec::new();
            let mut errors = Vec::new();
            let _hello = ws.next().await;
            let mut seq = 0u64;
            while Instant::now() < deadline {
                seq += 1;
                let t = Instant::now();
                let msg = json!({"type": "step", "seq": seq}).to_string();
                if let Err(e) = ws.send(Message::Text(msg.into())).await {
                    errors.push(format!("send: {e}"));
                    break;
                }
                loop {
                    match tokio::time::timeout(Duration::from_secs(10), ws.next()).await {
                        Ok(Some(Ok(Message::Text(t)))) => {
                            let v: Value = serde_json::from_str(&t).unwrap();
                            match v["type"].as_str() {
                                Some("step_result") if v["result"]["seq"] == seq => break,
                                Some("error") => {
                                    errors.push(v.to_string());
                                    break;
                                }
                                _ => {}
                            }
                        }
                        Ok(Some(Ok(_))) => {}
                        other => {
                            errors.push(format!("socket: {other:?}"));
                            return (lat, errors);
                        }
                    }
                }
                lat.push(t.elapsed().as_secs_f64() * 1e3);
            }
            (lat, errors)
        }));
    }
    let t0 = Instant::now();
    let mut all = Vec::new();
    let mut errors = Vec::new();
    for t in tasks {
        let (l, e) = t.await.unwrap();
        all.extend(l);
        errors.extend(e);
    }
    let wall = t0.elapsed().as_secs_f64();
    all.sort_by(|a, b| a.total_cmp(b));
    let pct = |p: f64| all[((all.len() as f64 - 1.0) * p).round() as usize];
    println!(
        "load: {clients} WebSocket clients x {seconds} s, durable store: {} steps ({:.0}/s), \
         round trip p50 {:.1} ms, p99 {:.1} ms, max {:.1} ms, {} errors",
        all.len(),
        all.len() as f64 / wall,
        pct(0.5),
        pct(0.99),
        all.last().copied().unwrap_or(0.0),
        errors.len()
    );
    assert!(
        errors.is_empty(),
        "errors under load: {:?}",
        &errors[..errors.len().min(5)]
    );
    assert!(all.len() >= clients, "every client stepped");
    let _ = stop_tx.send(());
    server.await.unwrap().unwrap();
    let _ = std::fs::remove_dir_all(&dir);
}

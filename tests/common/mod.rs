//! A real server on an ephemeral loopback port, for the service tests.
#![allow(dead_code)]

pub mod haproxy;
pub mod pg;
pub mod process;

use chs::http::AppState;
use chs::learned::onnx::{LoadOptions, PolicyModel};
use chs::session::registry::Registry;
use chs_api::limits::Limits;
use serde_json::{json, Value};
use std::path::PathBuf;
use std::sync::Arc;

pub struct Server {
    pub base: String,
    pub addr: std::net::SocketAddr,
    pub client: reqwest::Client,
    stop: Option<tokio::sync::oneshot::Sender<()>>,
    pub task: Option<tokio::task::JoinHandle<std::io::Result<()>>>,
}

/// The shipped model, loaded once per test binary (it is read-only; the fuzz targets ask
/// for it in every case).
pub fn model() -> Arc<PolicyModel> {
    static MODEL: std::sync::OnceLock<Arc<PolicyModel>> = std::sync::OnceLock::new();
    MODEL
        .get_or_init(|| {
            let path =
                PathBuf::from(env!("CARGO_MANIFEST_DIR")).join(chs::learned::onnx::SHIPPED_MODEL);
            Arc::new(
                PolicyModel::load(&path, &LoadOptions::default()).expect("the shipped model loads"),
            )
        })
        .clone()
}

impl Server {
    pub async fn start() -> Server {
        Server::with(Limits::default(), Vec::new()).await
    }

    pub async fn with(limits: Limits, tokens: Vec<String>) -> Server {
        let registry = Registry::new(model(), limits);
        let state = AppState::new(registry, tokens, chs::learned::onnx::SHIPPED_MODEL.into());
        let listener = tokio::net::TcpListener::bind("127.0.0.1:0").await.unwrap();
        let addr = listener.local_addr().unwrap();
        let (tx, rx) = tokio::sync::oneshot::channel::<()>();
        let task = tokio::spawn(chs::http::serve(listener, state, async move {
            let _ = rx.await;
        }));
        Server {
            base: format!("http://{addr}"),
            addr,
            client: reqwest::Client::builder()
                .timeout(std::time::Duration::from_secs(15))
                .build()
                .unwrap(),
            stop: Some(tx),
            task: Some(task),
        }
    }

    pub fn url(&self, path: &str) -> String {
        format!("{}{path}", self.base)
    }

    pub async fn post(&self, path: &str, body: &Value) -> (u16, Value) {
        let r = self
            .client
            .post(self.url(path))
            .json(body)
            .send()
            .await
            .unwrap();
        decode(r).await
    }
    pub async fn put(&self, path: &str, body: &Value) -> (u16, Value) {
        let r = self
            .client
            .put(self.url(path))
            .json(body)
            .send()
            .await
            .unwrap();
        decode(r).await
    }
    pub async fn get(&self, path: &str) -> (u16, Value) {
        let r = self.client.get(self.url(path)).send().await.unwrap();
        decode(r).await
    }
    /// A GET whose answer is text (`/metrics`); panics unless it arrives.
    pub async fn text(&self, path: &str) -> String {
        let r = self.client.get(self.url(path)).send().await.unwrap();
        r.text().await.unwrap()
    }
    pub async fn delete(&self, path: &str) -> (u16, Value) {
        let r = self.client.delete(self.url(path)).send().await.unwrap();
        decode(r).await
    }

    /// Creates a session; panics unless 201.
    pub async fn create(&self, body: Value) -> String {
        let (st, v) = self.post("/v1/sessions", &body).await;
        assert_eq!(st, 201, "create failed: {v}");
        v["session"]["id"].as_str().unwrap().to_string()
    }

    /// Graceful shutdown; returns once the server has stopped.
    pub async fn stop(mut self) {
        if let Some(tx) = self.stop.take() {
            let _ = tx.send(());
        }
        if let Some(t) = self.task.take() {
            t.await.unwrap().unwrap();
        }
    }
}

pub async fn decode(r: reqwest::Response) -> (u16, Value) {
    let status = r.status().as_u16();
    let problem = r
        .headers()
        .get("content-type")
        .map(|v| v.to_str().unwrap_or("").to_string())
        .unwrap_or_default();
    let text = r.text().await.unwrap();
    if status >= 400 {
        assert_eq!(
            problem, "application/problem+json",
            "error {status} without a problem document: {text}"
        );
    }
    let v = if text.is_empty() {
        Value::Null
    } else {
        serde_json::from_str(&text).unwrap_or(Value::String(text))
    };
    (status, v)
}

/// A small open map with a wall in the middle.
/// The id of the session a create answered, after checking it was created (201).
pub fn created(r: reqwest::blocking::Response) -> String {
    assert_eq!(r.status(), 201, "the session was not created");
    r.json::<Value>().unwrap()["session"]["id"]
        .as_str()
        .unwrap()
        .to_string()
}

pub fn rows_map() -> Value {
    json!({"kind": "rows", "rows": [
        "........",
        "........",
        "...##...",
        "...##...",
        "........",
        "........"
    ]})
}

/// The reports of the robots of `env` (the simulator standing in for a warehouse floor).
pub fn reports(env: &chs::sim::Env, ids: &[String], obs: &mut chs::sim::FleetObs) -> Vec<Value> {
    chs::session::reports_of(env, ids, obs)
        .into_iter()
        .map(|r| serde_json::to_value(r).unwrap())
        .collect()
}

/// The simulator standing in for a warehouse floor that an outside controller drives: the
/// instance's robots, staying on their goals (`on_target: nothing`), no step limit.
pub fn floor(inst: &chs::maps::Instance) -> chs::sim::Env {
    chs::sim::Env::new(
        inst,
        chs::sim::SimConfig {
            on_target: chs::sim::OnTarget::Nothing,
            max_steps: u32::MAX,
            ..chs::sim::SimConfig::default()
        },
    )
    .unwrap()
}

/// Carries out a step's answer in `env`.
pub fn apply(env: &mut chs::sim::Env, resp: &Value, ids: &[String]) {
    let r: chs_api::StepResponse = serde_json::from_value(resp.clone()).unwrap();
    chs::session::apply_response(env, &r, ids);
}

pub type Ws =
    tokio_tungstenite::WebSocketStream<tokio_tungstenite::MaybeTlsStream<tokio::net::TcpStream>>;

/// A WebSocket to session `id`.
pub async fn ws_connect(s: &Server, id: &str) -> Ws {
    let (ws, _) = tokio_tungstenite::connect_async(format!("ws://{}/v1/sessions/{id}/ws", s.addr))
        .await
        .unwrap();
    ws
}

/// The next JSON message (20 s at most).
pub async fn ws_next(ws: &mut Ws) -> Value {
    use futures_util::StreamExt;
    loop {
        let m = tokio::time::timeout(std::time::Duration::from_secs(20), ws.next())
            .await
            .expect("a message in time")
            .expect("socket open")
            .unwrap();
        if let tokio_tungstenite::tungstenite::Message::Text(t) = m {
            return serde_json::from_str(&t).unwrap();
        }
    }
}

pub async fn ws_send(ws: &mut Ws, v: Value) {
    use futures_util::SinkExt;
    ws.send(tokio_tungstenite::tungstenite::Message::Text(
        v.to_string().into(),
    ))
    .await
    .unwrap();
}

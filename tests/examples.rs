//! Replays every request example of `api/examples/` (and the WebSocket messages of
//! `api/examples/ws/`) against the real server, in order, so that the documentation
//! cannot rot: each must get the status (or reply) it promises, and each REST response
//! must decode into the wire type of its route.

mod common;

use common::{ws_next, Server};
use futures_util::SinkExt;
use serde_json::Value;
use std::collections::HashMap;
use std::path::Path;
use tokio_tungstenite::tungstenite::Message;

fn examples(dir: &str) -> Vec<(String, Value)> {
    let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join(dir);
    let mut files: Vec<_> = std::fs::read_dir(&dir)
        .unwrap()
        .map(|e| e.unwrap().path())
        .filter(|p| p.extension().is_some_and(|e| e == "json"))
        .collect();
    files.sort();
    files
        .into_iter()
        .map(|p| {
            let text = std::fs::read_to_string(&p).unwrap();
            let v: Value = serde_json::from_str(&text)
                .unwrap_or_else(|e| panic!("{}: not JSON: {e}", p.display()));
            (p.file_name().unwrap().to_string_lossy().into_owned(), v)
        })
        .collect()
}

/// Checks that a successful response body is the route's wire type.
fn typed(method: &str, path: &str, body: &Value) {
    use chs_api as api;
    let v = body.clone();
    let ok = match (method, path.split('?').next().unwrap()) {
        ("POST", "/v1/sessions") => serde_json::from_value::<api::SessionState>(v).is_ok(),
        ("GET", "/v1/sessions") => serde_json::from_value::<api::SessionList>(v).is_ok(),
        ("GET", "/v1/limits") => serde_json::from_value::<api::limits::Limits>(v).is_ok(),
        (_, p) if p.ends_with("/step") => serde_json::from_value::<api::StepResponse>(v).is_ok(),
        (_, p) if p.ends_with("/map") => serde_json::from_value::<api::MapView>(v).is_ok(),
        (_, p) if p.ends_with("/metrics") => {
            serde_json::from_value::<api::SessionMetrics>(v).is_ok()
        }
        (_, p) if p.ends_with("/clock") => serde_json::from_value::<api::Clock>(v).is_ok(),
        (_, p) if p.contains("/agents") || p.ends_with("/cells") => {
            serde_json::from_value::<api::ChangeAck>(v).is_ok()
        }
        ("GET", _) => serde_json::from_value::<api::SessionState>(v).is_ok(),
        ("DELETE", _) => v.is_null(),
        _ => false,
    };
    assert!(
        ok,
        "{method} {path}: the response is not the route's type: {body}"
    );
}

fn fill(path: &str, ids: &HashMap<String, String>) -> String {
    let mut p = path.to_string();
    for (k, v) in ids {
        p = p.replace(&format!("{{{k}}}"), v);
    }
    assert!(!p.contains('{'), "unknown placeholder in {path}");
    p
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn rest_examples_replay() {
    let s = Server::start().await;
    let mut ids = HashMap::new();
    let all = examples("api/examples");
    assert!(all.len() >= 15, "one example per endpoint");
    for (name, ex) in all {
        assert!(
            ex["description"].as_str().is_some_and(|d| d.len() > 10),
            "{name}: describe it"
        );
        let method = ex["method"].as_str().unwrap();
        let path = fill(ex["path"].as_str().unwrap(), &ids);
        let url = s.url(&path);
        let req = match method {
            "GET" => s.client.get(url),
            "POST" => s.client.post(url),
            "PUT" => s.client.put(url),
            "DELETE" => s.client.delete(url),
            m => panic!("{name}: method {m}"),
        };
        let req = match ex.get("body") {
            Some(b) => req.json(b),
            None => req,
        };
        let (status, body) = common::decode(req.send().await.unwrap()).await;
        assert_eq!(
            status,
            ex["status"].as_u64().unwrap() as u16,
            "{name}: {body}"
        );
        if status < 300 {
            typed(method, ex["path"].as_str().unwrap(), &body);
        } else {
            serde_json::from_value::<chs_api::Problem>(body.clone()).unwrap();
        }
        if let Some(k) = ex["save_id_as"].as_str() {
            // The created session's id, for the examples after it.
            let id = body["session"]["id"].as_str().unwrap().to_string();
            ids.insert(k.to_string(), id);
        }
    }
    s.stop().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn websocket_examples_replay() {
    let s = Server::start().await;
    let create = |n: &str| {
        examples("api/examples")
            .into_iter()
            .find(|(f, _)| f.starts_with(n))
            .unwrap()
            .1["body"]
            .clone()
    };
    let mut sockets = HashMap::new();
    for (kind, file) in [("external", "01-"), ("simulated", "02-")] {
        let id = s.create(create(file)).await;
        let (mut ws, _) =
            tokio_tungstenite::connect_async(format!("ws://{}/v1/sessions/{id}/ws", s.addr))
                .await
                .unwrap();
        assert_eq!(ws_next(&mut ws).await["type"], "hello");
        sockets.insert(kind.to_string(), ws);
    }
    for (name, ex) in examples("api/examples/ws") {
        let msg: chs_api::ClientMessage = serde_json::from_value(ex["message"].clone())
            .unwrap_or_else(|e| panic!("{name}: not a client message: {e}"));
        let ws = sockets.get_mut(ex["session"].as_str().unwrap()).unwrap();
        ws.send(Message::Text(serde_json::to_string(&msg).unwrap().into()))
            .await
            .unwrap();
        // Without a reply of its own, a ping right after must be answered first.
        let want = match ex["reply"].as_str() {
            Some(r) => r.to_string(),
            None => {
                ws.send(Message::Text(r#"{"type":"ping","nonce":9}"#.into()))
                    .await
                    .unwrap();
                "pong".into()
            }
        };
        loop {
            let m = ws_next(ws).await;
            let ty = m["type"].as_str().unwrap().to_string();
            assert_ne!(ty, "error", "{name}: {m}");
            serde_json::from_value::<chs_api::ServerMessage>(m.clone())
                .unwrap_or_else(|e| panic!("{name}: not a server message: {e}: {m}"));
            if ty == want {
                break;
            }
        }
    }
    s.stop().await;
}

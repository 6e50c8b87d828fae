//! The router as a whole, exercised with `oneshot` (no socket, no ONNX Runtime): every
//! session plans with [`FixedNet`](crate::learned::FixedNet). These tests pin how each
//! refusal reaches the client: its status, its problem document (`type`, `field`,
//! `agent`) and its headers. `error.rs` tests the mappings the router cannot reach.

use super::{router, AppState};
use crate::learned::FixedNet;
use crate::session::registry::Registry;
use axum::body::Body;
use axum::http::{header, Method, Request, StatusCode};
use axum::response::Response;
use chs_api::limits::Limits;
use chs_api::Problem;
use serde_json::{json, Value};
use std::sync::Arc;
use std::time::Duration;
use tower::ServiceExt;

/// A router over a registry of sessions that plan with a fixed net.
fn app(limits: Limits, tokens: &[&str]) -> axum::Router {
    let registry = Registry::new(Arc::new(FixedNet::shipped_shape()), limits);
    let tokens = tokens.iter().map(|t| t.to_string()).collect();
    router(AppState::new(registry, tokens, "fixed".into()))
}

fn request(method: Method, path: &str, body: Option<&Value>, token: Option<&str>) -> Request<Body> {
    let mut r = Request::builder().method(method).uri(path);
    if let Some(t) = token {
        r = r.header(header::AUTHORIZATION, format!("Bearer {t}"));
    }
    match body {
        Some(b) => r
            .header(header::CONTENT_TYPE, "application/json")
            .body(Body::from(b.to_string())),
        None => r.body(Body::empty()),
    }
    .unwrap()
}

async fn send(app: &axum::Router, req: Request<Body>) -> (StatusCode, Response) {
    let res = app.clone().oneshot(req).await.unwrap();
    (res.status(), res)
}

async fn json_of(res: Response) -> Value {
    let bytes = axum::body::to_bytes(res.into_body(), usize::MAX)
        .await
        .unwrap();
    serde_json::from_slice(&bytes).unwrap()
}

/// The problem document of a refusal, checked to be one.
async fn problem(app: &axum::Router, req: Request<Body>) -> Problem {
    let (status, res) = send(app, req).await;
    let media = res.headers().get(header::CONTENT_TYPE).unwrap();
    assert_eq!(media, "application/problem+json");
    let p: Problem = serde_json::from_value(json_of(res).await).unwrap();
    assert_eq!(p.status, status.as_u16());
    p
}

/// An external session of two robots on a 4 x 4 floor.
fn two_robots() -> Value {
    json!({
        "world": "external",
        "map": {"kind": "rows", "rows": ["....", "....", "....", "...."]},
        "agents": [
            {"id": "a", "start": {"row": 0, "col": 0}, "goal": {"row": 0, "col": 3}},
            {"id": "b", "start": {"row": 3, "col": 0}, "goal": {"row": 3, "col": 3}}
        ]
    })
}

/// `POST /v1/sessions` of [`two_robots`], without a token.
fn create_two_robots() -> Request<Body> {
    request(Method::POST, "/v1/sessions", Some(&two_robots()), None)
}

async fn create(app: &axum::Router, body: &Value, token: Option<&str>) -> String {
    let (status, res) = send(
        app,
        request(Method::POST, "/v1/sessions", Some(body), token),
    )
    .await;
    assert_eq!(status, StatusCode::CREATED);
    assert!(res.headers().contains_key(header::LOCATION));
    json_of(res).await["session"]["id"]
        .as_str()
        .unwrap()
        .to_string()
}

#[tokio::test]
async fn a_session_is_created_stepped_and_read() {
    let app = app(Limits::default(), &[]);
    let id = create(&app, &two_robots(), None).await;
    let step = json!({"seq": 1});
    let path = format!("/v1/sessions/{id}/step");
    let (status, res) = send(&app, request(Method::POST, &path, Some(&step), None)).await;
    assert_eq!(status, StatusCode::OK);
    assert_eq!(json_of(res).await["actions"].as_array().unwrap().len(), 2);
    let (status, res) = send(
        &app,
        request(Method::GET, &format!("/v1/sessions/{id}"), None, None),
    )
    .await;
    assert_eq!(status, StatusCode::OK);
    assert_eq!(json_of(res).await["session"]["seq"], 1);
}

/// A session with `config.step_budget_ms` reports its fallbacks in every step's answer, in
/// its metrics and in `/metrics`; one without has no `budget` at all; a budget out of range
/// is a 422 naming it and creates nothing.
#[tokio::test]
async fn a_step_budget_is_reported_in_each_answer_and_the_metrics() {
    let app = app(Limits::default(), &[]);
    let mut body = two_robots();
    body["config"] = json!({"step_budget_ms": 0.1});
    let id = create(&app, &body, None).await;
    let path = format!("/v1/sessions/{id}/step");
    for seq in 1..=3 {
        let step = json!({"seq": seq});
        let (status, res) = send(&app, request(Method::POST, &path, Some(&step), None)).await;
        assert_eq!(status, StatusCode::OK);
        let budget = &json_of(res).await["budget"];
        assert_eq!(budget["budgeted_steps"], 1, "{budget}");
        for kind in [
            "cut_steps",
            "kept_plan",
            "no_plan",
            "no_network",
            "flow_postponed",
            "swap_skipped",
        ] {
            assert!(budget[kind].is_u64(), "{kind} in {budget}");
        }
    }
    let (_, res) = send(
        &app,
        request(
            Method::GET,
            &format!("/v1/sessions/{id}/metrics"),
            None,
            None,
        ),
    )
    .await;
    assert_eq!(json_of(res).await["budget"]["budgeted_steps"], 3);
    let (_, res) = send(&app, request(Method::GET, "/metrics", None, None)).await;
    let text = String::from_utf8(
        axum::body::to_bytes(res.into_body(), usize::MAX)
            .await
            .unwrap()
            .to_vec(),
    )
    .unwrap();
    assert!(text.contains("chs_step_budget_cut_steps_total "), "{text}");
    assert!(text.contains("chs_step_budget_fallbacks_total{kind=\"no_plan\"} "));
    let plain = create(&app, &two_robots(), None).await;
    let step = json!({"seq": 1});
    let (_, res) = send(
        &app,
        request(
            Method::POST,
            &format!("/v1/sessions/{plain}/step"),
            Some(&step),
            None,
        ),
    )
    .await;
    assert!(json_of(res).await.get("budget").is_none());
    body["config"] = json!({"step_budget_ms": 0});
    let p = problem(
        &app,
        request(Method::POST, "/v1/sessions", Some(&body), None),
    )
    .await;
    assert_eq!(p.status, 422);
    assert_eq!(p.field.as_deref(), Some("config.step_budget_ms"));
}

#[tokio::test]
async fn malformed_json_is_400() {
    let app = app(Limits::default(), &[]);
    let req = Request::post("/v1/sessions")
        .header(header::CONTENT_TYPE, "application/json")
        .body(Body::from("{\"map\":"))
        .unwrap();
    let p = problem(&app, req).await;
    assert_eq!((p.status, p.kind.as_str()), (400, "urn:chs:malformed"));
    assert!(
        p.detail.starts_with("the body is not valid JSON"),
        "{}",
        p.detail
    );
}

#[tokio::test]
async fn a_wrong_type_is_422_naming_the_field() {
    let app = app(Limits::default(), &[]);
    let mut body = two_robots();
    body["config"] = json!({"obs_radius": "four"});
    let p = problem(
        &app,
        request(Method::POST, "/v1/sessions", Some(&body), None),
    )
    .await;
    assert_eq!((p.status, p.kind.as_str()), (422, "urn:chs:invalid"));
    assert_eq!(p.field.as_deref(), Some("config.obs_radius"));
    assert_eq!(p.agent, None);
}

#[tokio::test]
async fn an_invalid_session_is_422_naming_field_and_agent() {
    let app = app(Limits::default(), &[]);
    let mut body = two_robots();
    body["agents"][1]["id"] = json!("a");
    let p = problem(
        &app,
        request(Method::POST, "/v1/sessions", Some(&body), None),
    )
    .await;
    assert_eq!((p.status, p.kind.as_str()), (422, "urn:chs:invalid"));
    assert_eq!(p.field.as_deref(), Some("agents[1].id"));
    assert_eq!(p.agent.as_deref(), Some("a"));
    assert_eq!(p.detail, "agent id \"a\" is already in the session");

    // A refused step names the agent too.
    let id = create(&app, &two_robots(), None).await;
    let step = json!({"seq": 1, "agents": [{"id": "b", "position": {"row": 0, "col": 0}}]});
    let path = format!("/v1/sessions/{id}/step");
    let p = problem(&app, request(Method::POST, &path, Some(&step), None)).await;
    assert_eq!(p.field.as_deref(), Some("agents[0].position"));
    assert_eq!(p.agent.as_deref(), Some("b"));
}

#[tokio::test]
async fn beyond_a_limit_is_422_with_its_own_type() {
    let limits = Limits {
        max_cells: 8,
        ..Limits::default()
    };
    let app = app(limits, &[]);
    let p = problem(&app, create_two_robots()).await;
    assert_eq!((p.status, p.kind.as_str()), (422, "urn:chs:limit"));
    assert_eq!(p.field.as_deref(), Some("map.rows"));
    assert_eq!(
        p.detail,
        "a 4 x 4 map has 16 cells; this server allows at most 8"
    );
}

#[tokio::test]
async fn what_does_not_exist_is_404() {
    let app = app(Limits::default(), &[]);
    let ghost = "00000000-0000-4000-8000-000000000000";
    for path in [
        format!("/v1/sessions/{ghost}"),
        "/v1/sessions/not-a-uuid".into(),
    ] {
        let p = problem(&app, request(Method::GET, &path, None, None)).await;
        assert_eq!((p.status, p.kind.as_str()), (404, "urn:chs:not-found"));
    }
    let p = problem(&app, request(Method::GET, "/v1/nothing-here", None, None)).await;
    assert_eq!(p.detail, "no route /v1/nothing-here");
    let id = create(&app, &two_robots(), None).await;
    let path = format!("/v1/sessions/{id}/agents/zed");
    let p = problem(&app, request(Method::DELETE, &path, None, None)).await;
    assert_eq!(p.status, 404);
    assert_eq!(p.detail, "agent \"zed\" is not in this session");
    let p = problem(
        &app,
        request(Method::DELETE, "/v1/sessions/x/step", None, None),
    )
    .await;
    assert_eq!((p.status, p.kind.as_str()), (405, "urn:chs:method"));
}

#[tokio::test]
async fn a_reused_or_older_seq_is_409() {
    let app = app(Limits::default(), &[]);
    let id = create(&app, &two_robots(), None).await;
    let path = format!("/v1/sessions/{id}/step");
    let one = json!({"seq": 1});
    let (status, _) = send(&app, request(Method::POST, &path, Some(&one), None)).await;
    assert_eq!(status, StatusCode::OK);
    let (status, _) = send(&app, request(Method::POST, &path, Some(&one), None)).await;
    assert_eq!(status, StatusCode::OK, "a retry is answered again");
    let other = json!({"seq": 1, "cells": [{"row": 0, "col": 1, "blocked": true}]});
    let p = problem(&app, request(Method::POST, &path, Some(&other), None)).await;
    assert_eq!((p.status, p.kind.as_str()), (409, "urn:chs:conflict"));
    assert!(
        p.detail.starts_with("seq 1 was already used"),
        "{}",
        p.detail
    );
    let clock = json!({"running": true});
    let path = format!("/v1/sessions/{id}/clock");
    let p = problem(&app, request(Method::PUT, &path, Some(&clock), None)).await;
    assert_eq!(p.status, 409);
}

#[tokio::test]
async fn a_body_beyond_the_limit_is_413() {
    let limits = Limits {
        max_body_bytes: 64,
        ..Limits::default()
    };
    let app = app(limits, &[]);
    let p = problem(&app, create_two_robots()).await;
    assert_eq!((p.status, p.kind.as_str()), (413, "urn:chs:too-large"));
    assert_eq!(p.detail, "the request body is larger than 64 bytes");
}

#[tokio::test]
async fn a_body_that_is_not_json_is_415() {
    let app = app(Limits::default(), &[]);
    let req = Request::post("/v1/sessions")
        .header(header::CONTENT_TYPE, "text/plain")
        .body(Body::from(two_robots().to_string()))
        .unwrap();
    let p = problem(&app, req).await;
    assert_eq!((p.status, p.kind.as_str()), (415, "urn:chs:media-type"));
}

#[tokio::test]
async fn a_body_that_never_arrives_is_408() {
    let limits = Limits {
        header_timeout_ms: 50,
        ..Limits::default()
    };
    let app = app(limits, &[]);
    let never = futures_util::stream::pending::<Result<bytes::Bytes, std::io::Error>>();
    let req = Request::post("/v1/sessions")
        .header(header::CONTENT_TYPE, "application/json")
        .body(Body::from_stream(never))
        .unwrap();
    let p = problem(&app, req).await;
    assert_eq!((p.status, p.kind.as_str()), (408, "urn:chs:timeout"));
}

#[tokio::test]
async fn a_full_server_is_429() {
    let limits = Limits {
        max_sessions: 1,
        ..Limits::default()
    };
    let app = app(limits, &[]);
    create(&app, &two_robots(), None).await;
    let p = problem(&app, create_two_robots()).await;
    assert_eq!((p.status, p.kind.as_str()), (429, "urn:chs:too-many"));
    assert_eq!(
        p.detail,
        "this server holds 1 sessions, its limit; delete one first"
    );
}

#[tokio::test]
async fn tokens_are_required_and_sessions_are_per_tenant() {
    let app = app(Limits::default(), &["alpha", "beta"]);
    for token in [None, Some("gamma")] {
        let req = request(Method::POST, "/v1/sessions", Some(&two_robots()), token);
        let (status, res) = send(&app, req).await;
        assert_eq!(status, StatusCode::UNAUTHORIZED);
        assert_eq!(
            res.headers().get(header::WWW_AUTHENTICATE).unwrap(),
            "Bearer"
        );
        let p: Problem = serde_json::from_value(json_of(res).await).unwrap();
        assert_eq!(p.kind, "urn:chs:unauthorized");
    }
    let id = create(&app, &two_robots(), Some("alpha")).await;
    let path = format!("/v1/sessions/{id}");
    let (status, _) = send(&app, request(Method::GET, &path, None, Some("alpha"))).await;
    assert_eq!(status, StatusCode::OK);
    let p = problem(&app, request(Method::GET, &path, None, Some("beta"))).await;
    assert_eq!(
        p.status, 404,
        "another tenant's session does not exist for it"
    );
    let (status, _) = send(&app, request(Method::GET, "/healthz", None, None)).await;
    assert_eq!(status, StatusCode::OK, "health needs no token");
}

/// A token in a REST route's URL is refused (it ends up in logs and histories); the
/// WebSocket handshake, where browsers cannot set headers, may carry one.
#[tokio::test]
async fn a_query_token_opens_only_the_websocket() {
    let app = app(Limits::default(), &["s3cret"]);
    let id = create(&app, &two_robots(), Some("s3cret")).await;
    let rest = request(
        Method::GET,
        &format!("/v1/sessions/{id}?token=s3cret"),
        None,
        None,
    );
    assert_eq!(problem(&app, rest).await.status, 401);
    let ws = request(
        Method::GET,
        &format!("/v1/sessions/{id}/ws?token=s3cret"),
        None,
        None,
    );
    let p = problem(&app, ws).await;
    assert_eq!(
        p.status, 400,
        "past authentication, refused as no upgrade: {p:?}"
    );
    // Only a GET of the session's WebSocket route: not another route ending in `/ws`.
    for (method, path) in [(
        Method::DELETE,
        format!("/v1/sessions/{id}/agents/ws?token=s3cret"),
    )] {
        let p = problem(&app, request(method.clone(), &path, None, None)).await;
        assert_eq!(p.status, 401, "{method} {path}: {p:?}");
    }
}

/// A query token is percent-decoded, as browsers encode it.
#[tokio::test]
async fn a_query_token_is_percent_decoded() {
    let app = app(Limits::default(), &["s3 cr&t"]);
    let id = create(&app, &two_robots(), Some("s3 cr&t")).await;
    let ws = request(
        Method::GET,
        &format!("/v1/sessions/{id}/ws?token=s3%20cr%26t"),
        None,
        None,
    );
    assert_eq!(problem(&app, ws).await.status, 400, "past authentication");
    let bad = request(
        Method::GET,
        &format!("/v1/sessions/{id}/ws?token=s3%2"),
        None,
        None,
    );
    assert_eq!(problem(&app, bad).await.status, 401);
}

/// Invented request methods are counted as `other`: `/metrics` does not grow with them.
#[tokio::test]
async fn invented_methods_do_not_grow_the_metrics() {
    let app = app(Limits::default(), &[]);
    for k in 0..50 {
        let m = Method::from_bytes(format!("INVENTED{k}{}", "X".repeat(500)).as_bytes()).unwrap();
        let _ = send(&app, request(m, "/v1/sessions", None, None)).await;
    }
    let (_, res) = send(&app, request(Method::GET, "/metrics", None, None)).await;
    let body = axum::body::to_bytes(res.into_body(), 1 << 22)
        .await
        .unwrap();
    let text = String::from_utf8(body.to_vec()).unwrap();
    assert!(
        !text.contains("INVENTED"),
        "an invented method became a label"
    );
    assert!(text.contains("method=\"other\""), "{text}");
    assert!(text.len() < 20_000, "{} bytes", text.len());
}

/// Cross-origin pages: none may call the API by default; an allow-listed origin may, and
/// only it may open the WebSocket (besides the server's own origin).
#[tokio::test]
async fn cross_origin_pages_need_the_allow_list() {
    let preflight = |origin: &str| {
        Request::builder()
            .method(Method::OPTIONS)
            .uri("/v1/sessions")
            .header(header::ORIGIN, origin)
            .header(header::ACCESS_CONTROL_REQUEST_METHOD, "POST")
            .body(Body::empty())
            .unwrap()
    };
    let closed = app(Limits::default(), &[]);
    let (_, res) = send(&closed, preflight("http://evil.example")).await;
    assert!(res
        .headers()
        .get(header::ACCESS_CONTROL_ALLOW_ORIGIN)
        .is_none());
    let registry = Registry::new(Arc::new(FixedNet::shipped_shape()), Limits::default());
    let open = router(
        AppState::new(registry, Vec::new(), "fixed".into())
            .with_cors_origins(vec![header::HeaderValue::from_static("http://ops.example")]),
    );
    let (_, res) = send(&open, preflight("http://ops.example")).await;
    assert_eq!(
        res.headers()[header::ACCESS_CONTROL_ALLOW_ORIGIN],
        "http://ops.example"
    );
    let (_, res) = send(&open, preflight("http://evil.example")).await;
    assert!(res
        .headers()
        .get(header::ACCESS_CONTROL_ALLOW_ORIGIN)
        .is_none());
    let id = create(&open, &two_robots(), None).await;
    let handshake = |origin: &str| {
        Request::builder()
            .uri(format!("/v1/sessions/{id}/ws"))
            .header(header::HOST, "localhost:8080")
            .header(header::ORIGIN, origin)
            .body(Body::empty())
            .unwrap()
    };
    let p = problem(&open, handshake("http://evil.example")).await;
    assert_eq!(
        (p.status, p.kind.as_str()),
        (403, "urn:chs:forbidden"),
        "{p:?}"
    );
    for ok in ["http://ops.example", "http://localhost:8080"] {
        let p = problem(&open, handshake(ok)).await;
        assert_eq!(p.status, 400, "{ok}: past the origin check: {p:?}");
    }
}

/// `offset` beyond its documented maximum is a 422 naming it (schemathesis ST201).
#[tokio::test]
async fn an_offset_beyond_its_maximum_is_refused() {
    let app = app(Limits::default(), &[]);
    let (st, _) = send(
        &app,
        request(Method::GET, "/v1/sessions?offset=1000000000", None, None),
    )
    .await;
    assert_eq!(st, StatusCode::OK);
    let p = problem(
        &app,
        request(Method::GET, "/v1/sessions?offset=1000000001", None, None),
    )
    .await;
    assert_eq!(
        (p.status, p.field.as_deref()),
        (422, Some("offset")),
        "{p:?}"
    );
}

/// Requests waiting for one busy session hold no worker: another session is served at
/// once though three requests queue behind the first one's lock (with the worker taken
/// before the session's turn, they held both workers and the other session waited).
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn requests_waiting_for_one_session_leave_the_workers_to_others() {
    let registry = Registry::new(Arc::new(FixedNet::shipped_shape()), Limits::default());
    let req =
        || serde_json::from_value(json!({"map": {"kind": "rows", "rows": ["...."]}})).unwrap();
    let busy = registry.create(req(), None).unwrap();
    let other = registry.create(req(), None).unwrap();
    let state = AppState::new(registry, Vec::new(), "fixed".into()).with_workers(2);
    let hold = Duration::from_millis(1500);
    let mut queued = Vec::new();
    for _ in 0..4 {
        let (state, busy) = (state.clone(), busy.clone());
        queued.push(tokio::spawn(async move {
            state.read(busy, move |_| std::thread::sleep(hold)).await
        }));
    }
    tokio::time::sleep(Duration::from_millis(200)).await;
    let t = std::time::Instant::now();
    state.read(other, |_| ()).await.unwrap();
    assert!(
        t.elapsed() < Duration::from_millis(700),
        "the other session waited {:?} for a worker",
        t.elapsed()
    );
    for q in queued {
        q.await.unwrap().unwrap();
    }
}

//! REST handlers. Each one extracts, calls one session or registry method, and answers.
//!
//! Exists as the one place where a REST route is written: a handler's `#[utoipa::path]`
//! names its method, path, parameters and answers, and `table.rs` lists the handler, from
//! which both the router and the OpenAPI document are made.

use super::auth::Caller;
use super::error::{ApiError, ApiJson};
use super::state::AppState;
use crate::session::registry::Created;
use axum::extract::{Path, Query, State};
use axum::http::{header, StatusCode, Uri};
use axum::response::{IntoResponse, Response};
use axum::{Extension, Json};
use chs_api as api;
use std::sync::atomic::Ordering;
use std::sync::Arc;

/// The responses every session route can fail with.
#[allow(dead_code)]
#[derive(utoipa::IntoResponses)]
pub enum Failures {
    /// In a cluster: the session is held by another node; the same request goes to
    /// `Location` (that node's address, the same path and query).
    #[response(status = 307, content_type = "application/problem+json",
        headers(("location" = String, description = "The same route on the node holding the session")))]
    Moved(#[to_schema] api::Problem),
    /// Malformed JSON.
    #[response(status = 400, content_type = "application/problem+json")]
    Malformed(api::Problem),
    /// Authentication is on and no valid bearer token was sent.
    #[response(status = 401, content_type = "application/problem+json")]
    Unauthorized(api::Problem),
    /// No such session (or another tenant's), or no such agent.
    #[response(status = 404, content_type = "application/problem+json")]
    NotFound(api::Problem),
    /// An older or reused `seq`, or an operation the session's state forbids.
    #[response(status = 409, content_type = "application/problem+json")]
    Conflict(api::Problem),
    /// The body did not arrive in time.
    #[response(status = 408, content_type = "application/problem+json")]
    Timeout(api::Problem),
    /// The body is larger than the server's limit.
    #[response(status = 413, content_type = "application/problem+json")]
    TooLarge(api::Problem),
    /// The body is not JSON.
    #[response(status = 415, content_type = "application/problem+json")]
    Media(api::Problem),
    /// A field is wrong (named in `field`, with the `agent` when one is to blame) or beyond
    /// a limit.
    #[response(status = 422, content_type = "application/problem+json")]
    Invalid(api::Problem),
    /// The server holds as many sessions as it may.
    #[response(status = 429, content_type = "application/problem+json")]
    TooMany(api::Problem),
    /// The request timed out or the server is overloaded.
    #[response(status = 503, content_type = "application/problem+json")]
    Unavailable(api::Problem),
}

/// Liveness: the process answers.
#[utoipa::path(get, path = "/healthz", tag = "health",
    responses((status = 200, body = api::Health)))]
pub async fn healthz(State(s): State<AppState>) -> Json<api::Health> {
    Json(health(&s, "ok"))
}

fn health(s: &AppState, status: &str) -> api::Health {
    api::Health {
        status: status.into(),
        version: env!("CARGO_PKG_VERSION").into(),
        sessions: s.registry.len() as u64,
        model: s.model_name.to_string(),
    }
}

/// Readiness: the model is loaded, the server is not shutting down and, in a cluster, its
/// leases are renewed.
#[utoipa::path(get, path = "/readyz", tag = "health",
    responses((status = 200, body = api::Health), (status = 503, body = api::Health)))]
pub async fn readyz(State(s): State<AppState>) -> Response {
    let not = if s.draining.load(Ordering::Acquire) {
        Some("draining")
    } else if !s.registry.serving() {
        Some("lease lapsed")
    } else {
        None
    };
    match not {
        Some(why) => (StatusCode::SERVICE_UNAVAILABLE, Json(health(&s, why))).into_response(),
        None => Json(health(&s, "ready")).into_response(),
    }
}

/// Prometheus metrics (text exposition format).
#[utoipa::path(get, path = "/metrics", tag = "health",
    responses((status = 200, content_type = "text/plain", body = String)))]
pub async fn prometheus(State(s): State<AppState>) -> Response {
    let body = s
        .metrics
        .render(s.registry.len(), s.registry.steps.load(Ordering::Relaxed));
    (
        [(
            header::CONTENT_TYPE,
            "text/plain; version=0.0.4; charset=utf-8",
        )],
        body,
    )
        .into_response()
}

/// This document.
#[utoipa::path(get, path = "/openapi.json", tag = "health",
    responses((status = 200, content_type = "application/json", body = Object)))]
pub async fn openapi_json(Extension(doc): Extension<Document>) -> Response {
    (
        [(header::CONTENT_TYPE, "application/json")],
        doc.0.to_string(),
    )
        .into_response()
}

/// The OpenAPI document as the router serves it (made once, from the route table, when the
/// router is built: `router.rs`).
#[derive(Clone)]
pub struct Document(pub Arc<String>);

/// The server's limits.
#[utoipa::path(get, path = "/v1/limits", tag = "sessions",
    responses((status = 200, body = api::limits::Limits), Failures))]
pub async fn limits(State(s): State<AppState>, _c: Caller) -> Json<api::limits::Limits> {
    Json(*s.limits())
}

/// Creates a session from a map, a fleet and a configuration.
///
/// With an `Idempotency-Key` header, a retry of the same request (after a lost answer)
/// gets the session the first one created (`Idempotent-Replayed: true`), not a second one;
/// the same key with another request is refused (422).
#[utoipa::path(post, path = "/v1/sessions", tag = "sessions",
    params(("Idempotency-Key" = Option<String>, Header, min_length = 1, max_length = 255,
        pattern = "^[!-~]{1,255}$",
        description = "1 to 255 visible ASCII characters, unique per intended session")),
    request_body(content = api::CreateSession, example = json!({
        "map": {"kind": "rows", "rows": ["........", "...##...", "........"]},
        "agents": [
            {"id": "r1", "start": {"row": 0, "col": 0}, "goal": {"row": 2, "col": 7}},
            {"id": "r2", "start": {"row": 2, "col": 0}, "goal": {"row": 0, "col": 7}}
        ],
        "config": {"obs_radius": 1}
    })),
    responses((status = 201, body = api::SessionState,
        headers(("location" = String, description = "The session's URL"),
                ("idempotent-replayed" = String, description = "`true` on a retry's answer"))),
        Failures))]
pub async fn create_session(
    State(s): State<AppState>,
    c: Caller,
    headers: axum::http::HeaderMap,
    ApiJson(req): ApiJson<api::CreateSession>,
) -> Result<Response, ApiError> {
    let key = match headers.get("idempotency-key") {
        None => None,
        Some(v) => {
            let k = v.to_str().ok().filter(|k| {
                (1..=255).contains(&k.len()) && k.bytes().all(|b| b.is_ascii_graphic())
            });
            Some(
                k.map(str::to_string)
                    .ok_or_else(|| ApiError::Unprocessable {
                        detail: "Idempotency-Key must be 1 to 255 visible ASCII characters".into(),
                        field: Some("Idempotency-Key".into()),
                        agent: None,
                    })?,
            )
        }
    };
    let registry = s.registry.clone();
    let (state, replayed) = tokio::task::spawn_blocking(move || {
        let (h, replayed) = match registry.create_keyed(req, c.0, key)? {
            Created::New(h) => (h, false),
            Created::Replayed(h) => (h, true),
        };
        let st = h.read(|s| s.state())?;
        Ok::<_, ApiError>((st, replayed))
    })
    .await
    .map_err(|e| ApiError::Internal(format!("create task failed: {e}")))??;
    if !replayed {
        tracing::info!(session = %state.session.id, agents = state.agents.len(), "session created");
    }
    let location = format!("/v1/sessions/{}", state.session.id);
    Ok((
        StatusCode::CREATED,
        [
            (header::LOCATION, location),
            (
                header::HeaderName::from_static("idempotent-replayed"),
                replayed.to_string(),
            ),
        ],
        Json(state),
    )
        .into_response())
}

/// Lists the caller's sessions, oldest first.
#[utoipa::path(get, path = "/v1/sessions", tag = "sessions",
    params(api::ListParams),
    responses((status = 200, body = api::SessionList), Failures))]
pub async fn list_sessions(
    State(s): State<AppState>,
    c: Caller,
    q: Result<Query<api::ListParams>, axum::extract::rejection::QueryRejection>,
) -> Result<Json<api::SessionList>, ApiError> {
    let Query(q) = q.map_err(|e| ApiError::Unprocessable {
        detail: format!("query: {}", e.body_text()),
        field: None,
        agent: None,
    })?;
    let limit = q.limit.unwrap_or(50);
    if !(1..=200).contains(&limit) {
        return Err(ApiError::Unprocessable {
            detail: format!("limit must be in 1..=200, got {limit}"),
            field: Some("limit".into()),
            agent: None,
        });
    }
    let offset = q.offset.unwrap_or(0);
    if offset > 1_000_000_000 {
        return Err(ApiError::Unprocessable {
            detail: format!("offset must be in 0..=1000000000, got {offset}"),
            field: Some("offset".into()),
            agent: None,
        });
    }
    let all = s.registry.list(c.0.as_deref());
    let total = all.len() as u64;
    let page: Vec<_> = all
        .into_iter()
        .skip(offset.min(total) as usize)
        .take(limit as usize)
        .collect();
    let sessions = tokio::task::spawn_blocking(move || {
        page.iter()
            .filter_map(|h| h.read(|s| s.summary()).ok())
            .collect::<Vec<_>>()
    })
    .await
    .map_err(|e| ApiError::Internal(format!("list task failed: {e}")))?;
    Ok(Json(api::SessionList {
        sessions,
        total,
        offset,
        limit,
    }))
}

/// A session's state: its agents, positions, goals, modes and plans.
#[utoipa::path(get, path = "/v1/sessions/{id}", tag = "sessions",
    params(("id" = String, Path, description = "Session id (UUID)")),
    responses((status = 200, body = api::SessionState), Failures))]
pub async fn get_session(
    State(s): State<AppState>,
    c: Caller,
    Path(id): Path<String>,
) -> Result<Json<api::SessionState>, ApiError> {
    let h = s.session(&id, &c)?;
    Ok(Json(s.read(h, |s| s.state()).await?))
}

/// Deletes a session; its WebSocket subscribers get `session_closed`.
#[utoipa::path(delete, path = "/v1/sessions/{id}", tag = "sessions",
    params(("id" = String, Path, description = "Session id (UUID)")),
    responses((status = 204, description = "Deleted"), Failures))]
pub async fn delete_session(
    State(s): State<AppState>,
    c: Caller,
    Path(id): Path<String>,
) -> Result<StatusCode, ApiError> {
    let uuid = uuid::Uuid::parse_str(&id).map_err(|_| ApiError::no_session(&id))?;
    let registry = s.registry.clone();
    let owner = c.0.clone();
    let removed = tokio::task::spawn_blocking(move || registry.remove(uuid, owner.as_deref()))
        .await
        .map_err(|e| ApiError::Internal(format!("delete task failed: {e}")))?;
    match removed? {
        Some(_) => {
            tracing::info!(session = %id, "session deleted");
            Ok(StatusCode::NO_CONTENT)
        }
        None => Err(ApiError::no_session(&id)),
    }
}

/// One step: fuse the reports, plan every active agent, return the actions.
#[utoipa::path(post, path = "/v1/sessions/{id}/step", tag = "control",
    params(("id" = String, Path, description = "Session id (UUID)")),
    request_body = api::StepRequest,
    responses((status = 200, body = api::StepResponse), Failures))]
pub async fn step(
    State(s): State<AppState>,
    c: Caller,
    Path(id): Path<String>,
    ApiJson(req): ApiJson<api::StepRequest>,
) -> Result<Response, ApiError> {
    let h = s.session(&id, &c)?;
    let (r, _) = s.step(h, Some(req)).await?;
    // Written out from the answer the session keeps for a retry, not from a copy of it.
    let body = serde_json::to_vec(&*r)
        .map_err(|e| ApiError::Internal(format!("encoding the step answer: {e}")))?;
    Ok(([(header::CONTENT_TYPE, "application/json")], body).into_response())
}

/// Adds agents to a running session (all or none).
#[utoipa::path(post, path = "/v1/sessions/{id}/agents", tag = "fleet",
    params(("id" = String, Path, description = "Session id (UUID)")),
    request_body = api::AddAgents,
    responses((status = 200, body = api::ChangeAck), Failures))]
pub async fn add_agents(
    State(s): State<AppState>,
    c: Caller,
    Path(id): Path<String>,
    ApiJson(req): ApiJson<api::AddAgents>,
) -> Result<Json<api::ChangeAck>, ApiError> {
    let h = s.session(&id, &c)?;
    Ok(Json(s.on_handle(h, move |h| h.add_agents(req)).await?))
}

/// Removes an agent.
#[utoipa::path(delete, path = "/v1/sessions/{id}/agents/{agent}", tag = "fleet",
    params(("id" = String, Path, description = "Session id (UUID)"),
           ("agent" = String, Path, description = "Agent id")),
    responses((status = 200, body = api::ChangeAck), Failures))]
pub async fn remove_agent(
    State(s): State<AppState>,
    c: Caller,
    Path((id, agent)): Path<(String, String)>,
) -> Result<Json<api::ChangeAck>, ApiError> {
    let h = s.session(&id, &c)?;
    Ok(Json(s.on_handle(h, move |h| h.remove_agent(&agent)).await?))
}

/// Gives an agent a new goal (lifelong operation); a finished agent becomes active again.
#[utoipa::path(put, path = "/v1/sessions/{id}/agents/{agent}/goal", tag = "fleet",
    params(("id" = String, Path, description = "Session id (UUID)"),
           ("agent" = String, Path, description = "Agent id")),
    request_body = api::NewGoal,
    responses((status = 200, body = api::ChangeAck), Failures))]
pub async fn set_goal(
    State(s): State<AppState>,
    c: Caller,
    Path((id, agent)): Path<(String, String)>,
    ApiJson(req): ApiJson<api::NewGoal>,
) -> Result<Json<api::ChangeAck>, ApiError> {
    let h = s.session(&id, &c)?;
    Ok(Json(
        s.on_handle(h, move |h| h.set_goal(&agent, req.goal))
            .await?,
    ))
}

/// Reports cells blocked or freed (dynamic obstacles); plans repair incrementally.
#[utoipa::path(post, path = "/v1/sessions/{id}/cells", tag = "fleet",
    params(("id" = String, Path, description = "Session id (UUID)")),
    request_body = api::CellUpdates,
    responses((status = 200, body = api::ChangeAck), Failures))]
pub async fn update_cells(
    State(s): State<AppState>,
    c: Caller,
    Path(id): Path<String>,
    ApiJson(req): ApiJson<api::CellUpdates>,
) -> Result<Json<api::ChangeAck>, ApiError> {
    let h = s.session(&id, &c)?;
    Ok(Json(s.on_handle(h, move |h| h.update_cells(req)).await?))
}

/// Runs or pauses a simulated world.
#[utoipa::path(put, path = "/v1/sessions/{id}/clock", tag = "control",
    params(("id" = String, Path, description = "Session id (UUID)")),
    request_body = api::Clock,
    responses((status = 200, body = api::Clock), Failures))]
pub async fn set_clock(
    State(s): State<AppState>,
    c: Caller,
    Path(id): Path<String>,
    ApiJson(req): ApiJson<api::Clock>,
) -> Result<Json<api::Clock>, ApiError> {
    let h = s.session(&id, &c)?;
    Ok(Json(s.on_handle(h, move |h| h.set_clock(req)).await?))
}

/// The shared map: a snapshot, or the deltas after `since`.
#[utoipa::path(get, path = "/v1/sessions/{id}/map", tag = "sessions",
    params(("id" = String, Path, description = "Session id (UUID)"), api::MapParams),
    responses((status = 200, body = api::MapView), Failures))]
pub async fn get_map(
    State(s): State<AppState>,
    c: Caller,
    Path(id): Path<String>,
    q: Result<Query<api::MapParams>, axum::extract::rejection::QueryRejection>,
) -> Result<Json<api::MapView>, ApiError> {
    let Query(q) = q.map_err(|e| ApiError::Unprocessable {
        detail: format!("query: {}", e.body_text()),
        field: Some("since".into()),
        agent: None,
    })?;
    let h = s.session(&id, &c)?;
    Ok(Json(
        s.on_handle(h, move |h| {
            h.read(|s| {
                Ok(match q.since {
                    // Deltas older than the log holds: the whole map instead.
                    Some(v) => match s.deltas_since(v)? {
                        Some(d) => api::MapView::Deltas(d),
                        None => api::MapView::Snapshot(s.snapshot()),
                    },
                    None => api::MapView::Snapshot(s.snapshot()),
                })
            })?
        })
        .await?,
    ))
}

/// A session's counters: steps, arrivals, modes, shield, traffic, timing.
#[utoipa::path(get, path = "/v1/sessions/{id}/metrics", tag = "sessions",
    params(("id" = String, Path, description = "Session id (UUID)")),
    responses((status = 200, body = api::SessionMetrics), Failures))]
pub async fn session_metrics(
    State(s): State<AppState>,
    c: Caller,
    Path(id): Path<String>,
) -> Result<Json<api::SessionMetrics>, ApiError> {
    let h = s.session(&id, &c)?;
    Ok(Json(s.read(h, |s| s.metrics()).await?))
}

pub async fn not_found(uri: Uri) -> ApiError {
    ApiError::NotFound(format!("no route {}", uri.path()))
}

pub async fn method_not_allowed() -> Response {
    let p = api::Problem {
        kind: "urn:chs:method".into(),
        title: "Method not allowed".into(),
        status: 405,
        detail: "this route does not take that method".into(),
        field: None,
        agent: None,
    };
    super::error::problem_response(&p)
}

/// Timeouts and overload from the tower layers, as problems.
pub async fn overload(err: tower::BoxError) -> ApiError {
    if err.is::<tower::timeout::error::Elapsed>() {
        ApiError::Unavailable("the request took longer than the server's timeout".into())
    } else {
        ApiError::Internal(format!("middleware: {err}"))
    }
}

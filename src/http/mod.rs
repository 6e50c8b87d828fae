//! The HTTP layer: REST routes, the session WebSocket, the viewer page, OpenAPI, health
//! and metrics. Handlers only translate between HTTP and the session module: they find
//! the session, run one session method on a blocking thread, and turn errors into
//! problem documents.

pub mod error;
mod locate;
pub mod metrics;
pub mod openapi;
mod routes;
#[cfg(test)]
mod tests;
mod viewer;
mod ws;

use crate::session::registry::{Handle, Registry};
use crate::session::{Session, SessionError};
use axum::extract::{FromRequestParts, MatchedPath, Request, State};
use axum::http::request::Parts;
use axum::http::{header, HeaderName, HeaderValue, Method};
use axum::middleware::{self, Next};
use axum::response::Response;
use axum::routing::{get, post, put};
use axum::Router;
use chs_api as api;
use chs_api::limits::Limits;
use error::{ApiError, BodyLimit};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::time::{Duration, Instant};
use tower::ServiceBuilder;
use tower_http::compression::CompressionLayer;
use tower_http::cors::{AllowOrigin, CorsLayer};
use tower_http::request_id::{MakeRequestUuid, PropagateRequestIdLayer, SetRequestIdLayer};
use tower_http::trace::TraceLayer;

/// Everything the handlers share.
#[derive(Clone)]
pub struct AppState {
    pub registry: Arc<Registry>,
    pub metrics: Arc<metrics::Metrics>,
    /// Accepted bearer tokens; empty = authentication off.
    tokens: Arc<Vec<String>>,
    /// Set when shutdown begins: `/readyz` turns 503 so that load balancers drain us.
    pub draining: Arc<AtomicBool>,
    /// Turns true when shutdown begins; WebSocket tasks watch it and close their sockets.
    pub closing: tokio::sync::watch::Sender<bool>,
    pub model_name: Arc<String>,
    /// Origins (`scheme://host[:port]`) whose pages may call the API across origins and
    /// open its WebSocket; empty = same origin only.
    cors_origins: Arc<Vec<HeaderValue>>,
    /// Session work (steps, changes, reads) running at once in blocking threads. Exists
    /// because without a bound every waiting request got a thread of its own: a hundred
    /// fleets on two cores then time-sliced each other, and every step of every fleet was
    /// slow. Waiting requests queue here in arrival order (tokio's semaphore is fair).
    workers: Arc<tokio::sync::Semaphore>,
}

/// The default of [`AppState::with_workers`]: four per core, so that a worker waiting on the
/// disk (a commit's fsync) leaves the core to another one.
pub fn default_workers() -> usize {
    4 * std::thread::available_parallelism().map_or(1, |n| n.get())
}

impl AppState {
    pub fn new(registry: Arc<Registry>, tokens: Vec<String>, model_name: String) -> Self {
        AppState {
            registry,
            metrics: Arc::new(metrics::Metrics::default()),
            tokens: Arc::new(tokens),
            draining: Arc::new(AtomicBool::new(false)),
            closing: tokio::sync::watch::channel(false).0,
            model_name: Arc::new(model_name),
            cors_origins: Arc::new(Vec::new()),
            workers: Arc::new(tokio::sync::Semaphore::new(default_workers())),
        }
    }

    /// At most `n` (at least 1) session operations run at once; the others wait their turn.
    pub fn with_workers(mut self, n: usize) -> Self {
        self.workers = Arc::new(tokio::sync::Semaphore::new(n.max(1)));
        self
    }

    /// Lets pages of these origins call the API and open its WebSocket (CORS and the
    /// WebSocket's `Origin` check); without any, only same-origin pages can.
    pub fn with_cors_origins(mut self, origins: Vec<HeaderValue>) -> Self {
        self.cors_origins = Arc::new(origins);
        self
    }

    /// Whether a WebSocket handshake's `Origin` may open a socket: none (not a browser),
    /// the server's own origin (its `Host`), or one of the allow-list.
    pub(crate) fn origin_allowed(
        &self,
        origin: Option<&HeaderValue>,
        host: Option<&HeaderValue>,
    ) -> bool {
        let Some(origin) = origin else {
            return true;
        };
        if self.cors_origins.iter().any(|o| o == origin) {
            return true;
        }
        let (Ok(origin), Some(Ok(host))) = (origin.to_str(), host.map(|h| h.to_str())) else {
            return false;
        };
        origin
            .strip_prefix("http://")
            .or_else(|| origin.strip_prefix("https://"))
            == Some(host)
    }

    pub fn limits(&self) -> &Limits {
        &self.registry.limits
    }

    /// The session `id` for `caller`, or 404 (also for another tenant's session).
    fn session(&self, id: &str, caller: &Caller) -> Result<Arc<Handle>, ApiError> {
        let uuid = uuid::Uuid::parse_str(id).map_err(|_| ApiError::no_session(id))?;
        self.registry
            .get(uuid, caller.0.as_deref())
            .ok_or_else(|| ApiError::no_session(id))
    }

    /// Runs `f` on the session's handle in a blocking thread (sessions step in parallel;
    /// the async runtime never waits on a lock, on planning or on the store).
    async fn on_handle<T, F>(&self, h: Arc<Handle>, f: F) -> Result<T, ApiError>
    where
        T: Send + 'static,
        F: FnOnce(&Handle) -> Result<T, SessionError> + Send + 'static,
    {
        let id = h.id;
        let permit = self
            .workers
            .clone()
            .acquire_owned()
            .await
            .map_err(|e| ApiError::Internal(format!("session {id}: workers closed: {e}")))?;
        tokio::task::spawn_blocking(move || {
            let _permit = permit;
            if h.is_closed() {
                return Err(ApiError::no_session(&h.id.to_string()));
            }
            f(&h).map_err(ApiError::from)
        })
        .await
        .map_err(|e| ApiError::Internal(format!("session {id}: task failed: {e}")))?
    }

    /// Reads the session in a blocking thread.
    async fn read<T, F>(&self, h: Arc<Handle>, f: F) -> Result<T, ApiError>
    where
        T: Send + 'static,
        F: FnOnce(&Session) -> T + Send + 'static,
    {
        self.on_handle(h, move |h| h.read(f)).await
    }

    /// One step of a session, with the server's step metrics. The flag is false when the
    /// response was a retry's cached answer (nothing was stepped).
    pub async fn step(
        &self,
        h: Arc<Handle>,
        req: Option<api::StepRequest>,
    ) -> Result<(Arc<api::StepResponse>, bool), ApiError> {
        let metrics = self.metrics.clone();
        let registry = self.registry.clone();
        self.on_handle(h, move |h| {
            let (r, fresh, cost) = h.step(req)?;
            if fresh {
                metrics.step_seconds.observe(cost.seconds);
                registry.steps.fetch_add(1, Ordering::Relaxed);
                metrics
                    .inference_us
                    .fetch_add((cost.inference_ms * 1e3) as u64, Ordering::Relaxed);
                if let Some(b) = &r.budget {
                    metrics.record_budget(b);
                }
                let driven = r
                    .actions
                    .iter()
                    .filter(|a| a.reason == api::Reason::Stall)
                    .count();
                metrics.record_fallback(cost.fallback_searches, driven as u64);
            }
            Ok((r, fresh))
        })
        .await
    }
}

/// The caller: the key (SHA-256) of its bearer token, `None` when authentication is off.
/// With tokens configured, a request without a valid one is refused with 401 before any
/// handler runs. Tokens themselves are never logged or stored.
pub struct Caller(pub Option<String>);

impl FromRequestParts<AppState> for Caller {
    type Rejection = ApiError;

    async fn from_request_parts(parts: &mut Parts, state: &AppState) -> Result<Self, ApiError> {
        if state.tokens.is_empty() {
            return Ok(Caller(None));
        }
        let header = parts
            .headers
            .get(axum::http::header::AUTHORIZATION)
            .and_then(|v| v.to_str().ok());
        // Browsers cannot set headers on a WebSocket: the viewer passes `?token=` on the
        // handshake, and only there (a token in a REST URL ends up in logs and histories):
        // a GET of exactly `/v1/sessions/{id}/ws`, the value percent-decoded.
        let websocket = parts.method == axum::http::Method::GET && is_ws_path(parts.uri.path());
        let query = parts.uri.query().filter(|_| websocket).and_then(|q| {
            q.split('&')
                .find_map(|kv| kv.strip_prefix("token="))
                .and_then(percent_decoded)
        });
        let token = header
            .and_then(|h| h.strip_prefix("Bearer ").map(|t| t.trim().to_string()))
            .or(query);
        match token {
            Some(t) if state.tokens.iter().any(|k| constant_time_eq(k, &t)) => {
                Ok(Caller(Some(crate::session::store::owner_key(&t))))
            }
            _ => Err(ApiError::Unauthorized),
        }
    }
}

/// Whether `path` is a session's WebSocket route, `/v1/sessions/{id}/ws`.
fn is_ws_path(path: &str) -> bool {
    path.strip_prefix("/v1/sessions/")
        .and_then(|rest| rest.strip_suffix("/ws"))
        .is_some_and(|id| !id.is_empty() && !id.contains('/'))
}

/// A query value with its `%XX` escapes (and `+` for a space) decoded; `None` when an
/// escape is malformed or the result is not UTF-8.
fn percent_decoded(v: &str) -> Option<String> {
    let b = v.as_bytes();
    let mut out = Vec::with_capacity(b.len());
    let mut i = 0;
    while i < b.len() {
        match b[i] {
            b'%' => {
                let hex = v.get(i + 1..i + 3)?;
                out.push(u8::from_str_radix(hex, 16).ok()?);
                i += 3;
            }
            b'+' => {
                out.push(b' ');
                i += 1;
            }
            c => {
                out.push(c);
                i += 1;
            }
        }
    }
    String::from_utf8(out).ok()
}

/// A request method as a metrics label: the standard ones by name, anything else
/// `other`, so that invented methods cannot grow the label set without bound.
fn method_label(m: &axum::http::Method) -> &'static str {
    use axum::http::Method as M;
    match *m {
        M::GET => "GET",
        M::POST => "POST",
        M::PUT => "PUT",
        M::DELETE => "DELETE",
        M::PATCH => "PATCH",
        M::HEAD => "HEAD",
        M::OPTIONS => "OPTIONS",
        _ => "other",
    }
}

fn constant_time_eq(a: &str, b: &str) -> bool {
    a.len() == b.len()
        && a.bytes()
            .zip(b.bytes())
            .fold(0u8, |acc, (x, y)| acc | (x ^ y))
            == 0
}

/// Request counts and latencies by route template.
async fn track(State(state): State<AppState>, req: Request, next: Next) -> Response {
    let route = req
        .extensions()
        .get::<MatchedPath>()
        .map(|p| p.as_str().to_string())
        .unwrap_or_else(|| "unmatched".into());
    let method = method_label(req.method());
    let t = Instant::now();
    let mut req = req;
    req.extensions_mut().insert(BodyLimit(
        state.limits().max_body_bytes,
        state.limits().header_timeout_ms,
    ));
    let res = next.run(req).await;
    state.metrics.record(
        method,
        &route,
        res.status().as_u16(),
        t.elapsed().as_secs_f64(),
    );
    res
}

/// The application: every route and every layer.
pub fn router(state: AppState) -> Router {
    let limits = *state.limits();
    let request_id = HeaderName::from_static("x-request-id");
    let api = Router::new()
        .route("/v1/limits", get(routes::limits))
        .route(
            "/v1/sessions",
            post(routes::create_session).get(routes::list_sessions),
        )
        .route(
            "/v1/sessions/{id}",
            get(routes::get_session).delete(routes::delete_session),
        )
        .route("/v1/sessions/{id}/step", post(routes::step))
        .route("/v1/sessions/{id}/agents", post(routes::add_agents))
        .route(
            "/v1/sessions/{id}/agents/{agent}",
            axum::routing::delete(routes::remove_agent),
        )
        .route(
            "/v1/sessions/{id}/agents/{agent}/goal",
            put(routes::set_goal),
        )
        .route("/v1/sessions/{id}/cells", post(routes::update_cells))
        .route("/v1/sessions/{id}/clock", put(routes::set_clock))
        .route("/v1/sessions/{id}/map", get(routes::get_map))
        .route("/v1/sessions/{id}/metrics", get(routes::session_metrics))
        .layer(
            ServiceBuilder::new()
                .layer(axum::error_handling::HandleErrorLayer::new(
                    routes::overload,
                ))
                .timeout(Duration::from_millis(limits.request_timeout_ms))
                .concurrency_limit(limits.max_concurrency as usize),
        );
    Router::new()
        .merge(api)
        // The socket lives long: outside the timeout and the concurrency limit.
        .route("/v1/sessions/{id}/ws", get(ws::upgrade))
        .route("/healthz", get(routes::healthz))
        .route("/readyz", get(routes::readyz))
        .route("/metrics", get(routes::prometheus))
        .route("/openapi.json", get(routes::openapi_json))
        .route("/", get(viewer::index))
        .route("/sessions/{id}", get(viewer::index))
        .route("/assets/{file}", get(viewer::asset))
        .fallback(routes::not_found)
        .method_not_allowed_fallback(routes::method_not_allowed)
        // Sessions held by other nodes, or to take over (a shared store only).
        .layer(middleware::from_fn_with_state(state.clone(), locate::locate))
        .layer(middleware::from_fn_with_state(state.clone(), track))
        .layer(axum::extract::DefaultBodyLimit::max(limits.max_body_bytes as usize))
        .layer(
            ServiceBuilder::new()
                .layer(SetRequestIdLayer::new(request_id.clone(), MakeRequestUuid))
                .layer(
                    TraceLayer::new_for_http().make_span_with(|req: &Request| {
                        let id = req
                            .headers()
                            .get("x-request-id")
                            .and_then(|v| v.to_str().ok())
                            .unwrap_or("-");
                        // The path only: query strings may carry a token.
                        tracing::info_span!("request", method = %req.method(), path = %req.uri().path(), request_id = %id)
                    }),
                )
                .layer(PropagateRequestIdLayer::new(request_id))
                .layer(CompressionLayer::new())
                .layer(
                    CorsLayer::new()
                        .allow_origin(AllowOrigin::list(state.cors_origins.iter().cloned()))
                        .allow_methods([Method::GET, Method::POST, Method::PUT, Method::DELETE])
                        .allow_headers([
                            header::AUTHORIZATION,
                            header::CONTENT_TYPE,
                            HeaderName::from_static("idempotency-key"),
                        ]),
                ),
        )
        .with_state(state)
}

/// How long shutdown waits for in-flight requests before it gives up on them.
pub const SHUTDOWN_GRACE: Duration = Duration::from_secs(25);

/// Serves the application on `listener` until `shutdown` resolves; then stops accepting,
/// turns `/readyz` to 503, closes the WebSockets, lets in-flight requests (and the steps
/// they run) finish, and returns.
///
/// Our own accept loop rather than `axum::serve`: hyper's header-read timeout needs a timer,
/// and without it a client that sends its headers slowly holds a connection forever.
pub async fn serve(
    listener: tokio::net::TcpListener,
    state: AppState,
    shutdown: impl std::future::Future<Output = ()> + Send + 'static,
) -> std::io::Result<()> {
    use hyper_util::rt::{TokioExecutor, TokioIo, TokioTimer};
    use hyper_util::server::conn::auto::Builder;
    use tower::ServiceExt;
    let header_timeout = Duration::from_millis(state.limits().header_timeout_ms);
    let draining = state.draining.clone();
    let closing = state.closing.clone();
    let app = router(state);
    let graceful = hyper_util::server::graceful::GracefulShutdown::new();
    let mut shutdown = std::pin::pin!(shutdown);
    loop {
        let (stream, _peer) = tokio::select! {
            accepted = listener.accept() => match accepted {
                Ok(c) => c,
                Err(e) => {
                    // Out of file descriptors and the like: back off, keep serving.
                    tracing::warn!(error = %e, "accept failed");
                    tokio::time::sleep(Duration::from_millis(50)).await;
                    continue;
                }
            },
            _ = &mut shutdown => break,
        };
        let _ = stream.set_nodelay(true);
        let svc = app
            .clone()
            .map_request(|req: axum::http::Request<hyper::body::Incoming>| {
                req.map(axum::body::Body::new)
            });
        let svc = hyper_util::service::TowerToHyperService::new(svc);
        let mut builder = Builder::new(TokioExecutor::new());
        builder
            .http1()
            .timer(TokioTimer::new())
            .header_read_timeout(header_timeout);
        builder
            .http2()
            .timer(TokioTimer::new())
            .enable_connect_protocol();
        let conn = builder
            .serve_connection_with_upgrades(TokioIo::new(stream), svc)
            .into_owned();
        let conn = graceful.watch(conn);
        tokio::spawn(async move {
            if let Err(e) = conn.await {
                tracing::debug!(error = %e, "connection ended with an error");
            }
        });
    }
    drop(listener);
    draining.store(true, Ordering::Release);
    closing.send_replace(true);
    tracing::info!("shutting down: finishing in-flight requests");
    tokio::select! {
        _ = graceful.shutdown() => {}
        _ = tokio::time::sleep(SHUTDOWN_GRACE) => {
            tracing::warn!("shutdown grace period over; dropping the connections left");
        }
    }
    Ok(())
}

/// Resolves on SIGINT or SIGTERM.
pub async fn shutdown_signal() {
    let ctrl_c = async {
        let _ = tokio::signal::ctrl_c().await;
    };
    #[cfg(unix)]
    let term = async {
        match tokio::signal::unix::signal(tokio::signal::unix::SignalKind::terminate()) {
            Ok(mut s) => {
                s.recv().await;
            }
            Err(_) => std::future::pending::<()>().await,
        }
    };
    #[cfg(not(unix))]
    let term = std::future::pending::<()>();
    tokio::select! {
        _ = ctrl_c => {}
        _ = term => {}
    }
}

/// The demo session of `chs serve --demo`: a 32 x 32 random floor (20 % obstacles), 32
/// robots exploring it, lifelong (a new goal at each arrival), five steps a second.
pub fn demo_session() -> api::CreateSession {
    api::CreateSession {
        name: Some("demo: 32 robots exploring a 32 x 32 floor".into()),
        world: api::World::Simulated,
        map: api::MapSource::Generate(api::GeneratorSpec {
            generator: api::Generator::Random,
            width: 32,
            height: 32,
            density: 0.2,
            seed: 7,
        }),
        agents: Vec::new(),
        random_agents: Some(api::RandomFleet { count: 32, seed: 7 }),
        config: api::SessionConfig {
            on_target: api::OnTarget::Restart,
            step_interval_ms: Some(200),
            max_steps: Some(0),
            ..Default::default()
        },
    }
}

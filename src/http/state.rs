//! What every handler shares: [`AppState`] (the registry, the metrics, the tokens, the
//! shutdown flags, the CORS origins and the bounded pool of session workers), and how a
//! handler runs session work on it (a blocking thread, one worker's permit, the session's
//! errors turned into problems).
//!
//! Exists apart from the router so that the handlers, the WebSocket and the middleware
//! depend on it, and not on the file that lists them.

use super::error::ApiError;
use super::metrics;
use crate::session::registry::{Handle, Registry};
use crate::session::{Session, SessionError};
use axum::http::HeaderValue;
use chs_api as api;
use chs_api::limits::Limits;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;

/// Everything the handlers share.
#[derive(Clone)]
pub struct AppState {
    pub registry: Arc<Registry>,
    pub metrics: Arc<metrics::Metrics>,
    /// Accepted bearer tokens; empty = authentication off.
    pub(super) tokens: Arc<Vec<String>>,
    /// Set when shutdown begins: `/readyz` turns 503 so that load balancers drain us.
    pub draining: Arc<AtomicBool>,
    /// Turns true when shutdown begins; WebSocket tasks watch it and close their sockets.
    pub closing: tokio::sync::watch::Sender<bool>,
    pub model_name: Arc<String>,
    /// Origins (`scheme://host[:port]`) whose pages may call the API across origins and
    /// open its WebSocket; empty = same origin only.
    pub(super) cors_origins: Arc<Vec<HeaderValue>>,
    /// Session work (steps, changes, reads) running at once in blocking threads. Exists
    /// because without a bound every waiting request got a thread of its own: a hundred
    /// fleets on two cores then time-sliced each other, and every step of every fleet was
    /// slow. Waiting requests queue here in arrival order (tokio's semaphore is fair).
    workers: Arc<tokio::sync::Semaphore>,
    /// WebSockets open at once (`max_websockets`): a socket holds a permit for its life.
    pub(super) websockets: Arc<tokio::sync::Semaphore>,
}

fn registry_limits_websockets(r: &Registry) -> usize {
    usize::try_from(r.limits.max_websockets)
        .unwrap_or(usize::MAX)
        .min(tokio::sync::Semaphore::MAX_PERMITS)
}

/// The default of [`AppState::with_workers`]: four per core, so that a worker waiting on the
/// disk (a commit's fsync) leaves the core to another one.
pub fn default_workers() -> usize {
    4 * std::thread::available_parallelism().map_or(1, |n| n.get())
}

impl AppState {
    pub fn new(registry: Arc<Registry>, tokens: Vec<String>, model_name: String) -> Self {
        AppState {
            metrics: Arc::new(metrics::Metrics::default()),
            tokens: Arc::new(tokens),
            draining: Arc::new(AtomicBool::new(false)),
            closing: tokio::sync::watch::channel(false).0,
            model_name: Arc::new(model_name),
            cors_origins: Arc::new(Vec::new()),
            workers: Arc::new(tokio::sync::Semaphore::new(default_workers())),
            websockets: Arc::new(tokio::sync::Semaphore::new(registry_limits_websockets(
                &registry,
            ))),
            registry,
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

    /// Runs `f` on the session's handle in a blocking thread (sessions step in parallel;
    /// the async runtime never waits on a lock, on planning or on the store).
    pub(super) async fn on_handle<T, F>(&self, h: Arc<Handle>, f: F) -> Result<T, ApiError>
    where
        T: Send + 'static,
        F: FnOnce(&Handle) -> Result<T, SessionError> + Send + 'static,
    {
        let id = h.id;
        // This session's turn first, a worker after: requests waiting for one session
        // hold no worker that another session could use.
        let turn = h
            .turn
            .clone()
            .acquire_owned()
            .await
            .map_err(|e| ApiError::Internal(format!("session {id}: turn closed: {e}")))?;
        let permit = self
            .workers
            .clone()
            .acquire_owned()
            .await
            .map_err(|e| ApiError::Internal(format!("session {id}: workers closed: {e}")))?;
        tokio::task::spawn_blocking(move || {
            let _held = (turn, permit);
            if h.is_closed() {
                return Err(ApiError::no_session(&h.id.to_string()));
            }
            f(&h).map_err(ApiError::from)
        })
        .await
        .map_err(|e| ApiError::Internal(format!("session {id}: task failed: {e}")))?
    }

    /// Reads the session in a blocking thread.
    pub(super) async fn read<T, F>(&self, h: Arc<Handle>, f: F) -> Result<T, ApiError>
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

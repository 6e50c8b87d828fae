//! The application as one axum router: the route table (`table.rs`) with the layers every
//! request goes through (the session locator, request metrics, the body limit, request
//! ids, tracing, compression, CORS), the fallbacks for unknown routes and methods, and the
//! OpenAPI document served at `/openapi.json`, made from the same table.
//!
//! Exists apart from the table so that the table is a list of routes only, and apart from
//! the accept loop (`server.rs`) so that tests drive this router with `oneshot`.

use super::error::BodyLimit;
use super::state::AppState;
use super::table::table;
use super::{locate, openapi, routes};
use axum::extract::{MatchedPath, Request, State};
use axum::http::{header, HeaderName, Method};
use axum::middleware::{self, Next};
use axum::response::Response;
use axum::{Extension, Router};
use std::sync::Arc;
use std::time::Instant;
use tower::ServiceBuilder;
use tower_http::compression::CompressionLayer;
use tower_http::cors::{AllowOrigin, CorsLayer};
use tower_http::request_id::{MakeRequestUuid, PropagateRequestIdLayer, SetRequestIdLayer};
use tower_http::trace::TraceLayer;

/// The application: every route and every layer.
pub fn router(state: AppState) -> Router {
    let limits = *state.limits();
    let request_id = HeaderName::from_static("x-request-id");
    let (app, paths) = table(&limits).split_for_parts();
    let document = routes::Document(Arc::new(openapi::with_paths(paths)));
    app
        .fallback(routes::not_found)
        .method_not_allowed_fallback(routes::method_not_allowed)
        .layer(Extension(document))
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

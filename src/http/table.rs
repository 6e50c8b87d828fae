//! The route table: every route the server answers, declared once.
//!
//! Exists so that a route is written in one place: its handler, with the `#[utoipa::path]`
//! attribute that names its method and path (in `routes.rs` or `ws.rs`), and its line here.
//! Both the axum router (`router.rs`) and the OpenAPI document's paths (`openapi.rs`) are
//! made from [`table`] (`utoipa-axum`'s `routes!` takes the method and the path from the
//! attribute), so they cannot disagree. The viewer's pages are the only routes declared
//! without `routes!` ([`pages`]): they are served to browsers, not part of the API, and
//! stay out of the document.

use super::state::AppState;
use super::{routes, viewer, ws};
use axum::routing::{get, MethodRouter};
use chs_api::limits::Limits;
use std::time::Duration;
use tower::ServiceBuilder;
use utoipa_axum::router::OpenApiRouter;
use utoipa_axum::routes;

/// Every route with the layers of its group: the session routes under the request timeout
/// and the concurrency limit, the WebSocket, health, metrics, this document and the viewer
/// outside them. `limits` sets the timeout and the limit (the paths do not depend on it).
pub(super) fn table(limits: &Limits) -> OpenApiRouter<AppState> {
    let api = OpenApiRouter::new()
        .routes(routes!(routes::limits))
        .routes(routes!(routes::create_session, routes::list_sessions))
        .routes(routes!(routes::get_session, routes::delete_session))
        .routes(routes!(routes::step))
        .routes(routes!(routes::add_agents))
        .routes(routes!(routes::remove_agent))
        .routes(routes!(routes::set_goal))
        .routes(routes!(routes::update_cells))
        .routes(routes!(routes::set_clock))
        .routes(routes!(routes::get_map))
        .routes(routes!(routes::session_metrics))
        .layer(
            ServiceBuilder::new()
                .layer(axum::error_handling::HandleErrorLayer::new(
                    routes::overload,
                ))
                .timeout(Duration::from_millis(limits.request_timeout_ms))
                .concurrency_limit(limits.max_concurrency as usize),
        );
    let mut all = OpenApiRouter::new()
        .merge(api)
        // The socket lives long: outside the timeout and the concurrency limit.
        .routes(routes!(ws::upgrade))
        .routes(routes!(routes::healthz))
        .routes(routes!(routes::readyz))
        .routes(routes!(routes::prometheus))
        .routes(routes!(routes::openapi_json));
    for (path, page) in pages() {
        all = all.route(path, page);
    }
    all
}

/// The viewer's routes: its page (at `/` and at a session's `/sessions/{id}`) and its
/// assets. Served for browsers (HTML, JavaScript, CSS), not part of the API: not in the
/// OpenAPI document, which describes what clients call.
pub(super) fn pages() -> [(&'static str, MethodRouter<AppState>); 3] {
    [
        ("/", get(viewer::index)),
        ("/sessions/{id}", get(viewer::index)),
        ("/assets/{file}", get(viewer::asset)),
    ]
}

//! The live fleet viewer: one page and its assets, embedded in the binary so that it works
//! offline (no CDN, no remote font). The page talks to the same REST API and WebSocket as
//! any client.

use axum::extract::Path;
use axum::http::header;
use axum::response::{IntoResponse, Response};

const INDEX: &str = include_str!("assets/index.html");
const JS: &str = include_str!("assets/viewer.js");
const CSS: &str = include_str!("assets/viewer.css");

/// `/` and `/sessions/{id}`: the page (it reads the session id from the URL).
pub async fn index() -> Response {
    (
        [
            (header::CONTENT_TYPE, "text/html; charset=utf-8"),
            (header::CACHE_CONTROL, "no-cache"),
        ],
        INDEX,
    )
        .into_response()
}

/// `/assets/{file}`.
pub async fn asset(Path(file): Path<String>) -> Response {
    let (ty, body) = match file.as_str() {
        "viewer.js" => ("text/javascript; charset=utf-8", JS),
        "viewer.css" => ("text/css; charset=utf-8", CSS),
        _ => return super::error::ApiError::NotFound(format!("no asset {file}")).into_response(),
    };
    (
        [
            (header::CONTENT_TYPE, ty),
            (header::CACHE_CONTROL, "no-cache"),
        ],
        body,
    )
        .into_response()
}

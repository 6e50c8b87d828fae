//! Who is asking: the [`Caller`], authenticated by a bearer token (or, on the WebSocket's
//! handshake only, `?token=`), and the sessions it may see (its own: another tenant's
//! session reads as absent).
//!
//! Exists apart from the shared state so that the state names no caller, and the routes
//! and the middleware that need one find it here.

use super::error::ApiError;
use super::state::AppState;
use crate::session::registry::Handle;
use axum::extract::FromRequestParts;
use axum::http::request::Parts;
use std::sync::Arc;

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

fn constant_time_eq(a: &str, b: &str) -> bool {
    a.len() == b.len()
        && a.bytes()
            .zip(b.bytes())
            .fold(0u8, |acc, (x, y)| acc | (x ^ y))
            == 0
}

impl AppState {
    /// The session `id` for `caller`, or 404 (also for another tenant's session).
    pub(super) fn session(&self, id: &str, caller: &Caller) -> Result<Arc<Handle>, ApiError> {
        let uuid = uuid::Uuid::parse_str(id).map_err(|_| ApiError::no_session(id))?;
        self.registry
            .get(uuid, caller.0.as_deref())
            .ok_or_else(|| ApiError::no_session(id))
    }
}

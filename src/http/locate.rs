//! Requests for sessions this node does not hold, when several nodes share the store.
//!
//! Exists so that the handlers stay what they are on one node (find the session here or
//! answer 404): before a request on `/v1/sessions/{id}/...` reaches them, this layer asks
//! the registry where the session is ([`Registry::locate`]). A session whose lease expired
//! (its node died) is taken over and recovered here, and the request goes on to the
//! handler; one held by another node with a fresh lease is answered `307 Temporary
//! Redirect` to the same path on that node's advertised address (the method and body are
//! kept by a 307); an unknown one goes on to the handler, which answers 404. The caller is
//! authenticated first, so that nobody without a token makes a node take a session over,
//! and another tenant's session is unknown to it: neither taken over nor redirected (its
//! owner is read from the store first), so a tenant can neither move nor find it.
//! A node whose leases lapsed answers 503 on every session route until it renews.
//!
//! [`Registry::locate`]: crate::session::registry::Registry::locate

use super::auth::Caller;
use super::error::ApiError;
use super::state::AppState;
use crate::session::registry::Whereabouts;
use axum::extract::{FromRequestParts, Request, State};
use axum::http::{header, HeaderValue, StatusCode};
use axum::middleware::Next;
use axum::response::{IntoResponse, Response};

/// The session id of a `/v1/sessions/{id}` route (`None` for every other path).
pub fn session_of(path: &str) -> Option<uuid::Uuid> {
    let rest = path.strip_prefix("/v1/sessions/")?;
    let id = rest.split('/').next()?;
    uuid::Uuid::parse_str(id).ok()
}

/// The middleware (see the module's doc).
pub async fn locate(State(state): State<AppState>, req: Request, next: Next) -> Response {
    let Some(id) = session_of(req.uri().path()).filter(|_| state.registry.shared()) else {
        return next.run(req).await;
    };
    let (mut parts, body) = req.into_parts();
    let caller = match Caller::from_request_parts(&mut parts, &state).await {
        Ok(c) => c.0,
        Err(e) => return e.into_response(),
    };
    let req = Request::from_parts(parts, body);
    if !state.registry.serving() {
        return ApiError::Unavailable(
            "this node could not renew its leases in time and serves no session until it \
             does; send the request again (to another node)"
                .into(),
        )
        .into_response();
    }
    if state.registry.holds(id) {
        return next.run(req).await;
    }
    let registry = state.registry.clone();
    let found = tokio::task::spawn_blocking(move || registry.locate(id, caller.as_deref())).await;
    match found {
        Ok(Ok(Whereabouts::Here | Whereabouts::Unknown)) => next.run(req).await,
        Ok(Ok(Whereabouts::Elsewhere {
            node,
            address: Some(address),
        })) => {
            let target = req
                .uri()
                .path_and_query()
                .map_or(req.uri().path(), |p| p.as_str());
            redirect(&format!("{address}{target}"), &node, id)
        }
        Ok(Ok(Whereabouts::Elsewhere {
            node,
            address: None,
        })) => ApiError::Unavailable(format!(
            "session {id} is held by node {node}, which advertises no address to redirect \
             to (start it with --advertise); send the request to that node"
        ))
        .into_response(),
        Ok(Err(why)) => ApiError::Unavailable(why.to_string()).into_response(),
        Err(e) => ApiError::Internal(format!("locating session {id} failed: {e}")).into_response(),
    }
}

/// `307` to `location`, with a problem document saying where the session is.
fn redirect(location: &str, node: &str, id: uuid::Uuid) -> Response {
    let Ok(value) = HeaderValue::from_str(location) else {
        return ApiError::Internal(format!("node {node} advertises a bad address: {location}"))
            .into_response();
    };
    let p = chs_api::Problem {
        kind: "urn:chs:moved".into(),
        title: "Held by another node".into(),
        status: 307,
        detail: format!("session {id} is held by node {node}: {location}"),
        field: None,
        agent: None,
    };
    let mut r = super::error::problem_response(&p);
    *r.status_mut() = StatusCode::TEMPORARY_REDIRECT;
    r.headers_mut().insert(header::LOCATION, value);
    r
}

#[cfg(test)]
mod tests {
    use super::session_of;

    #[test]
    fn only_session_routes_name_a_session() {
        let id = "7f3c1f9e-0a4b-4a8e-9a53-2f6f1b1e2c3d";
        assert_eq!(
            session_of(&format!("/v1/sessions/{id}/step")).map(|u| u.to_string()),
            Some(id.to_string())
        );
        assert!(session_of(&format!("/v1/sessions/{id}")).is_some());
        assert!(session_of("/v1/sessions").is_none());
        assert!(session_of("/v1/sessions/not-a-uuid/step").is_none());
        assert!(session_of(&format!("/sessions/{id}")).is_none());
    }
}

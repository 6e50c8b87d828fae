//! The one error type of the HTTP layer, rendered as `application/problem+json`
//! (RFC 9457). Internal errors are logged with their detail and answered with a generic
//! message: nothing of the server's insides leaks to clients.

use crate::session::registry::CreateError;
use crate::session::SessionError;
use axum::extract::{FromRequest, Request};
use axum::http::{header, HeaderValue, StatusCode};
use axum::response::{IntoResponse, Response};
use chs_api::Problem;
use serde::de::DeserializeOwned;

/// Everything a handler can fail with.
#[derive(Debug, thiserror::Error)]
pub enum ApiError {
    #[error("{detail}")]
    BadRequest {
        detail: String,
        field: Option<String>,
    },
    #[error("{detail}")]
    Unprocessable {
        detail: String,
        field: Option<String>,
        agent: Option<String>,
    },
    #[error("{0}")]
    Limit(String, Option<String>),
    #[error("{0}")]
    NotFound(String),
    #[error("{0}")]
    Conflict(String),
    #[error("the request body is larger than {0} bytes")]
    TooLarge(u64),
    #[error("{0}")]
    UnsupportedMedia(String),
    #[error("{0}")]
    TooMany(String),
    #[error("a bearer token is required (Authorization: Bearer <token>)")]
    Unauthorized,
    /// A browser page of an origin the server does not trust.
    #[error("{0}")]
    Forbidden(String),
    #[error("the request body did not arrive within {0} ms")]
    BodyTimeout(u64),
    #[error("{0}")]
    Unavailable(String),
    /// Logged, never shown.
    #[error("internal error")]
    Internal(String),
}

impl ApiError {
    pub fn no_session(id: &str) -> ApiError {
        ApiError::NotFound(format!("no session {id}"))
    }
}

impl From<SessionError> for ApiError {
    fn from(e: SessionError) -> Self {
        match e {
            SessionError::Invalid {
                field,
                agent,
                detail,
            } => ApiError::Unprocessable {
                detail,
                field,
                agent,
            },
            SessionError::Limit { field, detail } => ApiError::Limit(detail, Some(field)),
            SessionError::Conflict { detail } => ApiError::Conflict(detail),
            SessionError::NotFound { detail } => ApiError::NotFound(detail),
            SessionError::Internal(d) => ApiError::Internal(d),
            SessionError::Policy(e) => ApiError::Internal(e.to_string()),
            SessionError::Unavailable(d) => {
                tracing::error!(detail = %d, "storage failed");
                ApiError::Unavailable(
                    "the change could not be stored and was not acknowledged; the session \
                     refuses changes until the server restarts"
                        .into(),
                )
            }
        }
    }
}

impl From<CreateError> for ApiError {
    fn from(e: CreateError) -> Self {
        match e {
            CreateError::Full(_) => ApiError::TooMany(e.to_string()),
            CreateError::Session(s) => s.into(),
        }
    }
}

impl ApiError {
    /// The problem document of this error.
    pub fn problem(&self) -> Problem {
        let (status, kind, title) = match self {
            ApiError::BadRequest { .. } => (400, "urn:chs:malformed", "Malformed request"),
            ApiError::Unprocessable { .. } => (422, "urn:chs:invalid", "Invalid request"),
            ApiError::Limit(..) => (422, "urn:chs:limit", "Beyond a limit of this server"),
            ApiError::NotFound(_) => (404, "urn:chs:not-found", "Not found"),
            ApiError::Conflict(_) => (409, "urn:chs:conflict", "Conflict"),
            ApiError::TooLarge(_) => (413, "urn:chs:too-large", "Request body too large"),
            ApiError::UnsupportedMedia(_) => (415, "urn:chs:media-type", "Unsupported media type"),
            ApiError::TooMany(_) => (429, "urn:chs:too-many", "Too many sessions"),
            ApiError::Unauthorized => (401, "urn:chs:unauthorized", "Unauthorized"),
            ApiError::Forbidden(_) => (403, "urn:chs:forbidden", "Forbidden"),
            ApiError::BodyTimeout(_) => (408, "urn:chs:timeout", "Request timeout"),
            ApiError::Unavailable(_) => (503, "urn:chs:unavailable", "Unavailable"),
            ApiError::Internal(_) => (500, "urn:chs:internal", "Internal error"),
        };
        let (field, agent) = match self {
            ApiError::BadRequest { field, .. } => (field.clone(), None),
            ApiError::Unprocessable { field, agent, .. } => (field.clone(), agent.clone()),
            ApiError::Limit(_, field) => (field.clone(), None),
            _ => (None, None),
        };
        Problem {
            kind: kind.into(),
            title: title.into(),
            status,
            detail: match self {
                ApiError::Internal(_) => {
                    "the server failed to handle this request; it has been logged".into()
                }
                other => other.to_string(),
            },
            field,
            agent,
        }
    }
}

impl IntoResponse for ApiError {
    fn into_response(self) -> Response {
        if let ApiError::Internal(detail) = &self {
            tracing::error!(%detail, "internal error");
        }
        problem_response(&self.problem())
    }
}

/// A problem document as a response.
pub fn problem_response(p: &Problem) -> Response {
    let status = StatusCode::from_u16(p.status).unwrap_or(StatusCode::INTERNAL_SERVER_ERROR);
    let body = serde_json::to_vec(p).unwrap_or_default();
    let mut r = (status, body).into_response();
    r.headers_mut().insert(
        header::CONTENT_TYPE,
        HeaderValue::from_static("application/problem+json"),
    );
    if status == StatusCode::UNAUTHORIZED {
        r.headers_mut()
            .insert(header::WWW_AUTHENTICATE, HeaderValue::from_static("Bearer"));
    }
    r
}

/// Decodes a JSON body with a path to the offending field in every error: `400` for
/// syntax, `422` for a wrong type, a missing or an unknown field, `413` beyond the body
/// limit, `415` for another content type.
pub struct ApiJson<T>(pub T);

/// Decodes `bytes` as `T`, naming the field that failed.
///
/// JSON Schema counts `3.0` as an integer, and so do many clients' encoders: integral
/// floats are turned into integers before the typed decoding.
///
/// A body is first decoded straight into `T`; only when that fails is it read into a
/// [`serde_json::Value`], its integral floats mended and decoded again, which is also what
/// names the failing field. The result is the same either way (a body that decodes as it
/// is has no integral float where an integer is expected, and no `T` here holds raw JSON),
/// but a 128-robot step no longer builds a tree of 23 KB first: that was a third as much
/// server time as planning the step.
pub fn decode<T: DeserializeOwned>(bytes: &[u8]) -> Result<T, ApiError> {
    if let Ok(v) = serde_json::from_slice::<T>(bytes) {
        return Ok(v);
    }
    let mut value: serde_json::Value =
        serde_json::from_slice(bytes).map_err(|e| ApiError::BadRequest {
            detail: format!("the body is not valid JSON: {e}"),
            field: None,
        })?;
    integral_floats(&mut value);
    serde_path_to_error::deserialize::<_, T>(value).map_err(|e| {
        let path = e.path().to_string();
        let inner = e.into_inner();
        let field = field_of(&path, &inner.to_string());
        let detail = match &field {
            Some(f) => format!("{f}: {inner}"),
            None => inner.to_string(),
        };
        ApiError::Unprocessable {
            detail,
            field,
            agent: None,
        }
    })
}

/// The field a decoding error is about: its path, and for a missing field the field
/// itself (serde names the object that lacks it: `.` for the body, so that a step without
/// `seq` named no field, only its detail did). `None` when the body as a whole is wrong
/// (not an object).
fn field_of(path: &str, message: &str) -> Option<String> {
    let missing = message
        .strip_prefix("missing field `")
        .and_then(|rest| rest.split_once('`'))
        .map(|(name, _)| name);
    match (path, missing) {
        (".", Some(name)) => Some(name.to_string()),
        (".", None) => None,
        (path, Some(name)) => Some(format!("{path}.{name}")),
        (path, None) => Some(path.to_string()),
    }
}

fn integral_floats(v: &mut serde_json::Value) {
    use serde_json::Value;
    match v {
        Value::Number(n) if n.is_f64() => {
            if let Some(f) = n.as_f64() {
                if f.fract() == 0.0 && (0.0..1.8e19).contains(&f) {
                    *v = Value::from(f as u64);
                } else if f.fract() == 0.0 && (-9.2e18..0.0).contains(&f) {
                    *v = Value::from(f as i64);
                }
            }
        }
        Value::Array(a) => a.iter_mut().for_each(integral_floats),
        Value::Object(o) => o.values_mut().for_each(integral_floats),
        _ => {}
    }
}

impl<S, T> FromRequest<S> for ApiJson<T>
where
    S: Send + Sync,
    T: DeserializeOwned,
{
    type Rejection = ApiError;

    async fn from_request(req: Request, state: &S) -> Result<Self, Self::Rejection> {
        let json = req
            .headers()
            .get(header::CONTENT_TYPE)
            .and_then(|v| v.to_str().ok())
            .map(|v| {
                let m = v
                    .split(';')
                    .next()
                    .unwrap_or("")
                    .trim()
                    .to_ascii_lowercase();
                m == "application/json" || (m.starts_with("application/") && m.ends_with("+json"))
            })
            .unwrap_or(false);
        if !json {
            return Err(ApiError::UnsupportedMedia(
                "send the body as JSON with Content-Type: application/json".into(),
            ));
        }
        let (limit, wait) = req
            .extensions()
            .get::<BodyLimit>()
            .map(|l| (l.0, l.1))
            .unwrap_or((u64::MAX, u64::MAX));
        let read = bytes::Bytes::from_request(req, state);
        let read = tokio::time::timeout(std::time::Duration::from_millis(wait), read);
        let bytes = read
            .await
            .map_err(|_| ApiError::BodyTimeout(wait))?
            .map_err(|e| {
                if e.status() == StatusCode::PAYLOAD_TOO_LARGE {
                    ApiError::TooLarge(limit)
                } else {
                    ApiError::BadRequest {
                        detail: format!("the body could not be read: {e}"),
                        field: None,
                    }
                }
            })?;
        decode(&bytes).map(ApiJson)
    }
}

/// The configured body limit and body timeout (ms), put in request extensions so that
/// the extractor can enforce and name them.
#[derive(Clone, Copy, Debug)]
pub struct BodyLimit(pub u64, pub u64);

#[cfg(test)]
mod tests {
    use super::*;

    /// Status, type and (field, agent) of an error's problem document.
    fn doc(e: ApiError) -> (u16, String, Option<String>, Option<String>, String) {
        let p = e.problem();
        (p.status, p.kind, p.field, p.agent, p.detail)
    }

    #[test]
    fn every_api_error_has_its_status_and_type() {
        let s = |v: &str| v.to_string();
        let cases = [
            (
                ApiError::BadRequest {
                    detail: s("d"),
                    field: Some(s("f")),
                },
                400,
                "urn:chs:malformed",
            ),
            (
                ApiError::Unprocessable {
                    detail: s("d"),
                    field: None,
                    agent: None,
                },
                422,
                "urn:chs:invalid",
            ),
            (ApiError::Limit(s("d"), None), 422, "urn:chs:limit"),
            (ApiError::NotFound(s("d")), 404, "urn:chs:not-found"),
            (ApiError::Conflict(s("d")), 409, "urn:chs:conflict"),
            (ApiError::TooLarge(10), 413, "urn:chs:too-large"),
            (
                ApiError::UnsupportedMedia(s("d")),
                415,
                "urn:chs:media-type",
            ),
            (ApiError::TooMany(s("d")), 429, "urn:chs:too-many"),
            (ApiError::Unauthorized, 401, "urn:chs:unauthorized"),
            (ApiError::BodyTimeout(5), 408, "urn:chs:timeout"),
            (ApiError::Unavailable(s("d")), 503, "urn:chs:unavailable"),
            (ApiError::Internal(s("secret")), 500, "urn:chs:internal"),
        ];
        for (e, status, kind) in cases {
            let (got, k, ..) = doc(e);
            assert_eq!((got, k.as_str()), (status, kind));
        }
        assert_eq!(
            doc(ApiError::BadRequest {
                detail: s("d"),
                field: Some(s("f"))
            })
            .2,
            Some(s("f"))
        );
        assert_eq!(
            doc(ApiError::Limit(s("d"), Some(s("map")))).2,
            Some(s("map"))
        );
        assert_eq!(
            doc(ApiError::TooLarge(10)).4,
            "the request body is larger than 10 bytes"
        );
        assert_eq!(
            doc(ApiError::BodyTimeout(5)).4,
            "the request body did not arrive within 5 ms"
        );
    }

    #[test]
    fn every_session_error_maps_to_its_problem() {
        let invalid = SessionError::Invalid {
            field: Some("agents[0].goal".into()),
            agent: Some("r1".into()),
            detail: "blocked".into(),
        };
        let (status, kind, field, agent, detail) = doc(invalid.into());
        assert_eq!(
            (status, kind.as_str(), detail.as_str()),
            (422, "urn:chs:invalid", "blocked")
        );
        assert_eq!(
            (field.as_deref(), agent.as_deref()),
            (Some("agents[0].goal"), Some("r1"))
        );
        let limit = SessionError::Limit {
            field: "agents".into(),
            detail: "too many".into(),
        };
        let (status, kind, field, agent, _) = doc(limit.into());
        assert_eq!(
            (status, kind.as_str(), field.as_deref(), agent),
            (422, "urn:chs:limit", Some("agents"), None)
        );
        let conflict = SessionError::Conflict {
            detail: "seq".into(),
        };
        assert_eq!(doc(conflict.into()).0, 409);
        let missing = SessionError::NotFound {
            detail: "no agent".into(),
        };
        assert_eq!(doc(missing.into()).0, 404);
    }

    #[test]
    fn internal_and_storage_failures_say_nothing_of_the_insides() {
        let (status, _, _, _, detail) =
            doc(SessionError::Internal("a panic at x.rs".into()).into());
        assert_eq!(status, 500);
        assert_eq!(
            detail,
            "the server failed to handle this request; it has been logged"
        );
        let policy = crate::learned::PolicyError::Inference {
            path: "models/policy.onnx".into(),
            reason: "CUDA out of memory".into(),
        };
        let (status, kind, _, _, detail) =
            doc(SessionError::Policy(std::sync::Arc::new(policy)).into());
        assert_eq!((status, kind.as_str()), (500, "urn:chs:internal"));
        assert!(
            !detail.contains("policy.onnx") && detail.contains("it has been logged"),
            "{detail}"
        );
        let (status, _, _, _, detail) =
            doc(SessionError::Unavailable("redb: disk full".into()).into());
        assert_eq!(status, 503);
        assert!(
            !detail.contains("redb") && detail.contains("not acknowledged"),
            "{detail}"
        );
    }

    #[test]
    fn create_errors_are_429_or_the_session_error() {
        let (status, kind, _, _, detail) = doc(CreateError::Full(3).into());
        assert_eq!((status, kind.as_str()), (429, "urn:chs:too-many"));
        assert_eq!(
            detail,
            "this server holds 3 sessions, its limit; delete one first"
        );
        let inner = SessionError::Conflict { detail: "x".into() };
        assert_eq!(
            doc(CreateError::Session(inner.clone()).into()),
            doc(inner.into())
        );
    }

    #[test]
    fn a_problem_response_carries_its_media_type_and_challenge() {
        let r = ApiError::Unauthorized.into_response();
        assert_eq!(r.status(), StatusCode::UNAUTHORIZED);
        assert_eq!(
            r.headers()[header::CONTENT_TYPE],
            "application/problem+json"
        );
        assert_eq!(r.headers()[header::WWW_AUTHENTICATE], "Bearer");
        let r = ApiError::Conflict("c".into()).into_response();
        assert_eq!(r.status(), StatusCode::CONFLICT);
        assert!(!r.headers().contains_key(header::WWW_AUTHENTICATE));
    }

    #[test]
    fn decoding_names_the_field_and_takes_integral_floats() {
        #[derive(serde::Deserialize, Debug)]
        #[serde(deny_unknown_fields)]
        struct Body {
            n: u32,
        }
        assert_eq!(decode::<Body>(br#"{"n": 3.0}"#).unwrap().n, 3);
        // A repeated key fails the straight decoding; the `Value` path keeps the last.
        assert_eq!(decode::<Body>(br#"{"n": 1, "n": 3}"#).unwrap().n, 3);
        match decode::<Body>(br#"{"n": 3.5}"#).unwrap_err() {
            ApiError::Unprocessable { field, .. } => assert_eq!(field.as_deref(), Some("n")),
            other => panic!("{other:?}"),
        }
        assert!(matches!(
            decode::<Body>(b"{"),
            Err(ApiError::BadRequest { .. })
        ));
        assert!(matches!(
            decode::<Body>(br#"{"m": 1}"#),
            Err(ApiError::Unprocessable { .. })
        ));
        // A missing field is named, at the top and nested; a body that is no object names
        // none.
        let missing = |body: &[u8]| match decode::<chs_api::StepRequest>(body).unwrap_err() {
            ApiError::Unprocessable { field, .. } => field,
            other => panic!("{other:?}"),
        };
        assert_eq!(missing(br#"{"agents": []}"#).as_deref(), Some("seq"));
        assert_eq!(
            missing(br#"{"seq": 1, "agents": [{"id": "a"}]}"#).as_deref(),
            Some("agents[0].position")
        );
        assert_eq!(missing(b"5"), None);
        // A nested field is named by its path.
        let step = br#"{"seq": 1, "agents": [{"id": "a", "position": {"row": 1.0, "col": -1}}]}"#;
        match decode::<chs_api::StepRequest>(step).unwrap_err() {
            ApiError::Unprocessable { field, .. } => {
                assert_eq!(field.as_deref(), Some("agents[0].position.col"))
            }
            other => panic!("{other:?}"),
        }
    }
}

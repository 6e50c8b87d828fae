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
pub fn decode<T: DeserializeOwned>(bytes: &[u8]) -> Result<T, ApiError> {
    let mut value: serde_json::Value =
        serde_json::from_slice(bytes).map_err(|e| ApiError::BadRequest {
            detail: format!("the body is not valid JSON: {e}"),
            field: None,
        })?;
    integral_floats(&mut value);
    serde_path_to_error::deserialize::<_, T>(value).map_err(|e| {
        let path = e.path().to_string();
        let inner = e.into_inner();
        let field = (path != ".").then_some(path);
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

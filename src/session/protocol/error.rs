//! Why a session refuses a request. This file exists so that every part of the session
//! (validation, creation, steps, fleet changes) speaks one error type, and so that the
//! HTTP layer has one place to read when it maps refusals to status codes
//! (`http/error.rs`).

use crate::learned::PolicyError;
use std::sync::Arc;

/// Why a session refused a request. The HTTP layer maps each kind to a status.
#[derive(Clone, Debug, thiserror::Error)]
pub enum SessionError {
    /// The request contradicts itself or the session (422).
    #[error("{detail}")]
    Invalid {
        field: Option<String>,
        agent: Option<String>,
        detail: String,
    },
    /// Beyond a configured limit of the map or fleet (422, `urn:chs:limit`).
    #[error("{detail}")]
    Limit { field: String, detail: String },
    /// An out-of-order or reused `seq`, or an operation the session's state forbids (409).
    #[error("{detail}")]
    Conflict { detail: String },
    /// An agent of the session that does not exist (404).
    #[error("{detail}")]
    NotFound { detail: String },
    /// The engine failed (500); the detail is logged, never sent.
    #[error("{0}")]
    Internal(String),
    /// The policy network failed while planning a step (500, as [`SessionError::Internal`]:
    /// logged, never sent). In an `Arc` so that the error stays `Clone`.
    #[error("{0}")]
    Policy(#[source] Arc<PolicyError>),
    /// The change was applied but could not be stored, so it is not acknowledged (503);
    /// the session refuses further changes until a restart recovers it from the store.
    #[error("{0}")]
    Unavailable(String),
}

impl SessionError {
    /// An invalid request, naming the offending field.
    pub(crate) fn field(field: impl Into<String>, detail: impl std::fmt::Display) -> Self {
        SessionError::Invalid {
            field: Some(field.into()),
            agent: None,
            detail: detail.to_string(),
        }
    }

    /// An invalid request, naming the offending field and the agent it is about.
    pub(crate) fn agent(
        field: impl Into<String>,
        agent: &str,
        detail: impl std::fmt::Display,
    ) -> Self {
        SessionError::Invalid {
            field: Some(field.into()),
            agent: Some(agent.to_string()),
            detail: detail.to_string(),
        }
    }

    /// Whether the session failed rather than refused: an internal failure may come
    /// half-way through a change (a refusal is decided before anything changes).
    pub(crate) fn is_internal(&self) -> bool {
        matches!(self, SessionError::Internal(_) | SessionError::Policy(_))
    }

    /// A request the session's state forbids.
    pub(crate) fn conflict(detail: impl Into<String>) -> Self {
        SessionError::Conflict {
            detail: detail.into(),
        }
    }

    /// Beyond a limit of this server.
    pub(crate) fn limit(field: impl Into<String>, detail: impl Into<String>) -> Self {
        SessionError::Limit {
            field: field.into(),
            detail: detail.into(),
        }
    }
}

/// The session's result type.
pub type Result<T> = std::result::Result<T, SessionError>;

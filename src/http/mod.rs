//! The HTTP layer: REST routes, the session WebSocket, the viewer page, OpenAPI, health
//! and metrics. Handlers only translate between HTTP and the session module: they find
//! the session, run one session method on a blocking thread, and turn errors into
//! problem documents.
//!
//! This file only names the parts (none of them imports it):
//!
//! - `state` and `auth`: what the handlers share ([`AppState`]) and who is asking
//!   ([`Caller`]);
//! - `table`: every route, declared once; `router`: the router made from it, with its
//!   layers; `openapi`: the document made from it; `server`: the accept loop and shutdown;
//! - `routes`, `ws`, `viewer`: the handlers (REST, the WebSocket, the viewer's page);
//! - `locate`: requests for sessions held by other nodes; `error`: problem documents;
//!   `metrics`: `/metrics`.

mod auth;
pub mod error;
mod locate;
pub mod metrics;
pub mod openapi;
mod router;
mod routes;
mod server;
mod state;
mod table;
#[cfg(test)]
mod table_tests;
#[cfg(test)]
mod tests;
mod viewer;
mod ws;

pub use auth::Caller;
pub use router::router;
pub use server::{demo_session, serve, shutdown_signal, SHUTDOWN_GRACE};
pub use state::{default_workers, AppState};

//! The service's limits, as `GET /v1/limits` reports them. Requests beyond a limit are
//! refused: 413 for a body too large, 422 for a map or fleet too large, 429 when the server
//! holds as many sessions as it may.

use serde::{Deserialize, Serialize};
use utoipa::ToSchema;

/// Limits of one server (set by flags or environment variables of `chs serve`).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize, ToSchema)]
pub struct Limits {
    /// Request bodies larger than this are refused with 413 (`--max-body-bytes`).
    pub max_body_bytes: u64,
    /// Cells per map, width x height (`--max-cells`).
    pub max_cells: u64,
    /// Agents per session (`--max-agents`).
    pub max_agents: u64,
    /// Agents times cells per session (`--max-agent-cells`): each agent keeps its own grid
    /// memory (2 bits a cell, and a copy of the map where the common map does not apply:
    /// a share period above 1 or a range), so this bounds a session's knowledge (2^30:
    /// 256 MiB of memories; 10,000 robots on a 500 x 140 floor are 7 x 10^8). Its D* Lite
    /// planners are capped apart, at 2 GiB together.
    pub max_agent_cells: u64,
    /// Sessions per server (`--max-sessions`).
    pub max_sessions: u64,
    /// Requests handled at once; more wait (`--max-concurrency`).
    pub max_concurrency: u64,
    /// A request taking longer is answered 503 (`--request-timeout-ms`).
    pub request_timeout_ms: u64,
    /// Events buffered per WebSocket viewer before it is told it lagged (fewer for large
    /// fleets: a session's buffer holds about 64 MiB of step results at most).
    pub ws_buffer: u64,
    /// WebSockets open at once; one more is answered 503 (`--max-websockets`). Sockets
    /// live long, outside `max_concurrency`, so they have a bound of their own.
    #[serde(default = "default_max_websockets")]
    pub max_websockets: u64,
    /// A client that has not sent a request's headers within this is disconnected, and one
    /// that has not sent its body within this is answered 408 (`--header-timeout-ms`):
    /// slow clients cannot hold connections open.
    pub header_timeout_ms: u64,
}

impl Default for Limits {
    fn default() -> Self {
        Limits {
            max_body_bytes: 4 << 20,
            max_cells: 1 << 20,
            max_agents: 10_000,
            max_agent_cells: 1 << 30,
            max_sessions: 256,
            max_concurrency: 512,
            request_timeout_ms: 30_000,
            ws_buffer: 256,
            max_websockets: default_max_websockets(),
            header_timeout_ms: 10_000,
        }
    }
}

fn default_max_websockets() -> u64 {
    1024
}

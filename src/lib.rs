//! # chs: cooperative hybrid multi-agent pathfinding on shared exploration maps
//!
//! The engine and the server of the CHS planning service. Dependencies point one way:
//! `http -> session -> hybrid -> planners / policy -> knowledge -> grid`; the engine below
//! `session` knows nothing of HTTP.
//!
//! - [`grid`]: the 4-connected grid, cells and POGEMA's actions.
//! - [`maps`]: MovingAI and ASCII formats, generators, instances.
//! - [`sim`]: the POGEMA-compatible simulator and its metrics.
//! - [`planners`]: A*, incremental D* Lite, PIBT.
//! - [`knowledge`]: the shared exploration map (versioned deltas) and per-agent grid memory.
//! - [`policies`]: fleet policies behind one trait (`dstar`, `astar-replan`, `pibt`).
//! - [`bench`]: the paper's experimental grid, as run by `chs bench`.
//! - [`session`]: sessions of the service (a world, a shared map, a hybrid fleet).
//! - [`http`]: the REST and WebSocket layer (axum), OpenAPI, metrics, the viewer.

pub mod bench;
pub mod dataset;
pub mod grid;
pub mod http;
pub mod hybrid;
pub mod knowledge;
pub mod maps;
pub mod planners;
pub mod plot;
pub mod policies;
pub mod policy;
pub mod session;
pub mod sim;

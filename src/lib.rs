//! # chs: cooperative hybrid multi-agent pathfinding on shared exploration maps
//!
//! The engine and the server of the CHS planning service.
//!
//! - [`grid`]: the 4-connected grid, cells and POGEMA's actions.
//! - [`motion`]: headings and rotation actions (LoRR's model), and how a joint move
//!   becomes the commands of robots that turn.
//! - [`distance`]: the one source of distance tables (BFS, per goal, contraflow).
//! - [`maps`]: MovingAI and ASCII formats, generators, instances.
//! - [`sim`]: the POGEMA-compatible simulator and its metrics.
//! - [`knowledge`]: the shared exploration map (versioned deltas) and per-agent grid memory.
//! - [`planners`]: A*, incremental D* Lite, PIBT, LaCAM.
//! - [`fleet`]: fleet policies behind one trait (`dstar`, `astar-replan`, `pibt`, `lacam`).
//! - [`learned`]: the learned policy: encoding, the `PolicyNet` seam, ONNX Runtime, `epom`.
//! - [`hybrid`]: the CHS controller (D* Lite, the learned policy, the shield).
//! - [`catalog`]: the one place that names every policy kind and builds it.
//! - [`bench`], [`dataset`], [`plot`]: the paper's experiments, training data, charts.
//! - `session`: sessions of the service (a world, a shared map, a hybrid fleet), in three
//!   folders: `protocol/` (what a session does), `store/` (durability), `cluster/` (the
//!   sessions of a node, leases, takeover).
//! - `http`: the REST and WebSocket layer (axum), OpenAPI, metrics, the viewer.
//!
//! ## Layers
//!
//! Dependencies point one way: a module imports only from its own module and from layers
//! below its own. `tests/layers.rs` reads every `crate::` path in `src/` and fails on an
//! import against this table (bottom first); it also builds the file-level import graph
//! and fails on two files that import each other, directly or in a loop:
//!
//! ```text
//! layer 0: grid
//! layer 1: distance motion
//! layer 2: maps
//! layer 3: sim
//! layer 4: knowledge
//! layer 5: planners
//! layer 6: fleet
//! layer 7: learned
//! layer 8: hybrid
//! layer 9: catalog
//! layer 10: bench dataset
//! layer 11: plot
//! layer 12: session
//! layer 13: http
//! ```
//!
//! The engine (layers 0 to 11) builds without the server's crates: the `server` feature
//! brings `session` and `http` (axum, tokio, redb), `onnx` brings ONNX Runtime
//! (`learned::onnx`), and `clap` the command line's derives on the engine's enums. The
//! binary (`src/main.rs`, `src/cli/`) sits on top of everything.

pub mod bench;
pub mod catalog;
pub mod dataset;
pub mod distance;
pub mod fleet;
pub mod grid;
pub mod hybrid;
pub mod knowledge;
pub mod learned;
pub mod maps;
pub mod motion;
pub mod planners;
pub mod plot;
pub mod sim;

#[cfg(feature = "server")]
pub mod http;
#[cfg(feature = "server")]
pub mod session;

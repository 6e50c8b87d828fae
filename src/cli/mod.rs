//! The command line's grammar and what its commands share. `Cli` and `Command` are the clap
//! types `main` parses; each command's flags and its run live in their own file, so a
//! command can be read (and changed) without the others. What more than one command needs
//! is in `model.rs` (the ONNX Runtime library, the model, worker threads) and `files.rs`
//! (files read or written).

pub mod bench;
pub mod dataset;
mod files;
pub mod health;
pub mod inference;
mod lorr;
mod model;
pub mod replan;
pub mod serve;

use clap::{Parser, Subcommand};

#[derive(Parser)]
#[command(
    name = "chs",
    version,
    about = "Cooperative hybrid multi-agent pathfinding on shared exploration maps"
)]
pub struct Cli {
    #[command(subcommand)]
    pub command: Command,
}

#[derive(Subcommand)]
pub enum Command {
    /// Run the paper's experimental grid (instances x policies) and summarise it.
    Bench(bench::BenchArgs),
    /// Count D* Lite repair expansions against A* from scratch after k changed cells.
    BenchReplan(replan::ReplanArgs),
    /// Write expert demonstrations (LaCAM) for training the learned policy.
    Dataset(dataset::DatasetArgs),
    /// Time batched policy inference (p50 / p99) through ONNX Runtime.
    BenchInference(inference::InferenceArgs),
    /// Run the planning service (REST, WebSocket, viewer) until SIGINT / SIGTERM.
    Serve(serve::ServeArgs),
    /// Print the OpenAPI document (what `openapi/openapi.json` holds).
    Openapi,
    /// Exit 0 when the local server answers `/healthz` with 200 (the container healthcheck).
    Healthcheck(health::HealthArgs),
}

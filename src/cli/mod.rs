//! The command line's grammar and what its commands share. `Cli` and `Command` are the clap
//! types `main` parses; each command's flags and its run live in their own file, so a
//! command can be read (and changed) without the others. The helpers here are the ones
//! more than one command needs: the ONNX Runtime library and the model, files read or
//! written, worker threads.

pub mod bench;
pub mod dataset;
pub mod health;
pub mod inference;
pub mod replan;
pub mod serve;

use chs::learned::onnx::{LoadOptions, PolicyModel};
use clap::{Parser, Subcommand};
use std::path::{Path, PathBuf};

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

/// The ONNX Runtime library: `ORT_DYLIB_PATH` when set, else the copy that
/// `scripts/setup.sh` put in `.ort/lib/` of the current directory, if any.
fn ort_library() -> Option<PathBuf> {
    if std::env::var_os("ORT_DYLIB_PATH").is_some() {
        return None;
    }
    let local = PathBuf::from(".ort/lib/libonnxruntime.so.1.32.0");
    local.exists().then_some(local)
}

/// Loads the learned policy with `intra_threads` ONNX Runtime threads per inference and
/// `sessions` inferences at once (0: one per core).
pub fn load_model(
    path: &Path,
    intra_threads: usize,
    sessions: usize,
) -> Result<PolicyModel, chs::learned::PolicyError> {
    let mut opts = LoadOptions {
        intra_threads,
        ort_library: ort_library(),
        ..LoadOptions::default()
    };
    if sessions > 0 {
        opts.sessions = sessions;
    }
    PolicyModel::load(path, &opts)
}

/// A text file, or an error naming `what` it was for.
pub fn read(path: &Path, what: &str) -> Result<String, String> {
    std::fs::read_to_string(path).map_err(|e| format!("cannot read {what} {}: {e}", path.display()))
}

/// Writes `value` as pretty JSON to `path`.
pub fn write_json(path: &Path, value: &impl serde::Serialize) -> Result<(), String> {
    std::fs::write(
        path,
        serde_json::to_string_pretty(value).map_err(|e| e.to_string())?,
    )
    .map_err(|e| format!("cannot write {}: {e}", path.display()))
}

/// Worker threads: the ones asked for, else all cores.
pub fn threads(asked: Option<usize>) -> usize {
    asked.unwrap_or_else(|| std::thread::available_parallelism().map_or(1, |n| n.get()))
}

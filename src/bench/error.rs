//! Why a benchmark run stops: a setting (a flag) out of its range, or the engine refusing
//! an instance, a world or a policy. The engine's own errors pass through unchanged, so
//! the message a user reads is the one the refusing layer wrote.

use crate::catalog::BuildError;
use crate::learned::PolicyError;
use crate::maps::MapError;
use crate::sim::SimError;

/// Everything `chs bench`, `bench-replan` and `bench-inference` can fail with.
#[derive(Debug, thiserror::Error)]
pub enum BenchError {
    /// A setting of the run out of its range, or an instance that does not fit it; the
    /// message names the flag.
    #[error("{0}")]
    Setting(String),
    #[error(transparent)]
    Map(#[from] MapError),
    #[error(transparent)]
    Sim(#[from] SimError),
    #[error(transparent)]
    Build(#[from] BuildError),
    #[error(transparent)]
    Policy(#[from] PolicyError),
    /// A planner disagreeing with its oracle (`bench-replan` checks D* Lite against A*).
    #[error("{0}")]
    Oracle(String),
}

impl From<&str> for BenchError {
    fn from(s: &str) -> Self {
        BenchError::Setting(s.to_string())
    }
}

impl From<String> for BenchError {
    fn from(s: String) -> Self {
        BenchError::Setting(s)
    }
}

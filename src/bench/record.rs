//! What one episode leaves: its record in `--json` output and its run (metrics, steps,
//! step times, the policy's counters).

use crate::fleet::PolicyStats;
use crate::knowledge::Traffic;
use crate::sim::EpisodeMetrics;
use serde::{Deserialize, Serialize};

/// One episode's record in `--json` output.
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct EpisodeRecord {
    pub map: String,
    pub size: u32,
    pub density: f64,
    pub agents: usize,
    pub seed: u64,
    pub policy: String,
    /// The run's variant label (`--label`), or the policy name.
    pub label: String,
    pub knowledge: String,
    pub collision: String,
    /// `--delay` (left out when 0).
    #[serde(default, skip_serializing_if = "is_zero_f64")]
    pub delay: f64,
    /// `--freeze` (left out when 0).
    #[serde(default, skip_serializing_if = "is_zero_usize")]
    pub freeze: usize,
    pub max_steps: u32,
    /// POGEMA's `on_target` (`finish`, `nothing`, `restart`).
    #[serde(default = "finish")]
    pub on_target: String,
    #[serde(flatten)]
    pub metrics: EpisodeMetrics,
    pub steps: u32,
    pub plan_ms_per_step: f64,
    pub plan_ms_max_step: f64,
    /// Median and 99th percentile (nearest rank) of the episode's planning time per step.
    #[serde(default)]
    pub plan_ms_p50: f64,
    #[serde(default)]
    pub plan_ms_p99: f64,
    /// Every step's planning time, for the cell's quantiles (not written).
    #[serde(skip)]
    pub step_ms: Vec<f64>,
    pub expansions: u64,
    pub traffic: Traffic,
    /// The policy's own estimate of its memory (its tables and maps), at its largest.
    pub memory_bytes: u64,
    /// The process's resident-set high-water mark after the episode (`VmHWM`), in bytes;
    /// 0 where unknown. With one worker thread it is reset before each episode, so it is
    /// that episode's peak (the whole process's: model and runtime included); with more it
    /// covers every episode the process ran so far.
    #[serde(default)]
    pub peak_rss_bytes: u64,
    /// True when `peak_rss_bytes` is this episode's alone (one worker thread).
    #[serde(default)]
    pub peak_rss_per_episode: bool,
    /// What `--step-budget-ms` made the policy fall back to (left out without a budget).
    #[serde(default, skip_serializing_if = "no_budget")]
    pub fallbacks: crate::fleet::Fallbacks,
    /// What the never-stuck fallback did (the hybrid's; zero for the other policies).
    #[serde(default)]
    pub stalls: crate::fleet::StallStats,
    /// `grid` or `rotate` (`--motion`).
    #[serde(default = "grid")]
    pub motion: String,
    /// Quarter turns made in the episode (0 under grid motion).
    #[serde(default)]
    pub turns: u64,
}

fn grid() -> String {
    "grid".into()
}

pub(super) fn no_budget(f: &crate::fleet::Fallbacks) -> bool {
    f.budgeted_steps == 0
}

fn finish() -> String {
    "finish".into()
}

/// One episode's run: its metrics, steps and every step's planning time.
#[derive(Clone, Debug)]
pub struct EpisodeRun {
    pub metrics: EpisodeMetrics,
    pub steps: u32,
    /// Planning time of each step, in milliseconds.
    pub step_ms: Vec<f64>,
    pub stats: PolicyStats,
    /// Quarter turns made (0 under grid motion).
    pub turns: u64,
}

fn is_zero_f64(v: &f64) -> bool {
    *v == 0.0
}

fn is_zero_usize(v: &usize) -> bool {
    *v == 0
}

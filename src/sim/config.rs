//! The simulator's settings: POGEMA's `on_target` modes, the observation radius, the
//! collision system, the paper's step limits, and scripted map changes.

use super::collision::CollisionSystem;
use crate::grid::Cell;
use serde::{Deserialize, Serialize};

/// What happens when an agent reaches its goal.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Default, Serialize, Deserialize)]
#[cfg_attr(feature = "clap", derive(clap::ValueEnum))]
#[serde(rename_all = "snake_case")]
pub enum OnTarget {
    /// The agent leaves the map and never blocks anyone again (the paper's setting).
    #[default]
    Finish,
    /// The agent stays and may move on; success means all agents on their goals at once.
    Nothing,
    /// Lifelong: a new goal is drawn in the same connected component.
    Restart,
}

/// Simulator settings.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct SimConfig {
    pub obs_radius: u32,
    pub on_target: OnTarget,
    pub collision: CollisionSystem,
    pub max_steps: u32,
    /// Seeds the goals drawn in `restart` mode.
    pub seed: u64,
}

impl Default for SimConfig {
    fn default() -> Self {
        SimConfig {
            obs_radius: 4,
            on_target: OnTarget::Finish,
            collision: CollisionSystem::Priority,
            max_steps: 320,
            seed: 0,
        }
    }
}

/// The paper's step limit for a map side: 20 -> 256, 40 -> 320, 80 -> 480; other sizes take
/// the limit of the next listed size, and 6 steps per cell of side beyond 80.
pub fn default_max_steps(side: u32) -> u32 {
    match side {
        0..=20 => 256,
        21..=40 => 320,
        41..=80 => 480,
        s => s.saturating_mul(6),
    }
}

/// A scripted change of the true map, applied just before step `step` is planned.
///
/// Blocking a cell that an agent stands on is deferred until the cell is free, so that an
/// obstacle never appears under a robot.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub struct DynamicEvent {
    pub step: u32,
    pub cell: Cell,
    pub blocked: bool,
}

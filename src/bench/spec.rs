//! What defines a benchmark run: where its instances come from and everything else the
//! `chs bench` command line sets.

use crate::catalog::PolicyKind;
use crate::grid::Grid;
use crate::knowledge::ShareConfig;
use crate::maps::{LorrSpec, PogemaMap, ScenEntry};
use crate::sim::{CollisionSystem, OnTarget};

/// Where the instances come from.
#[derive(Clone, Debug)]
pub enum MapSource {
    /// POGEMA-style random maps of every listed side and density.
    Random {
        sizes: Vec<u32>,
        densities: Vec<f64>,
    },
    /// One map file; agents from a scenario (in file order) or placed by seed.
    File {
        name: String,
        grid: Grid,
        scen: Option<Vec<ScenEntry>>,
    },
    /// A POGEMA map with start and target pools: starts and goals from the pools, and in
    /// `restart` mode every new goal from the target pool (POGEMA's rule).
    Pools { name: String, map: PogemaMap },
    /// A generated LoRR-style warehouse, one per seed (the spec's own seed is replaced by
    /// the instance's): first goals at shelves, then in `restart` mode shelves and
    /// stations in turn ([`crate::sim::TaskStream::Errands`]).
    Lorr(LorrSpec),
}

/// Everything that defines a benchmark run.
#[derive(Clone, Debug)]
pub struct BenchSpec {
    pub source: MapSource,
    pub agents: Vec<usize>,
    pub seeds: u64,
    pub first_seed: u64,
    pub max_steps: Option<u32>,
    pub policies: Vec<PolicyKind>,
    pub share: ShareConfig,
    pub collision: CollisionSystem,
    pub obs_radius: u32,
    pub on_target: OnTarget,
    pub threads: usize,
    /// Random dynamic obstacles: this many cells toggled per step (0 = static maps).
    pub dynamic_per_step: u32,
    /// Each step, every robot fails to move with this probability (`--delay`).
    pub delay: f64,
    /// This many robots stand still for [`crate::sim::FREEZE_STEPS`] steps at a random
    /// time (`--freeze`).
    pub freeze: usize,
    /// The learned policy, loaded once and shared by every episode (`epom`, `chs`).
    pub model: Option<std::sync::Arc<dyn crate::learned::PolicyNet>>,
    pub hybrid: crate::hybrid::HybridConfig,
    /// A name for this run's variant (an ablation), kept in every row.
    pub label: Option<String>,
    /// How the robots move (`--motion`): on the grid, or turning first.
    pub motion: crate::motion::Motion,
}

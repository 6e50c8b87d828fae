//! The hybrid controller's settings and labels: what each switch of `chs bench --policy
//! chs` (and a session's `config`) turns, with the defaults chosen on tuning seeds, and the
//! reason each action is reported with.

use super::budget::{MAX_BUDGET_MS, MIN_BUDGET_MS};
use crate::fleet::FleetError;
use crate::learned::brain::Sampling;
use crate::learned::encode::ObstacleSource;
use serde::{Deserialize, Serialize};

/// Why an agent's action was chosen.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, Serialize, Deserialize)]
pub enum Reason {
    #[serde(rename = "dstar")]
    Dstar,
    #[serde(rename = "policy:crowded")]
    Crowded,
    #[serde(rename = "policy:loop")]
    Loop,
    #[serde(rename = "policy:no_path")]
    NoPath,
    /// Stalled: the never-stuck fallback's search drives it (or it waits for the search).
    #[serde(rename = "fallback:stall")]
    Stall,
}

impl Reason {
    pub fn name(self) -> &'static str {
        match self {
            Reason::Dstar => "dstar",
            Reason::Crowded => "policy:crowded",
            Reason::Loop => "policy:loop",
            Reason::NoPath => "policy:no_path",
            Reason::Stall => "fallback:stall",
        }
    }
    /// Crowded, looping or without a path: the crowd rule decides.
    pub fn is_policy(self) -> bool {
        matches!(self, Reason::Crowded | Reason::Loop | Reason::NoPath)
    }
}

/// Whose GRU state is advanced each step.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Default, Serialize, Deserialize)]
#[cfg_attr(feature = "clap", derive(clap::ValueEnum))]
#[serde(rename_all = "snake_case")]
pub enum HiddenUpkeep {
    /// Only the agents that use the policy this step (the state of the others goes stale).
    #[default]
    OnDemand,
    /// Every active agent every step, as EPOM did (costs a full batch each step).
    All,
}

/// The controller's switches (each an ablation flag of `chs bench --policy chs`).
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct HybridConfig {
    pub crowd_range: u32,
    /// Policy when more than this many other agents are within range.
    pub crowd_threshold: usize,
    pub loop_detection: bool,
    /// Loop when `x_t == x_{t-lag}` with another cell in between (the paper: 2, where
    /// waiting counts too).
    pub loop_lag: usize,
    pub upkeep: HiddenUpkeep,
    pub shield: bool,
    /// Resolve the joint action by priority inheritance among neighbours (each agent's
    /// options ranked by its planner or policy) instead of turning conflicts into waits.
    /// Implies a conflict-free result, like the shield.
    pub inherit: bool,
    /// What drives an agent in policy mode.
    pub crowd_policy: CrowdPolicy,
    pub sampling: Sampling,
    pub obstacles: ObstacleSource,
    /// D* Lite's guidance of the learned policy (beyond the paper; 1 = none, the paper's
    /// EPOM): before an action is drawn, the probability of a move that brings the agent
    /// one step nearer its goal on its D* Lite plan is multiplied by this weight, and one
    /// that takes it a step away divided by it. The network still decides among the
    /// options and how to get out of a crowd; the planner keeps it pointed at its goal.
    /// It shapes the sampled action, which comes first under [`Ranking::Choice`] and is
    /// what the plain shield gets (inheritance off). Under [`Ranking::Progress`] it hardly
    /// matters: it scales the options of a progress class alike, except a neighbour whose
    /// cost is unknown, which it leaves at 1 where the ranking counts it a step away.
    #[serde(default = "default_guidance")]
    pub guidance: f32,
    /// Inheritance retries first a move the executor refused at the previous step.
    #[serde(default = "yes")]
    pub retry: bool,
    /// Inheritance draws new priorities after a stretch without an arrival.
    #[serde(default = "yes")]
    pub reshuffle: bool,
    /// Inheritance lets the agent nearer its goal decide first (where arrived agents
    /// leave the map).
    #[serde(default = "yes")]
    pub nearer_first: bool,
    /// Inheritance uses the swap technique where a corridor must be passed (distances
    /// from BFS tables on each agent's knowledge, see `hybrid::distances`).
    #[serde(default = "yes")]
    pub swap: bool,
    /// How inheritance ranks each agent's options (see [`Ranking`]).
    #[serde(default)]
    pub ranking: Ranking,
    /// Contraflow weight of the progress ranking (beyond the paper, see [`FlowField`]):
    /// progress is measured on a distance where a move costs `1 + flow * (recent moves the
    /// opposite way)`, so oncoming streams take different lanes and go round a jammed
    /// passage where a detour exists. 0: D* Lite's costs. Each agent's table is one search
    /// on its knowledge, rebuilt every `flow_refresh` steps and when its goal changes.
    #[serde(default = "default_flow")]
    pub flow: f32,
    /// How much of the traffic record survives each step (in `[0, 1)`).
    #[serde(default = "default_flow_decay")]
    pub flow_decay: f32,
    /// An agent's contraflow distances are rebuilt at least every this many steps.
    #[serde(default = "default_flow_refresh")]
    pub flow_refresh: u32,
    /// Under [`Ranking::Progress`] with [`HiddenUpkeep::OnDemand`], an agent in policy
    /// mode goes through the network only when its best (progress, free) class holds two
    /// or more options, the only case in which the network's tie-break decides its first
    /// choice; otherwise its lower options' ties are drawn uniformly, as for an agent in
    /// planner mode, and its recurrent state is not advanced. On by default since
    /// 2026-12-21: it runs the network for about 7 instead of 33 agents of a crowded
    /// 128-agent step, and over 800 held-out episodes of the two hardest paper cells it
    /// solved 791 to 794 of them whichever way it and the model were set (docs/results.md,
    /// models/README.md). Off: every agent in policy mode goes through the network every
    /// step (a configuration deserialized without the field reads as off, the default it
    /// was written under).
    #[serde(default)]
    pub network_ties_only: bool,
    /// Under [`Ranking::Progress`], an agent's options are ordered by their contraflow
    /// distance to its goal (nearer first), not only by whether they make progress: of
    /// two moves that both bring it nearer, the one on the lane with less oncoming
    /// traffic comes first, and an agent pushed out of its cell backs off where it loses
    /// least. Free cells first, then the draw (the network's in policy mode), decide only
    /// between options equally near. Without it the first choice among forward moves was
    /// a coin toss. For lifelong fleets (`on_target: restart`) only: where each robot has
    /// one goal (`finish`, `nothing`), the order of a pushed agent's options made the last
    /// jams of an episode last longer (fewer solved instances at 40x40, 30 %, measured
    /// 2026-12-22), so those rank as before. On by default since 2026-12-22
    /// (docs/results.md); a configuration deserialized without the field reads as off,
    /// the default it was written under.
    #[serde(default)]
    pub graded: bool,
    /// The never-stuck fallback (`rescue/`): a stalled group is solved by LaCAM on the
    /// known map and follows its plan. On by default since 2026-12-24; a configuration
    /// deserialized without the field reads as off, the default it was written under.
    #[serde(default)]
    pub rescue: bool,
    /// A deadline for each step, milliseconds (`None`: none, every step does all its work).
    /// Work that does not fit falls back to cheaper decisions, each counted (see
    /// [`crate::hybrid::budget`]). In [`MIN_BUDGET_MS`]..=[`MAX_BUDGET_MS`].
    #[serde(default)]
    pub step_budget_ms: Option<f64>,
}

/// How the inheritance ranks an agent's five options before it resolves the joint action.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Default, Serialize, Deserialize)]
#[cfg_attr(feature = "clap", derive(clap::ValueEnum))]
#[serde(rename_all = "snake_case")]
pub enum Ranking {
    /// By progress towards the goal (a step nearer, then waiting, then a step away),
    /// measured on the agent's contraflow-aware distance ([`HybridConfig::flow`]; D* Lite's
    /// cost-to-goal with the weight at 0), free cells first among equals (under `priority` a
    /// cell counts as free too when its occupant has a lower index: it moves first), and the
    /// remaining ties drawn at random: for an agent in policy mode from the network's
    /// probabilities, otherwise uniformly. This is PIBT's ranking with the network as its
    /// tie-breaker; that the ties are random matters (PIBT itself livelocks more often when
    /// a fixed rule breaks them).
    #[default]
    Progress,
    /// The agent's own choice first: the policy's sampled action then the rest by its
    /// probability, or D* Lite's planned move then the rest by cost-to-goal.
    Choice,
    /// The policy proposes and the inheritance verifies: an agent in policy mode puts its
    /// draw first (every such agent goes through the network), and the rest, like every
    /// agent in planner mode, in the order of [`Ranking::Progress`].
    Proposal,
}

impl Ranking {
    /// Whether the options are ordered by the progress keys (and the contraflow tables).
    pub fn by_progress(self) -> bool {
        matches!(self, Ranking::Progress | Ranking::Proposal)
    }
}

fn default_guidance() -> f32 {
    DEFAULT_GUIDANCE
}

fn default_flow() -> f32 {
    DEFAULT_FLOW
}

fn default_flow_decay() -> f32 {
    DEFAULT_FLOW_DECAY
}

fn default_flow_refresh() -> u32 {
    DEFAULT_FLOW_REFRESH
}

fn yes() -> bool {
    true
}

/// What drives an agent that the switching rules hand to "the policy".
#[derive(Clone, Copy, Debug, PartialEq, Eq, Default, Serialize, Deserialize)]
#[cfg_attr(feature = "clap", derive(clap::ValueEnum))]
#[serde(rename_all = "snake_case")]
pub enum CrowdPolicy {
    /// The learned recurrent policy (the paper's EPOM): under [`Ranking::Progress`] it
    /// breaks the ties among an agent's best moves. Measured to buy nothing over
    /// [`CrowdPolicy::Planner`] (docs/results.md, models/README.md), so it is a switch.
    Learned,
    /// No network, the default: D* Lite's move, with the conflict resolved by inheritance
    /// (or waits), ties drawn uniformly.
    #[default]
    Planner,
}

impl Default for HybridConfig {
    fn default() -> Self {
        HybridConfig {
            crowd_range: 4,
            crowd_threshold: 4,
            loop_detection: true,
            loop_lag: 2,
            upkeep: HiddenUpkeep::OnDemand,
            shield: true,
            inherit: true,
            crowd_policy: CrowdPolicy::Planner,
            sampling: Sampling::Sample,
            obstacles: ObstacleSource::Memory,
            guidance: DEFAULT_GUIDANCE,
            retry: true,
            reshuffle: true,
            nearer_first: true,
            swap: true,
            ranking: Ranking::Progress,
            flow: DEFAULT_FLOW,
            flow_decay: DEFAULT_FLOW_DECAY,
            flow_refresh: DEFAULT_FLOW_REFRESH,
            network_ties_only: true,
            graded: true,
            rescue: true,
            step_budget_ms: None,
        }
    }
}

/// A hybrid that cannot be built: a setting out of its range, or its D* Lite fleet.
#[derive(Clone, Debug, PartialEq, thiserror::Error)]
pub enum HybridError {
    #[error("loop history length must be at least 1")]
    LoopLag,
    #[error("guidance must be a positive number (1 = none), got {0}")]
    Guidance(f32),
    #[error("flow weight must be a number >= 0 (0 = off), got {0}")]
    FlowWeight(f32),
    #[error("flow decay must be in [0, 1), got {0}")]
    FlowDecay(f32),
    #[error("flow refresh must be at least 1 step")]
    FlowRefresh,
    #[error("step budget must be between {MIN_BUDGET_MS} and {MAX_BUDGET_MS} ms, got {0}")]
    StepBudget(f64),
    #[error(transparent)]
    Fleet(#[from] FleetError),
}

impl HybridConfig {
    /// Whether the traffic record is kept: it only feeds the progress ranking's
    /// contraflow tables.
    pub fn records_traffic(&self) -> bool {
        self.flow > 0.0 && self.inherit && self.ranking.by_progress()
    }

    /// Checks every setting's range (what [`crate::hybrid::Hybrid::new`] refuses).
    pub fn validate(&self) -> Result<(), HybridError> {
        if self.loop_lag == 0 {
            return Err(HybridError::LoopLag);
        }
        if !(self.guidance.is_finite() && self.guidance > 0.0) {
            return Err(HybridError::Guidance(self.guidance));
        }
        if !(self.flow.is_finite() && self.flow >= 0.0) {
            return Err(HybridError::FlowWeight(self.flow));
        }
        if !(0.0..1.0).contains(&self.flow_decay) {
            return Err(HybridError::FlowDecay(self.flow_decay));
        }
        if self.flow_refresh == 0 {
            return Err(HybridError::FlowRefresh);
        }
        if let Some(b) = self.step_budget_ms {
            if !(MIN_BUDGET_MS..=MAX_BUDGET_MS).contains(&b) {
                return Err(HybridError::StepBudget(b));
            }
        }
        Ok(())
    }
}

/// The default [`HybridConfig::guidance`], chosen from `chs bench` (see `docs/results.md`).
pub const DEFAULT_GUIDANCE: f32 = 2.0;

/// The defaults of [`HybridConfig::flow`], [`HybridConfig::flow_decay`] and
/// [`HybridConfig::flow_refresh`], chosen on tuning seeds (see `docs/results.md`).
pub const DEFAULT_FLOW: f32 = 1.0;
pub const DEFAULT_FLOW_DECAY: f32 = 0.95;
pub const DEFAULT_FLOW_REFRESH: u32 = 4;

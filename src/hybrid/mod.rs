//! The CHS hybrid controller (the paper's Algorithms 1 and 2) with a collision shield.
//!
//! Per agent and step: more than `crowd_threshold` other active agents within Chebyshev
//! `crowd_range` -> policy mode (`policy:crowded`); otherwise incremental D* Lite on the
//! agent's knowledge; no path -> policy (`policy:no_path`); a loop (`x_t == x_{t-2}` after
//! a move away and back, not for a robot parked on its goal) -> policy (`policy:loop`).
//! Unlike the paper's rule, standing still is not looping: a robot that waits for its
//! first plan or behind a robot that holds it is waiting, and says so. In policy mode the planner's ranking decides by default
//! ([`CrowdPolicy::Planner`]); with [`CrowdPolicy::Learned`] the network breaks its ties.
//! A held robot (`FleetObs::held`) stands still and cannot be pushed. Every action carries
//! its mode and reason so a user can see why an agent did what it did. The shield then
//! makes the joint action conflict-free: by default priority inheritance over each agent's
//! ranked options ([`Ranking`]: progress towards its goal first, measured on a distance
//! that charges for oncoming traffic (`flow`), in lifelong fleets nearer on it first
//! (`graded`), ties drawn at random or by the network),
//! with the swap technique where a corridor must be passed.

mod adviser;
pub mod budget;
mod config;
mod flow;
mod flow_tables;
mod inherit;
mod network;
mod ranking;
mod rescue;
mod shield;
mod step;
mod terrain;

pub use adviser::Adviser;
use budget::{Deadlines, Estimates, Fallbacks};
pub use flow::FlowField;
use flow_tables::FlowTables;
pub use inherit::{Inheritance, Terrain};
pub use shield::Shield;
use terrain::DistanceTables;

pub use config::{
    CrowdPolicy, HiddenUpkeep, HybridConfig, HybridError, Ranking, Reason, DEFAULT_FLOW,
    DEFAULT_FLOW_DECAY, DEFAULT_FLOW_REFRESH, DEFAULT_GUIDANCE,
};

use crate::fleet::{DStarFleet, FleetPolicy, PolicySetup, PolicyStats};
use crate::grid::{Action, Cell, Dims};
use crate::learned::brain::Brain;
use crate::learned::PolicyNet;
use crate::sim::{CollisionSystem, FleetObs, OnTarget};
use serde::{Deserialize, Serialize};
use std::collections::VecDeque;
use std::sync::Arc;

/// One agent's decision in one step.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct Decision {
    pub action: Action,
    pub reason: Reason,
    /// The executed action differs from the agent's own proposal (its planner's move or
    /// the policy's draw): the conflict resolution overrode it.
    pub shielded: bool,
}

/// Counters for metrics and the ablations.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct HybridStats {
    pub dstar: u64,
    pub crowded: u64,
    pub looped: u64,
    pub no_path: u64,
    pub shield_interventions: u64,
    pub policy_inferences: u64,
    /// Wall time by part, summed over steps (milliseconds): observation fusion and sharing,
    /// switching and D* Lite, the progress ranking's keys (contraflow tables included),
    /// the learned policy (encoding, ONNX Runtime and the draw; `infer_ms` of it in ONNX
    /// Runtime), and the conflict resolution (ranking, inheritance with its swap tables or
    /// the shield, the traffic record).
    pub fuse_ms: f64,
    pub plan_ms: f64,
    #[serde(default)]
    pub keys_ms: f64,
    pub policy_ms: f64,
    #[serde(default)]
    pub infer_ms: f64,
    pub shield_ms: f64,
    pub steps: u64,
}

/// What a durable session stores of its controller (see [`Hybrid::state`]).
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct HybridState {
    pub knowledge: crate::knowledge::FleetKnowledge,
    pub history: Vec<VecDeque<Cell>>,
    pub stats: HybridStats,
    pub decisions: Vec<Decision>,
}

/// The hybrid controller for one fleet. Its state, by the stage of the step that owns it
/// (`step.rs`): the shared map and plans (observe, plan), the switch's history and the
/// crowd rule's network (plan, consult), the fallback, the ranking, the resolution, the
/// budget, and what the step records.
pub struct Hybrid {
    cfg: HybridConfig,
    dims: Dims,
    /// Knowledge and D* Lite plans (observe, plan).
    fleet: DStarFleet,
    /// Each agent's recent cells, for the loop test (plan).
    history: Vec<VecDeque<Cell>>,
    /// This step's occupancy (`u32::MAX`: free), for the crowd test and the ranking.
    occ: Vec<u32>,
    /// The learned policy and its recurrent state (consult).
    brain: Brain,
    /// Decides in place of the network when set ([`Hybrid::with_adviser`]).
    adviser: Option<Box<dyn Adviser>>,
    /// The never-stuck fallback: stalled groups solved by a complete search.
    rescue: rescue::Rescue,
    rank: RankState,
    resolution: Resolution,
    budget: BudgetState,
    decisions: Vec<Decision>,
    /// Each agent's first-ranked move of the last step (see [`FleetPolicy::wanted`]).
    wanted: Vec<Action>,
    /// The goals of the last step, until a goal changes ([`Hybrid::notice_lifelong`]).
    last_goals: Vec<Cell>,
    stats: HybridStats,
}

/// The ranking's state (rank, resolve).
struct RankState {
    /// The executor moves agents one at a time in index order (`priority`).
    index_order: bool,
    /// Draws the random ties of [`Ranking::Progress`] (seeded by the setup, so a run with
    /// the same seed repeats exactly).
    rng: rand_chacha::ChaCha8Rng,
    /// The fleet's recent moves, for [`HybridConfig::flow`].
    flow: FlowField,
    flow_tables: FlowTables,
    /// [`HybridConfig::graded`], for lifelong fleets (`on_target: restart`) only.
    graded: bool,
    /// A lifelong fleet (`on_target: restart`).
    lifelong: bool,
}

/// Under `priority` a lifelong fleet's traffic record decays as `flow_decay` to this
/// power per step (0.95 -> 0.985): its moves come in the order of the robots' indices, a
/// stream through a passage loses a step wherever a robot follows a later one, and the
/// lanes that keep oncoming streams apart must hold longer. wfi_warehouse, seeds
/// 1000-1031, 128 / 192 robots: 3.00 / 3.36 goals a step at 0.95, 3.18 / 3.88 with this
/// power, 3.19 / 3.90 at 0.99 (under `soft`, 8 of those seeds, 0.98 was no better than
/// 0.95: 3.92 / 5.21 against 4.00 / 5.22).
const SEQUENTIAL_LIFELONG_DECAY: f32 = 0.3;

/// The traffic record's decay per step (`sequential_lifelong`: a lifelong fleet under
/// `priority`).
fn flow_decay(cfg: &HybridConfig, sequential_lifelong: bool) -> f32 {
    match sequential_lifelong {
        true => cfg.flow_decay.powf(SEQUENTIAL_LIFELONG_DECAY),
        false => cfg.flow_decay,
    }
}

/// The conflict resolution's state (resolve): the inheritance with its swap tables, or the
/// shield.
struct Resolution {
    shield: Shield,
    inheritance: Inheritance,
    tables: DistanceTables,
}

/// [`HybridConfig::step_budget_ms`]: what the last steps cost, the agent the next step
/// plans first (where the last one ran out of time), the last step's fallbacks and their
/// sums.
struct BudgetState {
    estimates: Estimates,
    plan_cursor: usize,
    fallbacks: Fallbacks,
    fallback_sums: Fallbacks,
}

impl Hybrid {
    pub fn new(
        setup: &PolicySetup,
        model: Arc<dyn PolicyNet>,
        cfg: HybridConfig,
    ) -> Result<Self, HybridError> {
        cfg.validate()?;
        let collision = setup.collision;
        let mut inheritance = Inheritance::new(collision == CollisionSystem::Soft);
        inheritance.index_order = collision == CollisionSystem::Priority;
        inheritance.knows_order = setup.on_target == OnTarget::Restart;
        inheritance.never_follow = collision == CollisionSystem::BlockBoth;
        inheritance.vanish = cfg.nearer_first && setup.on_target == OnTarget::Finish;
        inheritance.retry = cfg.retry;
        inheritance.reshuffle = cfg.reshuffle;
        inheritance.swap = cfg.swap;
        Ok(Hybrid {
            cfg,
            dims: setup.dims,
            fleet: DStarFleet::new(setup)?,
            history: vec![VecDeque::new(); setup.agents],
            occ: vec![u32::MAX; setup.dims.len()],
            brain: Brain::new(model, cfg.obstacles, cfg.sampling, setup.seed, setup.agents),
            adviser: None,
            // The fallback serves fleets whose arrived robots stay: where they leave
            // (`finish`) it did not pay (`rescue/`), and lifelong fleets keep it off.
            rescue: rescue::Rescue::new(
                collision,
                setup.on_target == OnTarget::Finish,
                setup.on_target != OnTarget::Nothing,
                setup.seed,
            ),
            rank: RankState {
                index_order: collision == CollisionSystem::Priority,
                rng: rand::SeedableRng::seed_from_u64(setup.seed ^ 0x7a4e),
                flow: FlowField::for_map(
                    cfg.flow,
                    flow_decay(
                        &cfg,
                        collision == CollisionSystem::Priority
                            && setup.on_target == OnTarget::Restart,
                    ),
                    setup.dims,
                    cfg.records_traffic(),
                ),
                flow_tables: FlowTables::default(),
                graded: cfg.graded && setup.on_target == OnTarget::Restart,
                lifelong: setup.on_target == OnTarget::Restart,
            },
            resolution: Resolution {
                shield: Shield::default(),
                inheritance,
                tables: DistanceTables::default(),
            },
            budget: BudgetState {
                estimates: Estimates::default(),
                plan_cursor: 0,
                fallbacks: Fallbacks::default(),
                fallback_sums: Fallbacks::default(),
            },
            decisions: Vec::new(),
            wanted: Vec::new(),
            last_goals: Vec::new(),
            stats: HybridStats::default(),
        })
    }

    /// The hybrid with `adviser` deciding for the agents it would run through the network
    /// (research: see [`Adviser`]).
    pub fn with_adviser(mut self, adviser: Box<dyn Adviser>) -> Self {
        self.adviser = Some(adviser);
        self
    }

    /// The decisions of the last step (one per agent of its observation).
    pub fn decisions(&self) -> &[Decision] {
        &self.decisions
    }
    pub fn hybrid_stats(&self) -> HybridStats {
        self.stats
    }
    /// What the last step's budget made it fall back to (all zero without a budget).
    pub fn fallbacks(&self) -> Fallbacks {
        self.budget.fallbacks
    }
    /// The fallbacks summed over every step since this controller was built or restored
    /// (see [`Hybrid::restore_fallbacks`]).
    pub fn fallback_sums(&self) -> Fallbacks {
        self.budget.fallback_sums
    }
    /// Puts back the sums of a durable session's snapshot.
    pub fn restore_fallbacks(&mut self, sums: Fallbacks) {
        self.budget.fallback_sums = sums;
    }
    pub fn brain_ms(&self) -> f64 {
        self.brain.infer_ms
    }
    /// The D* Lite half (knowledge, plans).
    pub fn fleet(&self) -> &DStarFleet {
        &self.fleet
    }

    /// Map changes reported from outside the agents' sensors (an operator, a controller):
    /// every agent hears them; plans repair at the next step.
    pub fn report_cells(&mut self, step: u32, cells: &[crate::knowledge::Delta]) {
        self.fleet.knowledge.report(step, cells);
    }

    /// Advances knowledge, loop history and counters by one step whose actions were
    /// decided earlier (a durable session replaying its log): no planning, no inference.
    /// The replayed agents' recurrent policy state starts afresh. `fallbacks` are what the
    /// step's budget fell back to when it was planned (it depended on the clock).
    pub fn replay(&mut self, obs: &FleetObs, decisions: Vec<Decision>, fallbacks: Fallbacks) {
        let n = obs.len();
        self.notice_lifelong(obs);
        self.fleet.observe(obs);
        while self.history.len() < n {
            self.history.push(VecDeque::new());
        }
        for i in 0..n {
            self.advance(obs, i);
        }
        for d in &decisions {
            self.count(d.reason);
            if d.reason == Reason::Stall {
                self.rescue.stats.agent_steps += 1;
            }
            if d.shielded {
                self.stats.shield_interventions += 1;
            }
        }
        self.stats.steps += 1;
        self.decisions = decisions;
        self.budget.fallbacks = fallbacks;
        self.budget.fallback_sums.add(&fallbacks);
    }

    /// An external fleet whose robots get new goals (a lifelong controller over REST, whose
    /// session runs with `on_target: nothing`) is planned as a lifelong one from the first
    /// goal change on: the graded ranking, the index order known to the inheritance, and
    /// under `priority` the slower decay of the traffic record, as for `on_target:
    /// restart` (an external `sequential` wfi_warehouse fleet through the adapter got 2.65
    /// goals a step without them, seeds 9000-9001, 128 robots).
    fn notice_lifelong(&mut self, obs: &FleetObs) {
        if self.rank.lifelong {
            return;
        }
        let changed = (0..obs.len().min(self.last_goals.len()))
            .any(|i| obs.active[i] && self.last_goals[i] != obs.goals[i]);
        self.last_goals.clone_from(&obs.goals);
        if !changed {
            return;
        }
        self.rank.lifelong = true;
        self.rank.graded = self.cfg.graded;
        self.resolution.inheritance.knows_order = true;
        if self.rank.index_order {
            let decay = flow_decay(&self.cfg, true);
            self.rank.flow =
                FlowField::for_map(self.cfg.flow, decay, self.dims, self.cfg.records_traffic());
        }
    }

    fn count(&mut self, reason: Reason) {
        match reason {
            Reason::Dstar => self.stats.dstar += 1,
            Reason::Crowded => self.stats.crowded += 1,
            Reason::Loop => self.stats.looped += 1,
            Reason::NoPath => self.stats.no_path += 1,
            // Counted by the fallback itself (`StallStats::agent_steps`).
            Reason::Stall => {}
        }
    }

    /// What the never-stuck fallback did, summed over this controller's steps (or since
    /// [`Hybrid::restore_stall_steps`]; a replayed step counts its driven agents only).
    pub fn stall_stats(&self) -> crate::fleet::StallStats {
        self.rescue.stats
    }

    /// Puts back a durable session's count of agent-steps the fallback drove.
    pub fn restore_stall_steps(&mut self, agent_steps: u64) {
        self.rescue.stats.agent_steps = agent_steps;
    }

    /// The controller's durable state: knowledge, loop history, counters, last decisions.
    /// Plans, distance tables and the policy's recurrent state are not part of it: they are
    /// rebuilt. The traffic record of [`HybridConfig::flow`] starts empty again.
    pub fn state(&self) -> HybridState {
        HybridState {
            knowledge: self.fleet.knowledge.clone(),
            history: self.history.clone(),
            stats: self.stats,
            decisions: self.decisions.clone(),
        }
    }

    /// Puts back a [`Hybrid::state`].
    pub fn restore(&mut self, st: HybridState) {
        self.fleet.set_knowledge(st.knowledge);
        self.history = st.history;
        self.stats = st.stats;
        self.decisions = st.decisions;
        for i in 0..self.history.len() {
            self.brain.reset(i);
        }
        // Tables were built on the knowledge and at the step counts just replaced.
        self.resolution.tables = DistanceTables::default();
        self.rank.flow_tables = FlowTables::default();
        let used = self.cfg.records_traffic();
        let decay = flow_decay(&self.cfg, self.rank.index_order && self.rank.lifelong);
        self.rank.flow = FlowField::for_map(self.cfg.flow, decay, self.dims, used);
        self.rescue.reset();
    }

    /// Forgets agent `i`'s plan, recurrent state and history (new goal, removal).
    pub fn reset_agent(&mut self, i: usize) {
        self.rescue.forget(i);
        if i < self.history.len() {
            self.fleet.retire(i);
            self.brain.reset(i);
            self.history[i].clear();
            self.resolution.tables.forget(i);
            self.rank.flow_tables.forget(i);
        }
    }
}

impl FleetPolicy for Hybrid {
    fn name(&self) -> &'static str {
        "chs"
    }
    fn act(&mut self, obs: &FleetObs, actions: &mut Vec<Action>) {
        if let Err(e) = self.step(obs, actions) {
            // Inference failed (it does not with a model that loaded): hold everyone.
            tracing::error!("chs: policy inference failed, all agents wait: {e}");
            actions.clear();
            actions.resize(obs.len(), Action::Wait);
        }
    }
    fn stats(&self) -> PolicyStats {
        PolicyStats {
            fallbacks: self.budget.fallback_sums,
            stalls: self.rescue.stats,
            ..self.fleet.stats()
        }
    }
    fn wanted(&self) -> &[Action] {
        &self.wanted
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::knowledge::ShareConfig;
    use crate::learned::FixedNet;
    use crate::maps::{parse_ascii, Instance};
    use crate::sim::{Env, SimConfig};

    /// An external fleet (`on_target: nothing`) whose robot gets a new goal is planned as
    /// a lifelong one from then on; one whose goals never change is not.
    #[test]
    fn a_goal_change_makes_an_external_fleet_lifelong() {
        let inst = Instance {
            grid: parse_ascii("......\n......\n......").unwrap(),
            starts: vec![Cell::new(0, 0), Cell::new(2, 0)],
            goals: vec![Cell::new(0, 5), Cell::new(2, 5)],
        };
        let sim = SimConfig {
            obs_radius: 2,
            on_target: OnTarget::Nothing,
            collision: CollisionSystem::Priority,
            max_steps: 50,
            seed: 1,
        };
        let mut env = Env::new(&inst, sim).unwrap();
        let setup = PolicySetup {
            dims: inst.grid.dims(),
            collision: CollisionSystem::Priority,
            on_target: OnTarget::Nothing,
            agents: 2,
            share: ShareConfig::default(),
            known: Some(&inst.grid),
            seed: 1,
        };
        let net = Arc::new(FixedNet::shipped_shape());
        let mut h = Hybrid::new(&setup, net, HybridConfig::default()).unwrap();
        let (mut obs, mut actions) = (FleetObs::default(), Vec::new());
        for _ in 0..3 {
            env.observe(&mut obs);
            h.act(&obs, &mut actions);
            env.step(&actions);
        }
        assert!(!h.rank.lifelong && !h.resolution.inheritance.knows_order);
        env.set_goal(0, Cell::new(1, 3)).unwrap();
        env.observe(&mut obs);
        h.act(&obs, &mut actions);
        assert!(h.rank.lifelong, "a new goal: lifelong");
        assert_eq!(h.rank.graded, HybridConfig::default().graded);
        assert!(h.resolution.inheritance.knows_order);
    }
}

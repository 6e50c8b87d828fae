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
mod distances;
mod flow;
mod flow_tables;
mod inherit;
mod network;
mod ranking;
mod rescue;
mod shield;

pub use adviser::Adviser;
use budget::{Deadlines, Estimates, Fallbacks};
use distances::DistanceTables;
pub use flow::{contraflow_distances, Around, ContraflowSearch, FlowField, FLOW_SCALE};
use flow_tables::FlowTables;
pub use inherit::{Inheritance, Terrain};
pub use shield::Shield;

pub use config::{
    CrowdPolicy, HiddenUpkeep, HybridConfig, HybridError, Ranking, Reason, DEFAULT_FLOW,
    DEFAULT_FLOW_DECAY, DEFAULT_FLOW_REFRESH, DEFAULT_GUIDANCE,
};

use crate::fleet::{DStarFleet, FleetPolicy, PolicySetup, PolicyStats};
use crate::grid::{Action, Cell, Dims, Passability};
use crate::learned::brain::Brain;
use crate::learned::{PolicyError, PolicyNet};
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

/// The hybrid controller for one fleet.
pub struct Hybrid {
    cfg: HybridConfig,
    dims: Dims,
    fleet: DStarFleet,
    brain: Brain,
    shield: Shield,
    inheritance: Inheritance,
    tables: DistanceTables,
    history: Vec<VecDeque<Cell>>,
    decisions: Vec<Decision>,
    stats: HybridStats,
    occ: Vec<u32>,
    /// The executor moves agents one at a time in index order (`priority`).
    index_order: bool,
    /// Draws the random ties of [`Ranking::Progress`] (seeded by the setup, so a run with
    /// the same seed repeats exactly).
    rng: rand_chacha::ChaCha8Rng,
    /// The fleet's recent moves, for [`HybridConfig::flow`].
    flow: FlowField,
    flow_tables: FlowTables,
    /// [`HybridConfig::step_budget_ms`]: what the last steps cost, the agent the next
    /// step plans first (where the last one ran out of time), the last step's fallbacks and
    /// their sums.
    estimates: Estimates,
    plan_cursor: usize,
    fallbacks: Fallbacks,
    fallback_sums: Fallbacks,
    /// Decides in place of the network when set ([`Hybrid::with_adviser`]).
    adviser: Option<Box<dyn Adviser>>,
    /// [`HybridConfig::graded`], for lifelong fleets (`on_target: restart`) only.
    graded: bool,
    /// The never-stuck fallback: stalled groups solved by a complete search.
    rescue: rescue::Rescue,
}

impl Hybrid {
    pub fn new(
        setup: &PolicySetup,
        model: Arc<dyn PolicyNet>,
        cfg: HybridConfig,
    ) -> Result<Self, HybridError> {
        cfg.validate()?;
        Ok(Hybrid {
            cfg,
            dims: setup.dims,
            fleet: DStarFleet::new(setup)?,
            brain: Brain::new(model, cfg.obstacles, cfg.sampling, setup.seed, setup.agents),
            shield: Shield::default(),
            inheritance: {
                let mut inh = Inheritance::new(setup.collision == CollisionSystem::Soft);
                inh.index_order = setup.collision == CollisionSystem::Priority;
                inh.never_follow = setup.collision == CollisionSystem::BlockBoth;
                inh.vanish = cfg.nearer_first && setup.on_target == OnTarget::Finish;
                inh.retry = cfg.retry;
                inh.reshuffle = cfg.reshuffle;
                inh.swap = cfg.swap;
                inh
            },
            tables: DistanceTables::default(),
            history: vec![VecDeque::new(); setup.agents],
            decisions: Vec::new(),
            stats: HybridStats::default(),
            occ: vec![u32::MAX; setup.dims.len()],
            index_order: setup.collision == CollisionSystem::Priority,
            rng: rand::SeedableRng::seed_from_u64(setup.seed ^ 0x7a4e),
            flow: FlowField::for_map(cfg.flow, cfg.flow_decay, setup.dims, cfg.records_traffic()),
            flow_tables: FlowTables::default(),
            estimates: Estimates::default(),
            plan_cursor: 0,
            fallbacks: Fallbacks::default(),
            fallback_sums: Fallbacks::default(),
            adviser: None,
            graded: cfg.graded && setup.on_target == OnTarget::Restart,
            // The fallback serves fleets whose arrived robots stay: where they leave
            // (`finish`) it did not pay (rescue.rs), and lifelong fleets keep it off.
            rescue: rescue::Rescue::new(
                setup.collision,
                setup.on_target == OnTarget::Finish,
                setup.on_target != OnTarget::Nothing,
                setup.seed,
            ),
        })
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
        self.fallbacks
    }
    /// The fallbacks summed over every step since this controller was built or restored
    /// (see [`Hybrid::restore_fallbacks`]).
    pub fn fallback_sums(&self) -> Fallbacks {
        self.fallback_sums
    }
    /// Puts back the sums of a durable session's snapshot.
    pub fn restore_fallbacks(&mut self, sums: Fallbacks) {
        self.fallback_sums = sums;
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
        self.fallbacks = fallbacks;
        self.fallback_sums.add(&fallbacks);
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
        self.tables = DistanceTables::default();
        self.flow_tables = FlowTables::default();
        let used = self.cfg.records_traffic();
        self.flow = FlowField::for_map(self.cfg.flow, self.cfg.flow_decay, self.dims, used);
        self.rescue.reset();
    }

    /// Forgets agent `i`'s plan, recurrent state and history (new goal, removal).
    pub fn reset_agent(&mut self, i: usize) {
        self.rescue.forget(i);
        if i < self.history.len() {
            self.fleet.retire(i);
            self.brain.reset(i);
            self.history[i].clear();
            self.tables.forget(i);
            self.flow_tables.forget(i);
        }
    }

    /// Agent `i`'s position history one step on. An inactive agent's plan, recurrent
    /// state and history are dropped (`None`); an active one's answer says whether it is
    /// back where it was `loop_lag` steps ago having been elsewhere in between (with loop
    /// detection on): standing still is waiting, not looping.
    fn advance(&mut self, obs: &FleetObs, i: usize) -> Option<bool> {
        if !obs.active[i] {
            self.fleet.retire(i);
            self.brain.reset(i);
            self.history[i].clear();
            self.tables.forget(i);
            self.flow_tables.forget(i);
            return None;
        }
        let lag = self.cfg.loop_lag;
        let h = &mut self.history[i];
        h.push_front(obs.positions[i]);
        h.truncate(lag + 1);
        let back = h.len() > lag && h[0] == h[lag];
        Some(self.cfg.loop_detection && back && h.range(1..lag).any(|&c| c != h[0]))
    }

    /// Other active agents within the crowd range of agent `i`.
    fn crowd(&self, obs: &FleetObs, i: usize) -> usize {
        let r = self.cfg.crowd_range as i64;
        let p = obs.positions[i];
        let mut n = 0;
        for dr in -r..=r {
            for dc in -r..=r {
                let (row, col) = (p.row as i64 + dr, p.col as i64 + dc);
                if (dr, dc) == (0, 0)
                    || row < 0
                    || col < 0
                    || row >= self.dims.height as i64
                    || col >= self.dims.width as i64
                {
                    continue;
                }
                if self.occ[self.dims.idx(Cell::new(row as u32, col as u32)) as usize] != u32::MAX {
                    n += 1;
                }
            }
        }
        n
    }

    /// The never-stuck fallback's stage: the cell each agent of a stalled group is sent to
    /// (`None` for everyone else), with its reason and proposal set to the fallback's.
    fn drive_stalled(
        &mut self,
        obs: &FleetObs,
        deadlines: Option<Deadlines>,
        reasons: &mut [Reason],
        actions: &mut [Action],
    ) -> Vec<Option<Cell>> {
        if !(self.cfg.rescue && self.cfg.inherit) {
            return vec![None; obs.len()];
        }
        self.rescue.track(obs, &self.fleet);
        let until = deadlines.map(|d| d.tables);
        let driven = self
            .rescue
            .next_cells(obs, &self.fleet, obs.step, until.is_some(), || {
                until.is_none_or(|t| std::time::Instant::now() < t)
            });
        for (i, cell) in driven.iter().enumerate() {
            if let Some(c) = *cell {
                reasons[i] = Reason::Stall;
                actions[i] = Action::between(obs.positions[i], c).unwrap_or(Action::Wait);
            }
        }
        driven
    }

    /// One step: decisions for every agent, the shield applied.
    pub fn step(&mut self, obs: &FleetObs, actions: &mut Vec<Action>) -> Result<(), PolicyError> {
        let n = obs.len();
        let ms = |a: std::time::Instant, b: std::time::Instant| (b - a).as_secs_f64() * 1e3;
        let t0 = std::time::Instant::now();
        self.fleet.observe(obs);
        let t1 = std::time::Instant::now();
        let deadlines: Option<Deadlines> = self.cfg.step_budget_ms.map(|b| {
            let live = obs.active.iter().filter(|a| **a).count();
            self.estimates.deadlines(t0, t1, b, live)
        });
        let mut fb = Fallbacks {
            budgeted_steps: deadlines.is_some() as u64,
            ..Fallbacks::default()
        };
        // Agents with no plan this step because the budget ran out before their first
        // search: they rank their moves by the Manhattan distance.
        let mut unplanned = vec![false; n];
        while self.history.len() < n {
            self.history.push(VecDeque::new());
        }
        for i in 0..n {
            if obs.active[i] {
                self.occ[self.dims.idx(obs.positions[i]) as usize] = i as u32;
            }
        }
        actions.clear();
        actions.resize(n, Action::Wait);
        let mut reasons = vec![Reason::Dstar; n];
        let mut planned: Vec<Option<Cell>> = vec![None; n];
        let mut probs: Vec<Option<[f32; 5]>> = vec![None; n];
        let mut policy_agents = Vec::new();
        // Under a budget, planning starts where the last step ran out of time.
        let first = match deadlines {
            Some(_) if n > 0 => self.plan_cursor % n,
            _ => 0,
        };
        let mut out_of_time = false;
        for k in 0..n {
            let i = (first + k) % n;
            let Some(looped) = self.advance(obs, i) else {
                continue;
            };
            if obs.is_held(i) {
                // Held: it stands still and is not trying to go anywhere (not looping).
                continue;
            }
            // A robot parked on its goal is where it wants to be, not looping.
            let looped = looped && obs.positions[i] != obs.goals[i];
            // D* Lite runs for every agent, so that its plan is current whenever the agent
            // comes back from the policy (and so that inheritance can rank by it).
            if let (Some(d), false) = (deadlines, out_of_time) {
                if std::time::Instant::now() >= d.plan {
                    out_of_time = true;
                    self.plan_cursor = i;
                }
            }
            let mut next = None;
            if !out_of_time {
                let until = deadlines.map(|d| d.plan);
                match self
                    .fleet
                    .plan_until(i, obs.positions[i], obs.goals[i], until)
                {
                    Some(cell) => next = Some(cell),
                    None => {
                        // Its search ran out of time: it goes on at this agent's next turn.
                        out_of_time = true;
                        self.plan_cursor = i;
                    }
                }
            }
            let next = if let Some(next) = next {
                next
            } else {
                match self.fleet.follow(i, obs.positions[i], obs.goals[i]) {
                    Some(next) => {
                        fb.kept_plan += 1;
                        next
                    }
                    None => {
                        fb.no_plan += 1;
                        unplanned[i] = true;
                        // Not "no path": it has not been searched for yet.
                        Some(obs.positions[i])
                    }
                }
            };
            planned[i] = next;
            let reason = if self.crowd(obs, i) > self.cfg.crowd_threshold {
                Reason::Crowded
            } else {
                match next {
                    None => Reason::NoPath,
                    Some(_) if looped => Reason::Loop,
                    Some(next) => {
                        actions[i] = if next != obs.positions[i] && !obs.sees_agent_at(i, next) {
                            Action::between(obs.positions[i], next).unwrap_or(Action::Wait)
                        } else {
                            Action::Wait
                        };
                        Reason::Dstar
                    }
                }
            };
            if reason.is_policy() && self.cfg.crowd_policy == CrowdPolicy::Planner {
                // The planner-only variant: D* Lite's move, resolved by the shield/inheritance.
                if let Some(n) = next {
                    actions[i] = Action::between(obs.positions[i], n).unwrap_or(Action::Wait);
                }
            }
            reasons[i] = reason;
        }
        let driven = self.drive_stalled(obs, deadlines, &mut reasons, actions);
        for (i, &reason) in reasons.iter().enumerate() {
            if obs.active[i] && !obs.is_held(i) {
                self.count(reason);
            }
        }
        let t2 = std::time::Instant::now();
        if self.cfg.inherit {
            // The swap tables follow this step's flips while the log still holds them.
            self.tables.follow(&self.fleet);
        }
        // The progress ranking's keys (and the contraflow tables they read), before
        // inference: they tell which agents the network can help.
        let progress = self.cfg.inherit && self.cfg.ranking.by_progress();
        if progress {
            self.flow_tables.begin_step(self.stats.steps);
        }
        self.flow_tables.set_deadline(deadlines.map(|d| d.tables));
        let mut keys: Vec<Vec<ranking::Key>> = Vec::with_capacity(n);
        for i in 0..n {
            if !(progress && obs.active[i] && !obs.is_held(i)) {
                keys.push(Vec::new());
                continue;
            }
            keys.push(self.progress_keys(obs, i, unplanned[i]));
            if unplanned[i] && reasons[i] == Reason::Dstar {
                // Its proposal: the best move by the Manhattan distance.
                actions[i] = ranking::best_action(&keys[i]);
            }
        }
        fb.flow_postponed = self.flow_tables.take_postponed();
        let learned = self.cfg.crowd_policy == CrowdPolicy::Learned;
        for i in 0..n {
            if !obs.active[i] || obs.is_held(i) || !learned || driven[i].is_some() {
                continue;
            }
            let all = self.cfg.upkeep == HiddenUpkeep::All;
            let ks = progress.then_some(keys[i].as_slice());
            if all || (reasons[i].is_policy() && ranking::needs_network(&self.cfg, ks)) {
                policy_agents.push(i);
            } else if reasons[i].is_policy() {
                // Its best option is unique: the network could not change it, and that
                // option is its proposal.
                actions[i] = ranking::best_action(&keys[i]);
            }
        }
        let t_keys = std::time::Instant::now();
        let infer_before = self.brain.infer_ms;
        let left_out =
            self.network(obs, policy_agents, deadlines, &reasons, actions, &mut probs)?;
        for &i in &left_out {
            // Left out by the budget: the planner's move (the best by the ranking's keys).
            if reasons[i].is_policy() {
                actions[i] = match (keys[i].is_empty(), planned[i]) {
                    (true, Some(n)) => Action::between(obs.positions[i], n).unwrap_or(Action::Wait),
                    _ => ranking::best_action(&keys[i]),
                };
            }
        }
        fb.no_network = left_out.len() as u64;
        let t3 = std::time::Instant::now();
        let swap_ms_before = self.tables.build_ms;
        // Each agent's own proposal (its planner's move or the policy's draw), to tell
        // where the conflict resolution overrode it.
        let proposed = actions.clone();
        if self.cfg.inherit {
            let ranked: Vec<Vec<Cell>> = (0..n)
                .map(|i| {
                    if obs.is_held(i) {
                        vec![obs.positions[i]]
                    } else if let Some(c) = driven[i] {
                        vec![c]
                    } else if obs.active[i] {
                        let policy = probs[i].map(|p| (actions[i], p));
                        let k = std::mem::take(&mut keys[i]);
                        let mut r = self.ranked_options(obs, i, planned[i], policy, k);
                        // Out of a stalled group's way.
                        let dims = self.dims;
                        r.retain(|&c| c == obs.positions[i] || !self.rescue.reserved(dims.idx(c)));
                        r
                    } else {
                        Vec::new()
                    }
                })
                .collect();
            let dist: Vec<u32> = (0..n)
                .map(|i| {
                    if obs.active[i] {
                        self.fleet
                            .cost_to_goal(i, obs.positions[i])
                            .unwrap_or(u32::MAX)
                    } else {
                        u32::MAX
                    }
                })
                .collect();
            let terrain = distances::KnownTerrain {
                dims: self.dims,
                fleet: &self.fleet,
                goals: &obs.goals,
                tables: std::cell::RefCell::new(&mut self.tables),
                deadline: deadlines.map(|d| d.resolve),
                skipped: std::cell::Cell::new(0),
            };
            self.inheritance.urgent.clear();
            self.inheritance
                .urgent
                .extend(driven.iter().map(|c| c.is_some()));
            let (a, _first_choice_overridden) = self.inheritance.resolve(
                self.dims,
                &obs.positions,
                &obs.goals,
                &obs.active,
                &ranked,
                &dist,
                Some(&terrain),
            );
            fb.swap_skipped = terrain.skipped.get();
            *actions = a;
        } else if self.cfg.shield {
            let fleet = &self.fleet;
            self.shield
                .apply(self.dims, &obs.positions, &obs.active, actions, |i, c| {
                    fleet.knowledge.view(i).is_blocked(c)
                });
        }
        let shielded: Vec<bool> = (0..n)
            .map(|i| obs.active[i] && actions[i] != proposed[i])
            .collect();
        // The decisions' own count, so that a replayed log counts the same.
        self.stats.shield_interventions += shielded.iter().filter(|s| **s).count() as u64;
        if self.cfg.records_traffic() {
            let from: Vec<u32> = (0..n)
                .map(|i| match obs.active[i] {
                    true => self.dims.idx(obs.positions[i]),
                    false => u32::MAX,
                })
                .collect();
            self.flow.record(self.dims, &from, actions);
        }
        for i in 0..n {
            if obs.active[i] {
                self.occ[self.dims.idx(obs.positions[i]) as usize] = u32::MAX;
            }
        }
        let t4 = std::time::Instant::now();
        self.stats.fuse_ms += ms(t0, t1);
        self.stats.plan_ms += ms(t1, t2);
        self.stats.keys_ms += ms(t2, t_keys);
        self.stats.policy_ms += ms(t_keys, t3);
        self.stats.infer_ms += self.brain.infer_ms - infer_before;
        self.stats.shield_ms += ms(t3, t4);
        self.stats.steps += 1;
        if deadlines.is_some() {
            let live = obs.active.iter().filter(|a| **a).count();
            let swap_ms = self.tables.build_ms - swap_ms_before;
            self.estimates
                .learn((ms(t3, t4) - swap_ms).max(0.0), live, 0.0, 0);
            fb.cut_steps = fb.any() as u64;
        }
        self.fallbacks = fb;
        self.fallback_sums.add(&fb);
        self.decisions = (0..n)
            .map(|i| Decision {
                action: actions[i],
                reason: reasons[i],
                shielded: shielded[i],
            })
            .collect();
        Ok(())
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
            fallbacks: self.fallback_sums,
            stalls: self.rescue.stats,
            ..self.fleet.stats()
        }
    }
}

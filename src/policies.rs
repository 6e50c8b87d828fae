//! Fleet policies behind one trait: what the hybrid controller, `chs bench` and the
//! service call once per step to turn the fleet's observations into a joint action.
//!
//! - `dstar`: incremental D* Lite per agent on its knowledge; waits when the next cell
//!   holds a visible agent.
//! - `astar-replan`: A* from scratch per agent per step, which is what the CHS authors'
//!   Python code does in effect (their D* Lite is reset before every call).
//! - `pibt`: full-information centralised PIBT, collision-free by construction: the
//!   quality reference and the expert the learned policy imitates.

use crate::grid::{Action, Cell, Dims, Grid};
use crate::hybrid::{Hybrid, HybridConfig};
use crate::knowledge::{Delta, FleetKnowledge, ShareConfig, Traffic};
use crate::planners::{lacam, AStar, DStarLite, FollowRule, Pibt};
use crate::policy::onnx::PolicyModel;
use crate::policy::EpomPolicy;
use crate::sim::FleetObs;
use serde::{Deserialize, Serialize};
use std::sync::Arc;

/// The policies `chs bench --policy` accepts.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, Serialize, Deserialize, clap::ValueEnum)]
#[serde(rename_all = "kebab-case")]
pub enum PolicyKind {
    Dstar,
    AstarReplan,
    Pibt,
    Lacam,
    /// The learned policy alone.
    Epom,
    /// The CHS hybrid: D* Lite, the learned policy when crowded / looping / no path, shield.
    Chs,
}

impl PolicyKind {
    pub fn name(self) -> &'static str {
        match self {
            PolicyKind::Dstar => "dstar",
            PolicyKind::AstarReplan => "astar-replan",
            PolicyKind::Pibt => "pibt",
            PolicyKind::Lacam => "lacam",
            PolicyKind::Epom => "epom",
            PolicyKind::Chs => "chs",
        }
    }

    /// Whether the policy needs the learned model.
    pub fn needs_model(self) -> bool {
        matches!(self, PolicyKind::Epom | PolicyKind::Chs)
    }
}

/// Counters a policy reports after (or during) an episode.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
pub struct PolicyStats {
    /// Search nodes expanded by the planners.
    pub expansions: u64,
    /// Shared-map traffic.
    pub traffic: Traffic,
    /// Bytes of planner and knowledge state at the time of the call.
    pub memory_bytes: u64,
}

/// A policy for a whole fleet.
pub trait FleetPolicy: Send {
    fn name(&self) -> &'static str;
    /// Fills `actions` (one per agent of `obs`; inactive agents get `Wait`).
    fn act(&mut self, obs: &FleetObs, actions: &mut Vec<Action>);
    /// The true map changed (dynamic obstacles). Only full-information policies and the
    /// `full` knowledge mode use this; the others discover changes by observing.
    fn map_changed(&mut self, _changes: &[(Cell, bool)]) {}
    fn stats(&self) -> PolicyStats;
}

/// What a policy is built from.
pub struct PolicySetup<'a> {
    pub dims: Dims,
    /// The executor's collision system: full-information planners propose only moves it
    /// carries out.
    pub collision: crate::sim::CollisionSystem,
    /// What happens to an arrived agent: full-information planners plan for it.
    pub on_target: crate::sim::OnTarget,
    pub agents: usize,
    pub share: ShareConfig,
    /// The map known up front: required by `full` knowledge and by `pibt`.
    pub known: Option<&'a Grid>,
    pub seed: u64,
    /// The learned policy (required by `epom` and `chs`).
    pub model: Option<Arc<PolicyModel>>,
    /// The hybrid controller's switches (for `chs`; `epom` reads sampling and obstacles).
    pub hybrid: HybridConfig,
}

/// Builds the policy `kind`.
pub fn make(kind: PolicyKind, setup: &PolicySetup) -> Result<Box<dyn FleetPolicy>, String> {
    Ok(match kind {
        PolicyKind::Dstar => Box::new(DStarPolicy::new(setup)?),
        PolicyKind::AstarReplan => Box::new(AStarReplanPolicy::new(setup)?),
        PolicyKind::Pibt => Box::new(PibtPolicy::new(setup)?),
        PolicyKind::Lacam => Box::new(LacamPolicy::new(setup)?),
        PolicyKind::Epom | PolicyKind::Chs => {
            let model = setup
                .model
                .clone()
                .ok_or("this policy needs the learned model (--model)")?;
            if kind == PolicyKind::Epom {
                Box::new(EpomPolicy::new(
                    setup,
                    model,
                    setup.hybrid.obstacles,
                    setup.hybrid.sampling,
                )?)
            } else {
                Box::new(Hybrid::new(setup, model, setup.hybrid)?)
            }
        }
    })
}

/// Per-agent D* Lite over the fleet's knowledge. Also the D* Lite half of the hybrid.
#[derive(Clone)]
pub struct DStarFleet {
    dims: Dims,
    pub knowledge: FleetKnowledge,
    planners: Vec<Option<DStarLite>>,
    /// Per agent: how many times its view changed passability (for caches built on it).
    epochs: Vec<u64>,
    retired_expansions: u64,
}

impl DStarFleet {
    pub fn new(setup: &PolicySetup) -> Result<Self, String> {
        Ok(DStarFleet {
            dims: setup.dims,
            knowledge: FleetKnowledge::new(setup.share, setup.dims, setup.agents, setup.known)?,
            planners: (0..setup.agents).map(|_| None).collect(),
            epochs: vec![0; setup.agents],
            retired_expansions: 0,
        })
    }

    /// Fuses this step's observations (own sensing, then the share round).
    pub fn observe(&mut self, obs: &FleetObs) {
        while self.knowledge.agents() < obs.len() {
            self.knowledge.add_agent();
            self.planners.push(None);
            self.epochs.push(0);
        }
        self.knowledge.observe(obs);
        self.knowledge.share(obs.step, &obs.positions, &obs.active);
    }

    /// Brings agent `i`'s plan up to date and returns its next cell, or `None` when its
    /// goal is unreachable on its knowledge.
    pub fn plan(&mut self, i: usize, pos: Cell, goal: Cell) -> Option<Cell> {
        let (p, g) = (self.dims.idx(pos), self.dims.idx(goal));
        let planner = self.planners[i].get_or_insert_with(|| DStarLite::new(self.dims, p, g));
        if planner.goal() != g {
            planner.set_goal(g);
        }
        planner.move_to(p);
        let changes = self.knowledge.take_changes(i);
        if !changes.is_empty() {
            self.epochs[i] += 1;
        }
        let view = self.knowledge.view(i);
        planner.notify_changed(view, &changes);
        let next = planner.compute(view).and_then(|_| planner.next_step(view));
        self.knowledge.return_buffer(i, changes);
        next.map(|n| self.dims.cell(n))
    }

    /// A number that changes whenever a cell of agent `i`'s view flips passability (as
    /// seen by [`DStarFleet::plan`]): what was computed on the view with the same number
    /// still holds.
    pub fn view_epoch(&self, i: usize) -> u64 {
        self.epochs.get(i).copied().unwrap_or(0)
    }

    /// Agent `i`'s D* Lite estimate of the cost from `cell` to its goal (`None` before
    /// its first plan or when unknown).
    pub fn cost_to_goal(&self, i: usize, cell: Cell) -> Option<u32> {
        let p = self.planners.get(i)?.as_ref()?;
        let c = p.cost_to_goal(self.dims.idx(cell));
        (c < crate::planners::INF).then_some(c)
    }

    /// The current planned path of agent `i` (for display), at most `max_len` cells.
    pub fn path(&self, i: usize, max_len: usize) -> Vec<Cell> {
        match &self.planners[i] {
            Some(p) => p
                .path(self.knowledge.view(i), max_len)
                .into_iter()
                .map(|c| self.dims.cell(c))
                .collect(),
            None => Vec::new(),
        }
    }

    /// Replaces the knowledge (a durable session restored from a snapshot); plans are
    /// rebuilt from it at the next step.
    pub fn set_knowledge(&mut self, knowledge: FleetKnowledge) {
        self.planners = (0..knowledge.agents()).map(|_| None).collect();
        self.epochs = (0..knowledge.agents())
            .map(|i| self.epochs.get(i).map_or(0, |e| e + 1))
            .collect();
        self.knowledge = knowledge;
    }

    /// Frees agent `i`'s planner (it arrived or left).
    pub fn retire(&mut self, i: usize) {
        if let Some(p) = self.planners[i].take() {
            self.retired_expansions += p.expansions();
        }
    }

    pub fn stats(&self) -> PolicyStats {
        let live = self.planners.iter().flatten();
        PolicyStats {
            expansions: self.retired_expansions + live.clone().map(|p| p.expansions()).sum::<u64>(),
            traffic: self.knowledge.traffic(),
            memory_bytes: (self.knowledge.bytes() + live.map(|p| p.memory_bytes()).sum::<usize>())
                as u64,
        }
    }

    fn map_changed(&mut self, step: u32, changes: &[(Cell, bool)]) {
        report_if_full(&mut self.knowledge, self.dims, step, changes);
    }
}

/// In `full` knowledge mode the true map is known, so world changes reach every agent at
/// once; in the other modes agents discover them by observing.
fn report_if_full(knowledge: &mut FleetKnowledge, dims: Dims, step: u32, changes: &[(Cell, bool)]) {
    if knowledge.config().mode == crate::knowledge::KnowledgeMode::Full {
        let deltas: Vec<Delta> = changes
            .iter()
            .map(|&(c, b)| Delta {
                cell: dims.idx(c),
                blocked: b,
            })
            .collect();
        knowledge.report(step, &deltas);
    }
}

/// The actions that take each agent from `positions` to `next` (waits where not adjacent).
fn moves_to(positions: &[Cell], next: &[Cell], actions: &mut Vec<Action>) {
    actions.clear();
    actions.extend(
        next.iter()
            .zip(positions)
            .map(|(&n, &p)| Action::between(p, n).unwrap_or(Action::Wait)),
    );
}

/// Applies world changes to a full-information policy's copy of the true map.
fn apply_to_truth(grid: &mut Grid, pibt: Option<&mut Pibt>, changes: &[(Cell, bool)]) {
    for &(c, b) in changes {
        let i = grid.idx(c);
        grid.set_blocked(i, b);
    }
    if let Some(p) = pibt {
        p.refresh_distances(grid);
    }
}

/// Turns a planned next cell into an action, waiting when a visible agent stands there.
fn action_towards(obs: &FleetObs, i: usize, next: Option<Cell>) -> Action {
    match next {
        Some(n) if n != obs.positions[i] && !obs.sees_agent_at(i, n) => {
            Action::between(obs.positions[i], n).unwrap_or(Action::Wait)
        }
        _ => Action::Wait,
    }
}

/// `dstar`: every agent follows its own incremental D* Lite plan.
#[derive(Clone)]
pub struct DStarPolicy {
    fleet: DStarFleet,
    step: u32,
}

impl DStarPolicy {
    pub fn new(setup: &PolicySetup) -> Result<Self, String> {
        Ok(DStarPolicy {
            fleet: DStarFleet::new(setup)?,
            step: 0,
        })
    }
}

impl FleetPolicy for DStarPolicy {
    fn name(&self) -> &'static str {
        "dstar"
    }
    fn act(&mut self, obs: &FleetObs, actions: &mut Vec<Action>) {
        self.step = obs.step;
        self.fleet.observe(obs);
        actions.clear();
        for i in 0..obs.len() {
            if !obs.active[i] {
                self.fleet.retire(i);
                actions.push(Action::Wait);
                continue;
            }
            let next = self.fleet.plan(i, obs.positions[i], obs.goals[i]);
            actions.push(action_towards(obs, i, next));
        }
    }
    fn map_changed(&mut self, changes: &[(Cell, bool)]) {
        self.fleet.map_changed(self.step, changes);
    }
    fn stats(&self) -> PolicyStats {
        self.fleet.stats()
    }
}

/// `astar-replan`: A* from scratch for every agent at every step.
pub struct AStarReplanPolicy {
    dims: Dims,
    knowledge: FleetKnowledge,
    astar: AStar,
    step: u32,
}

impl AStarReplanPolicy {
    pub fn new(setup: &PolicySetup) -> Result<Self, String> {
        Ok(AStarReplanPolicy {
            dims: setup.dims,
            knowledge: FleetKnowledge::new(setup.share, setup.dims, setup.agents, setup.known)?,
            astar: AStar::default(),
            step: 0,
        })
    }
}

impl FleetPolicy for AStarReplanPolicy {
    fn name(&self) -> &'static str {
        "astar-replan"
    }
    fn act(&mut self, obs: &FleetObs, actions: &mut Vec<Action>) {
        self.step = obs.step;
        while self.knowledge.agents() < obs.len() {
            self.knowledge.add_agent();
        }
        self.knowledge.observe(obs);
        self.knowledge.share(obs.step, &obs.positions, &obs.active);
        actions.clear();
        for i in 0..obs.len() {
            let _ = self.knowledge.take_changes(i);
            if !obs.active[i] {
                actions.push(Action::Wait);
                continue;
            }
            let (p, g) = (self.dims.idx(obs.positions[i]), self.dims.idx(obs.goals[i]));
            let next = self
                .astar
                .cost_only(self.knowledge.view(i), p, g)
                .map(|_| self.dims.cell(self.astar.first_step(p, g)));
            actions.push(action_towards(obs, i, next));
        }
    }
    fn map_changed(&mut self, changes: &[(Cell, bool)]) {
        report_if_full(&mut self.knowledge, self.dims, self.step, changes);
    }
    fn stats(&self) -> PolicyStats {
        PolicyStats {
            expansions: self.astar.expansions,
            traffic: self.knowledge.traffic(),
            memory_bytes: self.knowledge.bytes() as u64,
        }
    }
}

/// `pibt`: full-information PIBT on the true map.
pub struct PibtPolicy {
    grid: Grid,
    /// Whether the executor carries out rotations (only `soft` does); PIBT plans none
    /// where it does not.
    rotations: bool,
    /// Arrived agents leave the map (`on_target = finish`).
    vanish: bool,
    pibt: Option<Pibt>,
    seed: u64,
    pos: Vec<u32>,
}

impl PibtPolicy {
    pub fn new(setup: &PolicySetup) -> Result<Self, String> {
        let grid = setup
            .known
            .ok_or("pibt is a full-information policy: it needs the true map")?
            .clone();
        Ok(PibtPolicy {
            grid,
            rotations: setup.collision == crate::sim::CollisionSystem::Soft,
            vanish: setup.on_target == crate::sim::OnTarget::Finish,
            pibt: None,
            seed: setup.seed,
            pos: Vec::new(),
        })
    }

    /// Next cells for every agent (the expert's labels for the learned policy).
    pub fn next_cells(&mut self, obs: &FleetObs) -> Vec<Cell> {
        let d = self.grid.dims();
        let goals: Vec<u32> = obs.goals.iter().map(|c| d.idx(*c)).collect();
        let pibt = self.pibt.get_or_insert_with(|| {
            Pibt::new(&self.grid, &goals, self.seed)
                .with_rotations(self.rotations)
                .with_vanishing(self.vanish)
        });
        for (i, &g) in goals.iter().enumerate() {
            if pibt.goal(i) != Some(g) {
                pibt.set_goal(&self.grid, i, g);
            }
        }
        self.pos.clear();
        self.pos.extend(obs.positions.iter().map(|c| d.idx(*c)));
        pibt.step(&self.grid, &self.pos, &obs.active)
            .into_iter()
            .map(|c| d.cell(c))
            .collect()
    }
}

impl FleetPolicy for PibtPolicy {
    fn name(&self) -> &'static str {
        "pibt"
    }
    fn act(&mut self, obs: &FleetObs, actions: &mut Vec<Action>) {
        let next = self.next_cells(obs);
        moves_to(&obs.positions, &next, actions);
    }
    fn map_changed(&mut self, changes: &[(Cell, bool)]) {
        apply_to_truth(&mut self.grid, self.pibt.as_mut(), changes);
    }
    fn stats(&self) -> PolicyStats {
        PolicyStats::default()
    }
}

/// `lacam`: full-information LaCAM. It plans the whole episode once, then executes the
/// plan one configuration at a time: an agent that the collision system held back (under
/// `priority`, following a higher index) simply tries again at the next step while the
/// others wait at the configuration. It replans when the world deviates (dynamic
/// obstacles, new goals) and falls back to a PIBT step while no plan is found.
pub struct LacamPolicy {
    grid: Grid,
    rotations: bool,
    vanish: bool,
    rule: FollowRule,
    pibt: Option<Pibt>,
    seed: u64,
    plan: Vec<Vec<u32>>,
    at: usize,
    goals: Vec<u32>,
    stuck: u32,
    last_pos: Vec<u32>,
    retry_at: u32,
    /// Plans computed (1 when the first plan held to the end).
    pub plans: u32,
}

impl LacamPolicy {
    pub fn new(setup: &PolicySetup) -> Result<Self, String> {
        let grid = setup
            .known
            .ok_or("lacam is a full-information policy: it needs the true map")?
            .clone();
        Ok(LacamPolicy {
            grid,
            rotations: setup.collision == crate::sim::CollisionSystem::Soft,
            vanish: setup.on_target == crate::sim::OnTarget::Finish,
            rule: FollowRule::Any,
            pibt: None,
            seed: setup.seed,
            plan: Vec::new(),
            at: 0,
            goals: Vec::new(),
            stuck: 0,
            last_pos: Vec::new(),
            retry_at: 0,
            plans: 0,
        })
    }

    fn consistent(&self, pos: &[u32], active: &[bool]) -> bool {
        if self.plan.is_empty() {
            return false;
        }
        let cur = &self.plan[self.at];
        let nxt = self.plan.get(self.at + 1).unwrap_or(cur);
        (0..pos.len()).all(|i| {
            if !active[i] {
                cur[i] == lacam::GONE || nxt[i] == lacam::GONE
            } else {
                cur[i] == pos[i] || nxt[i] == pos[i]
            }
        })
    }

    /// Next cells for every agent (the expert's labels for the learned policy).
    pub fn next_cells(&mut self, obs: &FleetObs) -> Vec<Cell> {
        let d = self.grid.dims();
        let goals: Vec<u32> = obs.goals.iter().map(|c| d.idx(*c)).collect();
        let pos: Vec<u32> = obs.positions.iter().map(|c| d.idx(*c)).collect();
        let mut replan = goals != self.goals;
        {
            let (rotations, rule, vanish) = (self.rotations, self.rule, self.vanish);
            let pibt = self.pibt.get_or_insert_with(|| {
                Pibt::new(&self.grid, &goals, self.seed)
                    .with_rotations(rotations)
                    .with_rule(rule)
                    .with_vanishing(vanish)
            });
            for (i, &g) in goals.iter().enumerate() {
                if pibt.goal(i) != Some(g) {
                    pibt.set_goal(&self.grid, i, g);
                }
            }
        }
        self.goals = goals;
        if self.last_pos == pos {
            self.stuck += 1;
        } else {
            self.stuck = 0;
        }
        self.last_pos.clone_from(&pos);
        let consistent = self.consistent(&pos, &obs.active);
        if self.stuck >= 3 || !consistent {
            replan = true;
        }
        if replan {
            self.plan.clear();
        }
        let pibt = self.pibt.as_mut().expect("created above");
        if self.plan.is_empty() && obs.step >= self.retry_at {
            let starts: Vec<u32> = (0..pos.len())
                .map(|i| if obs.active[i] { pos[i] } else { lacam::GONE })
                .collect();
            self.plans += 1;
            match lacam::solve(
                &self.grid,
                &starts,
                &self.goals,
                pibt,
                lacam::LacamLimits { max_nodes: 20_000 },
                self.seed + obs.step as u64,
            ) {
                Some(p) => {
                    self.plan = p;
                    self.at = 0;
                    self.stuck = 0;
                }
                None => self.retry_at = obs.step + 32,
            }
        }
        if self.plan.is_empty() {
            return pibt
                .step(&self.grid, &pos, &obs.active)
                .into_iter()
                .map(|c| d.cell(c))
                .collect();
        }
        // Advance past configurations the fleet has fully reached.
        while self.at + 1 < self.plan.len()
            && (0..pos.len()).all(|i| {
                let t = self.plan[self.at + 1][i];
                if t == lacam::GONE {
                    !obs.active[i] || pos[i] == self.goals[i]
                } else {
                    pos[i] == t
                }
            })
        {
            self.at += 1;
        }
        let nxt = self.plan.get(self.at + 1).unwrap_or(&self.plan[self.at]);
        (0..pos.len())
            .map(|i| {
                let t = nxt[i];
                let t = if t == lacam::GONE { self.goals[i] } else { t };
                if obs.active[i] && d.manhattan(pos[i], t) <= 1 {
                    d.cell(t)
                } else {
                    obs.positions[i]
                }
            })
            .collect()
    }
}

impl FleetPolicy for LacamPolicy {
    fn name(&self) -> &'static str {
        "lacam"
    }
    fn act(&mut self, obs: &FleetObs, actions: &mut Vec<Action>) {
        let next = self.next_cells(obs);
        moves_to(&obs.positions, &next, actions);
    }
    fn map_changed(&mut self, changes: &[(Cell, bool)]) {
        apply_to_truth(&mut self.grid, self.pibt.as_mut(), changes);
        self.plan.clear();
        self.retry_at = 0;
    }
    fn stats(&self) -> PolicyStats {
        PolicyStats::default()
    }
}

//! A simulator with POGEMA's dynamics: partial observation, `on_target` modes, the three
//! collision systems, a step limit, and dynamic obstacles scripted between steps.
//!
//! The simulator is the "world"; it knows the true map. Policies see only [`FleetObs`]
//! (unless they are full-information references such as PIBT, which are handed the truth
//! explicitly).

mod collision;
mod config;
mod delays;
mod error;
mod metrics;
mod obs;
mod round_robin;
mod step;
mod tasks;

pub use collision::{CollisionSystem, Resolver};
pub use config::{default_max_steps, DynamicEvent, OnTarget, SimConfig};
pub use delays::{Delays, FREEZE_STEPS};
pub use error::SimError;
pub use metrics::EpisodeMetrics;
pub use obs::{agent_windows, goal_in_window, obstacle_windows, window_offset, FleetObs};
pub use round_robin::RoundRobin;
pub use tasks::TaskStream;

use crate::grid::{Cell, Dims, Grid};
use crate::maps::Instance;
use rand::Rng;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};
use tasks::draw_other;

/// What one step did.
#[derive(Clone, Debug, Default)]
pub struct StepOutcome {
    /// Agents that reached their goal in this step.
    pub arrived: Vec<usize>,
    /// Agents that got a new goal (`restart`).
    pub new_goals: Vec<usize>,
    /// Dynamic changes applied to the true map after this step: `(cell, blocked)`.
    pub map_changes: Vec<(Cell, bool)>,
}

/// The world: true map, agents, clock and counters.
#[derive(Clone)]
pub struct Env {
    cfg: SimConfig,
    grid: Grid,
    pos: Vec<u32>,
    goals: Vec<u32>,
    active: Vec<bool>,
    /// Agents taken off the map by a fleet change (never active again).
    removed: Vec<bool>,
    arrival: Vec<Option<u32>>,
    occ: Vec<u32>,
    step: u32,
    events: Vec<DynamicEvent>,
    next_event: usize,
    deferred: Vec<DynamicEvent>,
    resolver: Resolver,
    want: Vec<u32>,
    out: Vec<u32>,
    active_ids: Vec<u32>,
    labels: Vec<u32>,
    labels_stale: bool,
    rng: ChaCha8Rng,
    m: EpisodeMetrics,
    claims: Vec<u32>,
    tasks: TaskStream,
}

/// Everything of an [`Env`] that is not scratch space: what a durable session stores.
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct EnvState {
    cfg: SimConfig,
    grid: Grid,
    pos: Vec<u32>,
    goals: Vec<u32>,
    active: Vec<bool>,
    removed: Vec<bool>,
    arrival: Vec<Option<u32>>,
    step: u32,
    events: Vec<DynamicEvent>,
    next_event: usize,
    deferred: Vec<DynamicEvent>,
    rng: ChaCha8Rng,
    m: EpisodeMetrics,
    /// Always written: the store's snapshots are bincode, which has no optional fields.
    tasks: TaskStream,
}

impl Env {
    /// The world's state, without scratch space.
    pub fn state(&self) -> EnvState {
        EnvState {
            cfg: self.cfg.clone(),
            grid: self.grid.clone(),
            pos: self.pos.clone(),
            goals: self.goals.clone(),
            active: self.active.clone(),
            removed: self.removed.clone(),
            arrival: self.arrival.clone(),
            step: self.step,
            events: self.events.clone(),
            next_event: self.next_event,
            deferred: self.deferred.clone(),
            rng: self.rng.clone(),
            m: self.m.clone(),
            tasks: self.tasks.clone(),
        }
    }

    /// The world again from [`Env::state`]; refuses a state that does not hold together.
    pub fn from_state(st: EnvState) -> Result<Env, SimError> {
        let n = st.pos.len();
        let cells = st.grid.len();
        if [
            st.goals.len(),
            st.active.len(),
            st.removed.len(),
            st.arrival.len(),
        ]
        .iter()
        .any(|&l| l != n)
            || st.pos.iter().chain(&st.goals).any(|&c| c as usize >= cells)
        {
            return Err(SimError::Inconsistent);
        }
        let mut occ = vec![NONE; cells];
        for i in 0..n {
            if st.active[i] {
                if occ[st.pos[i] as usize] != NONE {
                    return Err(SimError::SharedCell);
                }
                occ[st.pos[i] as usize] = i as u32;
            }
        }
        Ok(Env {
            resolver: Resolver::new(cells),
            want: st.pos.clone(),
            out: st.pos.clone(),
            active_ids: Vec::with_capacity(n),
            labels: Vec::new(),
            labels_stale: true,
            claims: vec![0; cells],
            occ,
            cfg: st.cfg,
            grid: st.grid,
            pos: st.pos,
            goals: st.goals,
            active: st.active,
            removed: st.removed,
            arrival: st.arrival,
            step: st.step,
            events: st.events,
            next_event: st.next_event,
            deferred: st.deferred,
            rng: st.rng,
            m: st.m,
            tasks: st.tasks,
        })
    }
}

const NONE: u32 = u32::MAX;

impl Env {
    /// Starts an episode. The instance must be valid (see [`Instance::validate`]).
    pub fn new(inst: &Instance, cfg: SimConfig) -> Result<Env, SimError> {
        Env::with_tasks(inst, cfg, TaskStream::Component)
    }

    /// [`Env::new`] with the rule for `restart` goals set before the first arrivals are
    /// settled (a robot may start on its goal; see [`Env::set_tasks`]).
    pub fn with_tasks(inst: &Instance, cfg: SimConfig, tasks: TaskStream) -> Result<Env, SimError> {
        inst.validate()?;
        let grid = inst.grid.clone();
        let n = inst.agents();
        let pos: Vec<u32> = inst.starts.iter().map(|c| grid.idx(*c)).collect();
        let goals: Vec<u32> = inst.goals.iter().map(|c| grid.idx(*c)).collect();
        let lower_bound = pos
            .iter()
            .zip(&goals)
            .map(|(&s, &g)| crate::distance::bfs(&grid, g)[s as usize])
            .max()
            .unwrap_or(0);
        let mut occ = vec![NONE; grid.len()];
        for (i, &p) in pos.iter().enumerate() {
            occ[p as usize] = i as u32;
        }
        let cells = grid.len();
        let mut env = Env {
            rng: ChaCha8Rng::seed_from_u64(cfg.seed ^ 0x005e_ed0f_90a1),
            cfg,
            grid,
            pos,
            goals,
            active: vec![true; n],
            removed: vec![false; n],
            arrival: vec![None; n],
            occ,
            step: 0,
            events: Vec::new(),
            next_event: 0,
            deferred: Vec::new(),
            resolver: Resolver::new(cells),
            want: vec![0; n],
            out: vec![0; n],
            active_ids: Vec::with_capacity(n),
            labels: Vec::new(),
            labels_stale: true,
            m: EpisodeMetrics {
                agents: n,
                lower_bound,
                ..Default::default()
            },
            claims: vec![0; cells],
            tasks: TaskStream::Component,
        };
        env.set_tasks(tasks)?;
        // An agent that starts on its goal has arrived (except where the task rule counts
        // only arrivals after a move).
        env.settle_arrivals(&mut StepOutcome::default());
        Ok(env)
    }

    /// Scripts dynamic obstacles. Events for steps already past are applied at the next step.
    pub fn schedule(&mut self, mut events: Vec<DynamicEvent>) -> Result<(), SimError> {
        for e in &events {
            if !self.grid.contains(e.cell) {
                return Err(SimError::EventOutside {
                    step: e.step,
                    cell: e.cell,
                });
            }
        }
        events.sort_by_key(|e| e.step);
        self.events = events;
        self.next_event = 0;
        Ok(())
    }

    /// Adds an agent at `start` heading for `goal` (fleet changes while running). The
    /// start must be a free cell no active agent stands on; the goal a free cell.
    pub fn add_agent(&mut self, start: Cell, goal: Cell) -> Result<usize, SimError> {
        for (what, c) in [("start", start), ("goal", goal)] {
            if !self.grid.contains(c) {
                return Err(SimError::Outside { what, cell: c });
            }
            if self.grid.blocked_at(c) {
                return Err(SimError::Blocked { what, cell: c });
            }
        }
        let s = self.grid.idx(start);
        if self.occ[s as usize] != NONE {
            return Err(SimError::StartTaken(start));
        }
        let i = self.pos.len();
        self.pos.push(s);
        self.goals.push(self.grid.idx(goal));
        self.active.push(true);
        self.removed.push(false);
        self.arrival.push(None);
        self.occ[s as usize] = i as u32;
        self.want.push(s);
        self.out.push(s);
        self.m.agents += 1;
        let mut outcome = StepOutcome::default();
        self.settle_arrivals(&mut outcome);
        Ok(i)
    }

    /// Takes agent `i` off the map for good. Its slot stays (indices do not shift).
    pub fn remove_agent(&mut self, i: usize) {
        if self.active[i] {
            self.occ[self.pos[i] as usize] = NONE;
        }
        self.active[i] = false;
        self.removed[i] = true;
    }

    /// Whether agent `i` was removed.
    pub fn is_removed(&self, i: usize) -> bool {
        self.removed[i]
    }

    /// Gives agent `i` a new goal (lifelong operation). An agent that finished comes back
    /// at the cell where it arrived, which must be free of other agents.
    pub fn set_goal(&mut self, i: usize, goal: Cell) -> Result<StepOutcome, SimError> {
        if self.removed[i] {
            return Err(SimError::Removed);
        }
        if !self.grid.contains(goal) {
            return Err(SimError::Outside {
                what: "goal",
                cell: goal,
            });
        }
        if self.grid.blocked_at(goal) {
            return Err(SimError::Blocked {
                what: "goal",
                cell: goal,
            });
        }
        if !self.active[i] {
            let p = self.pos[i] as usize;
            if self.occ[p] != NONE {
                return Err(SimError::FinishedCellTaken(self.grid.cell(p as u32)));
            }
            self.occ[p] = i as u32;
            self.active[i] = true;
        }
        self.goals[i] = self.grid.idx(goal);
        self.arrival[i] = None;
        let mut outcome = StepOutcome::default();
        self.settle_arrivals(&mut outcome);
        Ok(outcome)
    }

    /// Blocks or frees a cell of the true map now (blocking waits while an agent stands
    /// there). Returns the changes applied.
    pub fn set_cell(&mut self, cell: Cell, blocked: bool) -> Result<Vec<(Cell, bool)>, SimError> {
        if !self.grid.contains(cell) {
            return Err(SimError::Outside { what: "cell", cell });
        }
        self.deferred.push(DynamicEvent {
            step: self.step,
            cell,
            blocked,
        });
        // Scheduled events due by now were applied at the end of the last step, so this
        // applies the deferred ones and this change only.
        let mut outcome = StepOutcome::default();
        self.apply_events(&mut outcome);
        Ok(outcome.map_changes)
    }

    /// Whether agent `i` has reached its goal (and, under `nothing`, is on it now).
    pub fn has_arrived(&self, i: usize) -> bool {
        self.arrival[i].is_some()
    }

    pub fn config(&self) -> &SimConfig {
        &self.cfg
    }
    pub fn grid(&self) -> &Grid {
        &self.grid
    }
    pub fn dims(&self) -> Dims {
        self.grid.dims()
    }
    pub fn step_count(&self) -> u32 {
        self.step
    }
    pub fn agents(&self) -> usize {
        self.pos.len()
    }
    pub fn position(&self, i: usize) -> Cell {
        self.grid.cell(self.pos[i])
    }
    pub fn goal(&self, i: usize) -> Cell {
        self.grid.cell(self.goals[i])
    }
    pub fn is_active(&self, i: usize) -> bool {
        self.active[i]
    }
    pub fn positions(&self) -> Vec<Cell> {
        self.pos.iter().map(|&p| self.grid.cell(p)).collect()
    }
    pub fn goals(&self) -> Vec<Cell> {
        self.goals.iter().map(|&p| self.grid.cell(p)).collect()
    }

    /// True when the episode is over: all arrived (`finish`), all on goal (`nothing`), or
    /// the step limit reached.
    pub fn is_done(&self) -> bool {
        self.step >= self.cfg.max_steps || self.all_arrived()
    }

    fn all_arrived(&self) -> bool {
        match self.cfg.on_target {
            OnTarget::Finish => self.active.iter().all(|a| !a),
            OnTarget::Nothing => self
                .arrival
                .iter()
                .zip(&self.removed)
                .all(|(a, r)| a.is_some() || *r),
            OnTarget::Restart => false,
        }
    }

    /// Fills `obs` with every agent's current observation.
    pub fn observe(&self, obs: &mut FleetObs) {
        obs.radius = self.cfg.obs_radius;
        obs.step = self.step;
        obs.dims = Some(self.grid.dims());
        obs.positions.clear();
        obs.positions
            .extend(self.pos.iter().map(|&p| self.grid.cell(p)));
        obs.goals.clear();
        obs.goals
            .extend(self.goals.iter().map(|&p| self.grid.cell(p)));
        obs.active.clear();
        obs.active.extend_from_slice(&self.active);
        obstacle_windows(&self.grid, &obs.positions, obs.radius, &mut obs.obstacles);
        agent_windows(
            self.grid.dims(),
            &self.occ,
            &obs.positions,
            obs.radius,
            &mut obs.agents,
        );
    }

    fn settle_arrivals(&mut self, outcome: &mut StepOutcome) {
        for i in 0..self.pos.len() {
            if !self.active[i] {
                continue;
            }
            let on_goal = self.pos[i] == self.goals[i];
            match self.cfg.on_target {
                OnTarget::Finish if on_goal => {
                    self.active[i] = false;
                    self.arrival[i] = Some(self.step);
                    self.occ[self.pos[i] as usize] = NONE;
                    self.m.goals_reached += 1;
                    outcome.arrived.push(i);
                }
                OnTarget::Nothing => {
                    if on_goal && self.arrival[i].is_none() {
                        self.arrival[i] = Some(self.step);
                        self.m.goals_reached += 1;
                        outcome.arrived.push(i);
                    } else if !on_goal {
                        self.arrival[i] = None;
                    }
                }
                OnTarget::Restart if on_goal && (self.step > 0 || self.tasks.counts_at_start()) => {
                    self.m.goals_reached += 1;
                    if self.arrival[i].is_none() {
                        self.arrival[i] = Some(self.step);
                    }
                    outcome.arrived.push(i);
                    self.goals[i] = self.next_goal(i);
                    outcome.new_goals.push(i);
                }
                _ => {}
            }
        }
    }

    fn apply_events(&mut self, outcome: &mut StepOutcome) {
        let mut due: Vec<DynamicEvent> = std::mem::take(&mut self.deferred);
        while self.next_event < self.events.len() && self.events[self.next_event].step <= self.step
        {
            due.push(self.events[self.next_event]);
            self.next_event += 1;
        }
        for e in due {
            let idx = self.grid.idx(e.cell);
            if e.blocked && self.occ[idx as usize] != NONE {
                self.deferred.push(e);
                continue;
            }
            if crate::grid::Passability::is_blocked(&self.grid, idx) != e.blocked {
                self.grid.set_blocked(idx, e.blocked);
                self.labels_stale = true;
                outcome.map_changes.push((e.cell, e.blocked));
            }
        }
    }

    /// Agent `i`'s next goal, drawn by the task stream; `i` stands on its current goal.
    fn next_goal(&mut self, i: usize) -> u32 {
        let here = self.pos[i];
        match &mut self.tasks {
            TaskStream::Component => self.draw_goal(i),
            TaskStream::Pool { targets } => draw_other(&mut self.rng, targets, here),
            TaskStream::Errands { shelves, stations } => {
                let from = if stations.binary_search(&self.goals[i]).is_ok() {
                    shelves
                } else {
                    stations
                };
                draw_other(&mut self.rng, from, here)
            }
            TaskStream::RoundRobin(r) => r.assign(i).unwrap_or(here),
        }
    }

    /// A new goal for agent `i` in its component: free, not its cell, not another's goal.
    fn draw_goal(&mut self, i: usize) -> u32 {
        if self.labels_stale {
            self.labels = self.grid.components();
            self.labels_stale = false;
        }
        let comp = self.labels[self.pos[i] as usize];
        let members: Vec<u32> = (0..self.grid.len() as u32)
            .filter(|&c| {
                self.labels[c as usize] == comp && c != self.pos[i] && !self.goals.contains(&c)
            })
            .collect();
        if members.is_empty() {
            return self.pos[i];
        }
        members[self.rng.random_range(0..members.len())]
    }

    /// True shortest distance from each agent's position to its goal (diagnostics, PIBT).
    pub fn true_distance(&self, i: usize) -> u32 {
        let d = crate::distance::bfs(&self.grid, self.goals[i]);
        d[self.pos[i] as usize]
    }
}

impl Env {
    /// The episode's metrics so far (final once [`Env::is_done`]).
    pub fn metrics(&self) -> EpisodeMetrics {
        let mut m = self.m.clone();
        let n = self.pos.len();
        let arrived = self.arrival.iter().filter(|a| a.is_some()).count();
        m.isr = if n == 0 {
            1.0
        } else {
            arrived as f64 / n as f64
        };
        m.csr = if self.all_arrived() { 1.0 } else { 0.0 };
        m.el = if self.all_arrived() {
            self.arrival.iter().flatten().copied().max().unwrap_or(0)
        } else {
            self.step
        };
        if self.cfg.on_target == OnTarget::Restart {
            m.csr = 0.0;
            m.el = self.step;
        }
        m.makespan = self.arrival.iter().flatten().copied().max().unwrap_or(0);
        m.sum_of_costs = self
            .arrival
            .iter()
            .map(|a| a.unwrap_or(self.step) as u64)
            .sum();
        m.mean_arrival = if n == 0 {
            0.0
        } else {
            m.sum_of_costs as f64 / n as f64
        };
        m.throughput = if self.step == 0 {
            0.0
        } else {
            m.goals_reached as f64 / self.step as f64
        };
        m
    }
}

impl Env {
    /// Sets the rule for the goals drawn in `restart` mode (the default is
    /// [`TaskStream::Component`]). Cells are checked against the true map.
    pub fn set_tasks(&mut self, tasks: TaskStream) -> Result<(), SimError> {
        let ok = |v: &[u32]| v.iter().all(|&i| (i as usize) < self.grid.len());
        let fine = match &tasks {
            TaskStream::Component => true,
            TaskStream::Pool { targets } => !targets.is_empty() && ok(targets),
            TaskStream::Errands { shelves, stations } => {
                !shelves.is_empty() && !stations.is_empty() && ok(shelves) && ok(stations)
            }
            TaskStream::RoundRobin(r) => {
                !r.cells().is_empty() && ok(r.cells()) && r.robots() == self.pos.len()
            }
        };
        if !fine {
            return Err(SimError::Inconsistent);
        }
        self.tasks = tasks;
        Ok(())
    }

    /// The task stream in use.
    pub fn tasks(&self) -> &TaskStream {
        &self.tasks
    }
}

/// Checks that no two active agents share a cell (used by tests and debug builds).
pub fn no_shared_cells(env: &Env) -> bool {
    let mut seen = std::collections::HashSet::new();
    (0..env.agents())
        .filter(|&i| env.is_active(i))
        .all(|i| seen.insert(env.position(i)))
}

#[cfg(test)]
mod tests;

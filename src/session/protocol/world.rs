//! The world a session plans for: the engine's simulator, or robots reported by an outside
//! controller. Both offer the same few operations to the session.
//!
//! Exists apart from the session because an external world is state of its own (the last
//! reported positions, who has arrived, the sensed windows), kept and snapshotted beside
//! the session's, and because tests and clients (`reports_of`, `apply_response`) drive a
//! simulator as an outside controller would.

use crate::grid::{Cell, Dims, Grid};
use crate::knowledge::NOT_SENSED;
use crate::sim::{agent_windows, Env, FleetObs};

/// Robots moved by an outside controller: the session only knows what is reported.
///
/// The map given at creation is the prior: its blocked cells are known to every agent
/// from the start. Positions are the last reported ones; an agent that is not reported in a
/// step is taken to stand still. Robots are physical: one that arrived under `finish` is
/// no longer planned for but stays an obstacle on its cell until it is removed or given a
/// new goal, and one its controller holds stands still as one.
#[derive(Clone, Debug, serde::Serialize, serde::Deserialize)]
pub struct External {
    pub grid: Grid,
    pub radius: u32,
    pub positions: Vec<Cell>,
    pub goals: Vec<Cell>,
    pub active: Vec<bool>,
    pub removed: Vec<bool>,
    pub arrived: Vec<bool>,
    pub finish: bool,
    pub step: u32,
    /// This step's sensing, `n * side * side`, [`NOT_SENSED`] where nothing was reported.
    pub windows: Vec<u8>,
    /// Scratch: which agent stands on each cell (reused from step to step).
    #[serde(skip)]
    pub occ: Vec<u32>,
    /// This step's holds (the reports' `hold`), per agent; empty when none.
    #[serde(skip)]
    pub held: Vec<bool>,
}

impl External {
    pub fn side(&self) -> usize {
        2 * self.radius as usize + 1
    }

    /// Whether agent `i` stands on the floor: planned for, or arrived and staying.
    pub fn is_physical(&self, i: usize) -> bool {
        !self.removed[i] && (self.active[i] || self.arrived[i])
    }

    pub fn add(&mut self, start: Cell, goal: Cell) -> usize {
        self.positions.push(start);
        self.goals.push(goal);
        self.active.push(true);
        self.removed.push(false);
        self.arrived.push(false);
        let s = self.side();
        self.windows.extend(std::iter::repeat_n(NOT_SENSED, s * s));
        self.positions.len() - 1
    }

    /// A new goal for agent `i`: planned for again (arrivals are settled after).
    pub fn set_goal(&mut self, i: usize, goal: Cell) {
        self.goals[i] = goal;
        self.active[i] = true;
        self.arrived[i] = false;
    }

    /// Marks arrivals of agents standing on their goal; returns the newly arrived.
    pub fn settle(&mut self) -> Vec<usize> {
        let mut out = Vec::new();
        for i in 0..self.positions.len() {
            if !self.active[i] {
                continue;
            }
            let on = self.positions[i] == self.goals[i];
            if on && !self.arrived[i] {
                self.arrived[i] = true;
                out.push(i);
                if self.finish {
                    self.active[i] = false;
                }
            } else if !on {
                self.arrived[i] = false;
            }
        }
        out
    }

    pub fn observe(&mut self, obs: &mut FleetObs) {
        let dims = self.grid.dims();
        obs.radius = self.radius;
        obs.step = self.step;
        obs.dims = Some(dims);
        obs.positions.clone_from(&self.positions);
        obs.goals.clone_from(&self.goals);
        obs.obstacles.clone_from(&self.windows);
        // Planners see every robot on the floor; those that arrived, and those held this
        // step, as robots that stand still.
        let n = self.positions.len();
        obs.active.clear();
        obs.active.extend((0..n).map(|i| self.is_physical(i)));
        obs.held.clear();
        obs.held.extend((0..n).map(|i| {
            obs.active[i] && (!self.active[i] || self.held.get(i).copied().unwrap_or(false))
        }));
        self.occ.clear();
        self.occ.resize(dims.len(), u32::MAX);
        for (i, p) in self.positions.iter().enumerate() {
            if obs.active[i] {
                self.occ[dims.idx(*p) as usize] = i as u32;
            }
        }
        agent_windows(
            dims,
            &self.occ,
            &self.positions,
            self.radius,
            &mut obs.agents,
        );
    }
}

/// A session's world.
#[derive(Clone)]
pub enum World {
    Simulated(Box<Env>),
    External(Box<External>),
}

impl World {
    pub fn dims(&self) -> Dims {
        match self {
            World::Simulated(e) => e.dims(),
            World::External(x) => x.grid.dims(),
        }
    }
    pub fn agents(&self) -> usize {
        match self {
            World::Simulated(e) => e.agents(),
            World::External(x) => x.positions.len(),
        }
    }
    pub fn step_count(&self) -> u32 {
        match self {
            World::Simulated(e) => e.step_count(),
            World::External(x) => x.step,
        }
    }
    pub fn position(&self, i: usize) -> Cell {
        match self {
            World::Simulated(e) => e.position(i),
            World::External(x) => x.positions[i],
        }
    }
    pub fn goal(&self, i: usize) -> Cell {
        match self {
            World::Simulated(e) => e.goal(i),
            World::External(x) => x.goals[i],
        }
    }
    pub fn is_active(&self, i: usize) -> bool {
        match self {
            World::Simulated(e) => e.is_active(i),
            World::External(x) => x.active[i],
        }
    }
    pub fn is_removed(&self, i: usize) -> bool {
        match self {
            World::Simulated(e) => e.is_removed(i),
            World::External(x) => x.removed[i],
        }
    }
    pub fn has_arrived(&self, i: usize) -> bool {
        match self {
            World::Simulated(e) => e.has_arrived(i),
            World::External(x) => x.arrived[i],
        }
    }
    /// The map the session was created with (external) or the true map (simulated).
    pub fn grid(&self) -> &Grid {
        match self {
            World::Simulated(e) => e.grid(),
            World::External(x) => &x.grid,
        }
    }
    /// Every live agent has arrived, or a simulated episode is over.
    pub fn is_done(&self) -> bool {
        match self {
            World::Simulated(e) => e.is_done(),
            World::External(x) => (0..x.positions.len()).all(|i| x.removed[i] || x.arrived[i]),
        }
    }
    pub fn is_simulated(&self) -> bool {
        matches!(self, World::Simulated(_))
    }
}

/// The reports an outside controller would send for the robots of `env` (their positions
/// and full windows), with `ids[i]` naming robot `i`: the engine's simulator standing in
/// for a real floor, for tests, benchmarks and demos of external sessions.
pub fn reports_of(env: &Env, ids: &[String], obs: &mut FleetObs) -> Vec<chs_api::AgentReport> {
    env.observe(obs);
    let side = obs.side();
    (0..env.agents())
        .map(|i| {
            let w = obs.obstacle_window(i);
            let window = (0..side)
                .map(|r| {
                    (0..side)
                        .map(|c| if w[r * side + c] != 0 { '#' } else { '.' })
                        .collect()
                })
                .collect();
            let p = env.position(i);
            chs_api::AgentReport {
                id: ids[i].clone(),
                position: chs_api::Pos::new(p.row, p.col),
                window: Some(window),
                goal: None,
                hold: false,
                heading: None,
            }
        })
        .collect()
}

/// Carries out a step's answer in `env` (robots not in it wait).
pub fn apply_response(env: &mut Env, resp: &chs_api::StepResponse, ids: &[String]) {
    let mut actions = vec![crate::grid::Action::Wait; env.agents()];
    // By id, through an index (a scan of `ids` per action was quadratic: 10^8 string
    // comparisons a step for 10,000 robots).
    let slot: std::collections::HashMap<&str, usize> = ids
        .iter()
        .enumerate()
        .rev()
        .map(|(k, id)| (id.as_str(), k))
        .collect();
    for a in &resp.actions {
        if let Some(&k) = slot.get(a.id.as_str()) {
            if k < actions.len() {
                actions[k] = crate::grid::Action::from_index(a.action).unwrap_or_default();
            }
        }
    }
    env.step(&actions);
}

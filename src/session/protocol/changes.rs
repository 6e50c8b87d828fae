//! Changes to a session outside its steps: agents added and removed, new goals, cells
//! found changed, the clock run or paused. This file exists so that each change reads as
//! its checks (all of them first) and then its application, acknowledged with the map's
//! version and the fleet's size and announced to subscribers.

use super::error::{Result, SessionError};
use super::session::Session;
use super::turning::{first_headings, heading_of};
use super::validate::{check_agent, check_cells, free_cell, in_range};
use super::world::World;
use crate::grid::Cell;
use crate::knowledge::{CellState, Delta};
use chs_api as api;
use std::collections::HashMap;

impl Session {
    /// Adds agents (all or none).
    pub fn add_agents(&mut self, req: api::AddAgents) -> Result<api::ChangeAck> {
        self.check_new_agents(&req.agents)?;
        for a in req.agents {
            let (start, goal) = (Cell::from(a.start), Cell::from(a.goal));
            let i = match &mut self.world {
                World::Simulated(env) => env
                    .add_agent(start, goal)
                    .map_err(|e| SessionError::Internal(e.to_string()))?,
                World::External(x) => {
                    let i = x.add(start, goal);
                    x.settle();
                    i
                }
            };
            debug_assert_eq!(i, self.ids.len());
            self.index.insert(a.id.clone(), i);
            if self.rotating() {
                self.headings
                    .push(a.heading.map_or(crate::motion::Heading::North, heading_of));
            }
            self.ids.push(a.id);
            self.decisions.push(None);
        }
        self.emit_fleet();
        Ok(self.ack())
    }

    /// New agents within the limits, each valid against the map, the fleet and the agents
    /// before it, and (simulated) able to reach its goal.
    fn check_new_agents(&self, agents: &[api::AgentSpec]) -> Result<()> {
        let cells = self.world.dims().len() as u64;
        let slots = (self.ids.len() + agents.len()) as u64;
        if slots * cells > self.max_agent_cells {
            return Err(SessionError::limit(
                "agents",
                format!(
                    "{slots} agent slots on {cells} cells exceed this server's {} agent-cells \
                     per session",
                    self.max_agent_cells
                ),
            ));
        }
        if self.live_agents() + agents.len() > self.max_agents {
            return Err(SessionError::limit(
                "agents",
                format!(
                    "the session would have {} agents; this server allows at most {}",
                    self.live_agents() + agents.len(),
                    self.max_agents
                ),
            ));
        }
        first_headings(self.config.motion, agents)?;
        let grid = self.world.grid();
        let labels = self.is_simulated().then(|| grid.components());
        let mut index = self.index.clone();
        let mut taken: HashMap<Cell, String> = (0..self.ids.len())
            .filter(|&i| self.world.is_active(i))
            .map(|i| (self.world.position(i), self.ids[i].clone()))
            .collect();
        for (k, a) in agents.iter().enumerate() {
            check_agent(grid, a, &format!("agents[{k}]"), &index, &taken)?;
            if let Some(labels) = &labels {
                let label = |p: api::Pos| labels[grid.idx(p.into()) as usize];
                if label(a.start) != label(a.goal) {
                    return Err(SessionError::agent(
                        format!("agents[{k}].goal"),
                        &a.id,
                        "the goal cannot be reached from the start on this map",
                    ));
                }
            }
            index.insert(a.id.clone(), usize::MAX);
            taken.insert(a.start.into(), a.id.clone());
        }
        Ok(())
    }

    /// What a change acknowledges: the map's version and the fleet's size.
    fn ack(&self) -> api::ChangeAck {
        api::ChangeAck {
            map_version: self.map_version(),
            agents: self.live_agents() as u32,
        }
    }

    /// The slot of a live agent named in a path (404 when there is none).
    fn live(&self, id: &str) -> Result<usize> {
        self.index
            .get(id)
            .copied()
            .ok_or_else(|| SessionError::NotFound {
                detail: format!("agent {id:?} is not in this session"),
            })
    }

    pub fn remove_agent(&mut self, id: &str) -> Result<api::ChangeAck> {
        let i = self.live(id)?;
        match &mut self.world {
            World::Simulated(env) => env.remove_agent(i),
            World::External(x) => {
                x.active[i] = false;
                x.removed[i] = true;
            }
        }
        self.index.remove(id);
        self.hybrid.reset_agent(i);
        self.decisions[i] = None;
        self.emit_fleet();
        Ok(self.ack())
    }

    pub fn set_goal(&mut self, id: &str, goal: api::Pos) -> Result<api::ChangeAck> {
        let i = self.live(id)?;
        self.check_goal(i, id, goal, "goal")?;
        let g = Cell::from(goal);
        let arrived = match &mut self.world {
            World::Simulated(env) => {
                env.set_goal(i, g)
                    .map_err(|e| SessionError::Conflict {
                        detail: e.to_string(),
                    })?
                    .arrived
            }
            World::External(x) => {
                x.set_goal(i, g);
                x.settle()
            }
        };
        self.counters.arrivals += arrived.len() as u64;
        self.hybrid.reset_agent(i);
        self.emit_fleet();
        Ok(self.ack())
    }

    /// A new goal for agent `id` (slot `i`): free on the map and, external, not known to
    /// be blocked and with the agent's cell free if it has finished and comes back.
    pub(super) fn check_goal(&self, i: usize, id: &str, goal: api::Pos, field: &str) -> Result<()> {
        free_cell(self.world.grid(), goal, "goal", field, id)?;
        let World::External(x) = &self.world else {
            // The simulator checks a finished agent's cell itself.
            return Ok(());
        };
        let g = Cell::from(goal);
        let knowledge = &self.hybrid.fleet().knowledge;
        // An agent added since the last step has no knowledge of its own yet: it will start
        // from the shared map, so that is what to check.
        let known = if i < knowledge.agents() {
            knowledge.view(i).state(self.world.dims().idx(g))
        } else {
            knowledge.shared().state().state(self.world.dims().idx(g))
        };
        if known == CellState::Blocked {
            return Err(SessionError::agent(
                field,
                id,
                format!("goal (row {}, col {}) is known to be blocked", g.row, g.col),
            ));
        }
        if !x.active[i] {
            let p = x.positions[i];
            if let Some(j) =
                (0..x.positions.len()).find(|&j| j != i && x.active[j] && x.positions[j] == p)
            {
                return Err(SessionError::conflict(format!(
                    "agent {id:?} finished at (row {}, col {}) and agent {:?} stands there now",
                    p.row, p.col, self.ids[j]
                )));
            }
        }
        Ok(())
    }

    /// Cells found changed outside a step.
    pub fn update_cells(&mut self, req: api::CellUpdates) -> Result<api::ChangeAck> {
        check_cells(self.world.dims(), &req.cells, "cells")?;
        let before = self.map_version();
        self.apply_cells(&req.cells)?;
        self.emit_map_delta(before);
        Ok(self.ack())
    }

    /// Applies checked cell changes: to the true map (simulated) or to everyone's
    /// knowledge (external).
    pub(super) fn apply_cells(&mut self, cells: &[api::CellUpdate]) -> Result<()> {
        let step = self.world.step_count();
        let dims = self.world.dims();
        match &mut self.world {
            World::Simulated(env) => {
                for c in cells {
                    env.set_cell(c.into(), c.blocked)
                        .map_err(|e| SessionError::Internal(e.to_string()))?;
                }
            }
            World::External(_) => {
                let deltas: Vec<Delta> = cells
                    .iter()
                    .map(|c| super::convert::delta_of(dims, c))
                    .collect();
                self.hybrid.report_cells(step, &deltas);
            }
        }
        Ok(())
    }

    /// Runs or pauses a simulated world's clock.
    pub fn set_clock(&mut self, c: api::Clock) -> Result<api::Clock> {
        if !self.is_simulated() {
            return Err(SessionError::conflict(
                "an external world is stepped by its controller; it has no clock",
            ));
        }
        if let Some(ms) = c.interval_ms {
            in_range("", "interval_ms", ms, 10, 60_000)?;
        }
        if c.running && self.world.is_done() {
            return Err(SessionError::conflict("the simulated episode is over"));
        }
        if let Some(ms) = c.interval_ms {
            self.interval_ms = ms;
        }
        self.running = c.running;
        self.emit_clock();
        Ok(api::Clock {
            running: self.running,
            interval_ms: Some(self.interval_ms),
        })
    }
}

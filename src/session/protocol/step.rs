//! A controller's step, in five stages: check the `seq` (a retry gets its answer again),
//! validate the whole request, apply it (reports, cells, planning, the world's move),
//! respond, and emit the events. This file exists because the step is the protocol's
//! heart and its order is a promise: nothing changes before everything is checked, and
//! subscribers see mode switches, map deltas, arrivals and then the result.

use super::convert::{chooser_of, mode_of};
use super::create::planned_for;
use super::error::{Result, SessionError};
use super::reports::{check_reports, Reports};
use super::session::{LastStep, Session};
use super::validate::check_cells;
use super::world::World;
use crate::grid::{Action, Cell};
use crate::hybrid::{self, Decision};
use crate::motion::Command;
use crate::sim::CollisionSystem;
use chs_api as api;
use std::sync::Arc;

/// A logged step to replay: its joint action and the response it was acknowledged with.
type Recorded<'a> = (&'a [u8], &'a api::StepResponse);

/// A step request found valid: what it will change, computed before anything changes.
struct Checked {
    /// The external world's positions and sensing after the reports (`None`: simulated).
    reports: Option<Reports>,
    /// A replay's logged outcome (`None`: plan).
    recorded: Option<Logged>,
}

/// What a logged step decided, applied as it was instead of being recomputed: a step
/// under a budget depends on the clock, so planning it again need not give it again.
struct Logged {
    actions: Vec<Action>,
    /// The commands, when the robots turn (`actions` then follow from them and the
    /// headings once the step's reports are in).
    commands: Option<Vec<Command>>,
    decisions: Vec<Decision>,
    /// The step budget's fallbacks as the response reported them (zero without a budget).
    fallbacks: crate::fleet::Fallbacks,
}

/// Agents whose reason changed, with the new one.
type Switched = Vec<(usize, hybrid::Reason)>;

/// What applying a step did, for the response and the events.
struct Applied {
    /// The decision of each agent that was active, in slot order.
    acted: Vec<(usize, Decision)>,
    switched: Switched,
    /// Agents that arrived in this step.
    arrived: Vec<usize>,
    step_before: u32,
    version_before: u64,
    /// The clock stopped because the episode is over.
    stopped: bool,
}

impl Session {
    /// One controller step (see [`api::StepRequest`]).
    pub fn step(&mut self, req: api::StepRequest) -> Result<Arc<api::StepResponse>> {
        self.step_inner(req, None)
    }

    /// Replays a logged step: the same validation and world update, but the acknowledged
    /// actions instead of planning. Fails when the outcome differs from the logged response
    /// (a log that does not belong to this session).
    pub fn replay_step(
        &mut self,
        req: api::StepRequest,
        actions: &[u8],
        response: api::StepResponse,
    ) -> Result<Arc<api::StepResponse>> {
        let got = self.step_inner(req, Some((actions, &response)))?;
        if *got != response {
            return Err(SessionError::Internal(format!(
                "replaying seq {} gave another outcome than the logged one",
                response.seq
            )));
        }
        Ok(got)
    }

    /// Steps a simulated world with the next `seq` (the clock, the viewer's "step").
    pub fn tick(&mut self) -> Result<Arc<api::StepResponse>> {
        if !self.is_simulated() {
            return Err(SessionError::conflict(
                "only simulated worlds step by themselves",
            ));
        }
        let seq = self.seq() + 1;
        self.step(api::StepRequest {
            seq,
            agents: Vec::new(),
            cells: Vec::new(),
        })
    }

    fn step_inner(
        &mut self,
        req: api::StepRequest,
        recorded: Option<Recorded>,
    ) -> Result<Arc<api::StepResponse>> {
        // A replayed step was accepted under the rules of its day (seq gaps were allowed
        // before 2026-12-24): only live steps must be contiguous.
        if let Some(answer) = self.check_seq(&req, recorded.is_none())? {
            return Ok(answer);
        }
        let checked = self.check_step(&req, recorded)?;
        let applied = self.apply_step(&req, checked)?;
        let response = Arc::new(self.respond(&req, &applied));
        self.emit_step(req.seq, &applied, &response);
        self.last = Some(LastStep {
            seq: req.seq,
            request: req,
            response: response.clone(),
        });
        Ok(response)
    }

    /// The `seq` rules: `seq` is contiguous, starting at 1. The last `seq` again with the
    /// same request gets the same answer (`Some`), with another request it is refused; an
    /// older `seq` or one that skips ahead is refused, naming the one expected.
    fn check_seq(
        &self,
        req: &api::StepRequest,
        contiguous: bool,
    ) -> Result<Option<Arc<api::StepResponse>>> {
        if req.seq == 0 {
            return Err(SessionError::field("seq", "seq starts at 1"));
        }
        let expected = self.seq().saturating_add(1);
        if contiguous && req.seq > expected {
            return Err(SessionError::conflict(format!(
                "seq {} skips ahead: seq is contiguous and the next one is {expected} (the \
                 last accepted seq is {})",
                req.seq,
                self.seq()
            )));
        }
        if let Some(last) = &self.last {
            if req.seq == last.seq {
                if *req == last.request {
                    return Ok(Some(last.response.clone()));
                }
                return Err(SessionError::conflict(format!(
                    "seq {} was already used for a different request; the next seq is {expected}",
                    req.seq,
                )));
            }
            if req.seq < last.seq {
                return Err(SessionError::conflict(format!(
                    "seq {} is older than the last accepted seq {}; the next seq is {expected}",
                    req.seq, last.seq,
                )));
            }
        }
        Ok(None)
    }

    /// Validates the whole request (and a replay's log entry) against the session.
    fn check_step(&self, req: &api::StepRequest, recorded: Option<Recorded>) -> Result<Checked> {
        check_cells(self.world.dims(), &req.cells, "cells")?;
        self.check_report_headings(&req.agents)?;
        let reports = match &self.world {
            World::Simulated(env) => {
                if !req.agents.is_empty() {
                    return Err(SessionError::field(
                        "agents",
                        "a simulated world observes itself: send no agent reports",
                    ));
                }
                if env.is_done() {
                    return Err(SessionError::conflict(format!(
                        "the simulated episode is over (step {}); create a new session",
                        env.step_count()
                    )));
                }
                None
            }
            World::External(x) => {
                let r = check_reports(x, &req.agents, &self.index, &self.ids)?;
                for &(k, i, g) in &r.goals {
                    self.check_goal(i, &self.ids[i], g.into(), &format!("agents[{k}].goal"))?;
                }
                Some(r)
            }
        };
        let recorded = match recorded {
            None => None,
            Some((logged, response)) => Some(self.recorded(req.seq, logged, response)?),
        };
        Ok(Checked { reports, recorded })
    }

    /// A logged step's joint action, its decisions as the logged response reports them
    /// (agents it does not name keep `dstar`) and its budget's fallbacks.
    fn recorded(&self, seq: u64, logged: &[u8], response: &api::StepResponse) -> Result<Logged> {
        if logged.len() != self.world.agents() {
            return Err(SessionError::Internal(format!(
                "logged seq {seq} has {} actions for {} agents",
                logged.len(),
                self.world.agents()
            )));
        }
        let commands = match self.rotating() {
            true => Some(self.logged_commands(seq, logged)?),
            false => None,
        };
        let actions = match &commands {
            Some(c) => vec![Action::Wait; c.len()],
            None => logged
                .iter()
                .map(|&a| {
                    Action::from_index(a)
                        .ok_or_else(|| SessionError::Internal(format!("logged action index {a}")))
                })
                .collect::<Result<Vec<Action>>>()?,
        };
        let mut decisions: Vec<Decision> = actions
            .iter()
            .map(|&action| Decision {
                action,
                reason: hybrid::Reason::Dstar,
                shielded: false,
            })
            .collect();
        for a in &response.actions {
            if let Some(d) = self.index.get(&a.id).and_then(|&i| decisions.get_mut(i)) {
                d.reason = a.reason.into();
                d.shielded = a.shielded;
            }
        }
        let fallbacks = response.budget.as_ref().map(Into::into).unwrap_or_default();
        Ok(Logged {
            actions,
            commands,
            decisions,
            fallbacks,
        })
    }

    /// Applies a checked step: the reports, the cells, the decisions (planned or
    /// replayed), the world's move, the counters and the agents' decisions.
    fn apply_step(&mut self, req: &api::StepRequest, checked: Checked) -> Result<Applied> {
        let mut arrived = Vec::new();
        if let (World::External(x), Some(r)) = (&mut self.world, checked.reports) {
            x.positions = r.positions;
            x.windows = r.windows;
            x.held = r.held;
            for &(_, i, g) in &r.goals {
                x.set_goal(i, g);
                self.hybrid.reset_agent(i);
            }
            for &(i, h) in &r.headings {
                if let Some(slot) = self.headings.get_mut(i) {
                    *slot = super::turning::heading_of(h);
                }
            }
            arrived = x.settle();
        }
        let t0 = std::time::Instant::now();
        self.apply_cells(&req.cells)?;
        let version_before = self.map_version();
        match &mut self.world {
            World::Simulated(env) => env.observe(&mut self.obs),
            World::External(x) => x.observe(&mut self.obs),
        }
        self.obs.headings.clone_from(&self.headings);
        let mut actions = std::mem::take(&mut self.actions);
        let decided: Vec<Decision> = match checked.recorded {
            None => {
                self.hybrid
                    .step(&self.obs, &mut actions)
                    .map_err(|e| SessionError::Policy(Arc::new(e)))?;
                let mut decided = self.hybrid.decisions().to_vec();
                self.turn(None, &mut actions, &mut decided);
                decided
            }
            Some(logged) => {
                actions = logged.actions;
                let mut decided = logged.decisions;
                self.turn(logged.commands, &mut actions, &mut decided);
                self.hybrid
                    .replay(&self.obs, decided.clone(), logged.fallbacks);
                decided
            }
        };
        let step_before = self.world.step_count();
        let mut new_goals = Vec::new();
        match &mut self.world {
            World::Simulated(env) => {
                let out = env.step(&actions);
                arrived = out.arrived;
                new_goals = out.new_goals;
            }
            World::External(x) => x.step += 1,
        }
        for &i in &new_goals {
            self.hybrid.reset_agent(i);
        }
        let ms = t0.elapsed().as_secs_f64() * 1e3;
        self.counters.step_ms_sum += ms;
        self.counters.step_ms_max = self.counters.step_ms_max.max(ms);
        self.counters.arrivals += arrived.len() as u64;
        let (acted, switched) = self.record_decisions(decided);
        self.actions = actions;
        let stopped = self.running && self.world.is_done();
        if stopped {
            self.running = false;
        }
        Ok(Applied {
            acted,
            switched,
            arrived,
            step_before,
            version_before,
            stopped,
        })
    }

    /// Keeps the decisions of the agents planned for at this step; returns them, and the
    /// agents whose mode switched.
    fn record_decisions(&mut self, decided: Vec<Decision>) -> (Vec<(usize, Decision)>, Switched) {
        let acted: Vec<(usize, Decision)> = decided
            .into_iter()
            .enumerate()
            .take(self.ids.len())
            .filter(|&(i, _)| match &self.world {
                // Planned for at this step (an arrived robot staying on the floor is not).
                World::Simulated(_) => self.obs.active[i],
                World::External(x) => x.active[i],
            })
            .collect();
        let mut switched = Vec::new();
        for &(i, d) in &acted {
            if self.decisions[i].map(|p| p.reason) != Some(d.reason) {
                switched.push((i, d.reason));
            }
            self.decisions[i] = Some(d);
        }
        (acted, switched)
    }

    /// The response to an applied step: each active agent's action, where it leads and,
    /// under `simultaneous` execution, whom it waits for.
    fn respond(&self, req: &api::StepRequest, applied: &Applied) -> api::StepResponse {
        let dims = self.world.dims();
        // Who stood on each cell at the start of the step (the external world's occupancy,
        // every robot on the floor), where the controller executes simultaneously.
        let occupancy = match &self.world {
            World::External(x)
                if planned_for(&self.config, false) == CollisionSystem::Simultaneous =>
            {
                Some(&x.occ)
            }
            _ => None,
        };
        let occupant = |c: Cell| {
            occupancy
                .and_then(|occ| occ.get(dims.idx(c) as usize))
                .filter(|&&j| j != u32::MAX)
                .map(|&j| j as usize)
        };
        let actions = applied
            .acted
            .iter()
            .map(|&(i, d)| {
                let from = self.obs.positions[i];
                let next = dims
                    .step(dims.idx(from), d.action)
                    .map(|c| dims.cell(c))
                    .unwrap_or(from);
                let (mode, reason) = chooser_of(&d);
                let (action, name) = self.answered(i, &d);
                api::AgentAction {
                    id: self.ids[i].clone(),
                    action,
                    action_name: name.to_string(),
                    heading: self.heading(i),
                    next: next.into(),
                    mode,
                    reason,
                    shielded: d.shielded,
                    after: match occupant(next) {
                        Some(j) if j != i => vec![self.ids[j].clone()],
                        _ => Vec::new(),
                    },
                }
            })
            .collect();
        api::StepResponse {
            seq: req.seq,
            step: self.world.step_count(),
            map_version: self.map_version(),
            actions,
            arrived: applied
                .arrived
                .iter()
                .map(|&i| self.ids[i].clone())
                .collect(),
            done: self.world.is_done(),
            budget: self
                .config
                .step_budget_ms
                .map(|_| self.hybrid.fallbacks().into()),
        }
    }

    /// The events of an applied step: mode switches, map deltas, arrivals, then the result
    /// with every agent (kept for reconnecting clients), and the clock stopping.
    fn emit_step(&mut self, seq: u64, applied: &Applied, response: &api::StepResponse) {
        for &(i, r) in &applied.switched {
            let (mode, reason) = mode_of(r);
            self.emit(api::ServerMessage::ModeSwitch {
                agent: self.ids[i].clone(),
                step: applied.step_before,
                mode,
                reason,
            });
        }
        self.emit_map_delta(applied.version_before);
        for &i in &applied.arrived {
            self.emit(api::ServerMessage::Arrival {
                agent: self.ids[i].clone(),
                step: self.world.step_count(),
            });
        }
        self.emit_result(seq, response.clone());
        if applied.stopped {
            self.emit_clock();
        }
    }
}

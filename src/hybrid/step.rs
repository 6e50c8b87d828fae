//! One step of the hybrid (the paper's Algorithms 1 and 2, and what this project adds), as
//! named stages that hand one [`Work`] on:
//! 1. [`observe`](Hybrid::observe): fuse the observations into the shared map, set the
//!    step budget's deadlines;
//! 2. [`plan`](Hybrid::plan): D* Lite for every agent, and the switch (crowded, no path,
//!    looping) that hands an agent to the crowd rule;
//! 3. [`drive_stalled`](Hybrid::drive_stalled): the never-stuck fallback's agents;
//! 4. [`rank`](Hybrid::rank): the progress ranking's keys (contraflow tables included);
//! 5. [`consult`](Hybrid::consult): the learned policy, for the agents it can help;
//! 6. [`resolve`](Hybrid::resolve): priority inheritance (or the shield) makes the joint
//!    action conflict-free;
//! 7. [`record`](Hybrid::record): traffic, counters, timings and the decisions.

use super::budget::{Deadlines, Fallbacks};
use super::{ranking, terrain, CrowdPolicy, Decision, HiddenUpkeep, Hybrid, Reason};
use crate::grid::{Action, Cell, Passability};
use crate::learned::{ActionProbs, PolicyError};
use crate::sim::FleetObs;
use std::collections::VecDeque;
use std::time::Instant;

/// What one step's stages hand on to each other.
pub(super) struct Work {
    deadlines: Option<Deadlines>,
    /// What the budget made this step fall back to.
    fb: Fallbacks,
    /// Agents with no plan this step because the budget ran out before their first
    /// search: they rank their moves by the Manhattan distance.
    unplanned: Vec<bool>,
    reasons: Vec<Reason>,
    /// D* Lite's next cell per agent (`None`: no path).
    planned: Vec<Option<Cell>>,
    /// The network's probabilities, for the agents it drew for.
    probs: Vec<Option<ActionProbs>>,
    /// The progress ranking's keys per agent.
    keys: Vec<Vec<ranking::Key>>,
    /// The cell the never-stuck fallback sends an agent to.
    driven: Vec<Option<Cell>>,
    /// Each agent's own proposal (its planner's move or the policy's draw), to tell where
    /// the conflict resolution overrode it.
    proposed: Vec<Action>,
    /// When the stages started: observe, plan, rank, consult, resolve.
    clock: [Instant; 5],
    infer_before: f64,
    swap_ms_before: f64,
}

impl Hybrid {
    /// One step: decisions for every agent, the joint action made conflict-free.
    pub fn step(&mut self, obs: &FleetObs, actions: &mut Vec<Action>) -> Result<(), PolicyError> {
        let mut w = self.observe(obs, actions);
        self.plan(obs, &mut w, actions);
        w.driven = self.drive_stalled(obs, w.deadlines, &mut w.reasons, actions);
        for (i, &reason) in w.reasons.iter().enumerate() {
            if obs.active[i] && !obs.is_held(i) {
                self.count(reason);
            }
        }
        w.clock[2] = Instant::now();
        self.rank(obs, &mut w, actions);
        w.clock[3] = Instant::now();
        self.consult(obs, &mut w, actions)?;
        w.clock[4] = Instant::now();
        self.resolve(obs, &mut w, actions);
        self.record(obs, w, actions);
        Ok(())
    }

    /// Stage 1: the observations fused into the shared map; the deadlines of a budgeted
    /// step; the step's working state.
    fn observe(&mut self, obs: &FleetObs, actions: &mut Vec<Action>) -> Work {
        let n = obs.len();
        let t0 = Instant::now();
        self.notice_lifelong(obs);
        self.fleet.observe(obs);
        let t1 = Instant::now();
        let deadlines: Option<Deadlines> = self.cfg.step_budget_ms.map(|b| {
            let live = obs.active.iter().filter(|a| **a).count();
            self.budget.estimates.deadlines(t0, t1, b, live)
        });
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
        Work {
            deadlines,
            fb: Fallbacks {
                budgeted_steps: deadlines.is_some() as u64,
                ..Fallbacks::default()
            },
            unplanned: vec![false; n],
            reasons: vec![Reason::Dstar; n],
            planned: vec![None; n],
            probs: vec![None; n],
            keys: Vec::with_capacity(n),
            driven: Vec::new(),
            proposed: Vec::new(),
            clock: [t0, t1, t1, t1, t1],
            infer_before: 0.0,
            swap_ms_before: 0.0,
        }
    }

    /// Stage 2: D* Lite runs for every agent, so that its plan is current whenever the
    /// agent comes back from the crowd rule (and so that inheritance can rank by it); the
    /// switch then says who follows it. Under a budget, planning starts where the last step
    /// ran out of time.
    fn plan(&mut self, obs: &FleetObs, w: &mut Work, actions: &mut [Action]) {
        let n = obs.len();
        let first = match w.deadlines {
            Some(_) if n > 0 => self.budget.plan_cursor % n,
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
            let next = self.plan_agent(obs, i, w, &mut out_of_time);
            let next = self.along_heading(obs, i, next);
            w.planned[i] = next;
            w.reasons[i] = self.switch(obs, i, next, looped, actions);
        }
    }

    /// Agent `i`'s next cell on its D* Lite plan, repaired unless the budget's planning
    /// time is up (then its last plan, or its own cell before its first search).
    fn plan_agent(
        &mut self,
        obs: &FleetObs,
        i: usize,
        w: &mut Work,
        out_of_time: &mut bool,
    ) -> Option<Cell> {
        if let (Some(d), false) = (w.deadlines, *out_of_time) {
            if Instant::now() >= d.plan {
                *out_of_time = true;
                self.budget.plan_cursor = i;
            }
        }
        if !*out_of_time {
            let until = w.deadlines.map(|d| d.plan);
            match self
                .fleet
                .plan_until(i, obs.positions[i], obs.goals[i], until)
            {
                Some(cell) => return cell,
                None => {
                    // Its search ran out of time: it goes on at this agent's next turn.
                    *out_of_time = true;
                    self.budget.plan_cursor = i;
                }
            }
        }
        match self.fleet.follow(i, obs.positions[i], obs.goals[i]) {
            Some(next) => {
                w.fb.kept_plan += 1;
                next
            }
            None => {
                w.fb.no_plan += 1;
                w.unplanned[i] = true;
                // Not "no path": it has not been searched for yet.
                Some(obs.positions[i])
            }
        }
    }

    /// A rotating robot's next cell: the one ahead of it where that is as near the goal
    /// as D* Lite's choice (a shortest path that needs no turn now), else D* Lite's.
    fn along_heading(&self, obs: &FleetObs, i: usize, next: Option<Cell>) -> Option<Cell> {
        let (Some(&heading), Some(c)) = (obs.headings.get(i), next) else {
            return next;
        };
        let here = self.dims.idx(obs.positions[i]);
        let Some(ahead) = self.dims.step(here, heading.forward()) else {
            return next;
        };
        let ahead = self.dims.cell(ahead);
        let cost = |c: Cell| self.fleet.cost_to_goal(i, c);
        let free = !self
            .fleet
            .knowledge
            .view(i)
            .is_blocked(self.dims.idx(ahead));
        if c != obs.positions[i]
            && ahead != c
            && free
            && cost(ahead).is_some()
            && cost(ahead) == cost(c)
        {
            Some(ahead)
        } else {
            next
        }
    }

    /// The paper's switch for agent `i`: crowded, no path or looping hands it to the
    /// crowd rule; otherwise its action is D* Lite's move (a wait where it sees a robot in
    /// the way).
    fn switch(
        &self,
        obs: &FleetObs,
        i: usize,
        next: Option<Cell>,
        looped: bool,
        actions: &mut [Action],
    ) -> Reason {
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
        reason
    }

    /// Agent `i`'s position history one step on. An inactive agent's plan, recurrent
    /// state and history are dropped (`None`); an active one's answer says whether it is
    /// back where it was `loop_lag` steps ago having been elsewhere in between (with loop
    /// detection on): standing still is waiting, not looping.
    pub(super) fn advance(&mut self, obs: &FleetObs, i: usize) -> Option<bool> {
        if !obs.active[i] {
            self.fleet.retire(i);
            self.brain.reset(i);
            self.history[i].clear();
            self.resolution.tables.forget(i);
            self.rank.flow_tables.forget(i);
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

    /// Stage 3: the never-stuck fallback. The cell each agent of a stalled group is sent
    /// to (`None` for everyone else), with its reason and proposal set to the fallback's.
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
                until.is_none_or(|t| Instant::now() < t)
            });
        for (i, cell) in driven.iter().enumerate() {
            if let Some(c) = *cell {
                reasons[i] = Reason::Stall;
                actions[i] = Action::between(obs.positions[i], c).unwrap_or(Action::Wait);
            }
        }
        driven
    }

    /// Stage 4: the progress ranking's keys (and the contraflow tables they read), before
    /// inference: they tell which agents the network can help. An agent without a plan
    /// yet proposes the best move by the Manhattan distance.
    fn rank(&mut self, obs: &FleetObs, w: &mut Work, actions: &mut [Action]) {
        if self.cfg.inherit {
            // The swap tables follow this step's flips while the log still holds them.
            self.resolution.tables.follow(&self.fleet);
        }
        let progress = self.cfg.inherit && self.cfg.ranking.by_progress();
        if progress {
            self.rank.flow_tables.begin_step(self.stats.steps);
        }
        self.rank
            .flow_tables
            .set_deadline(w.deadlines.map(|d| d.tables));
        for (i, action) in actions.iter_mut().enumerate() {
            if !(progress && obs.active[i] && !obs.is_held(i)) {
                w.keys.push(Vec::new());
                continue;
            }
            w.keys.push(self.progress_keys(obs, i, w.unplanned[i]));
            if w.unplanned[i] && w.reasons[i] == Reason::Dstar {
                *action = ranking::best_action(&w.keys[i]);
            }
        }
        w.fb.flow_postponed = self.rank.flow_tables.take_postponed();
    }

    /// Stage 5: with the learned crowd rule, the agents in policy mode whose choice the
    /// network can change go through it; the others, and those the budget leaves out, take
    /// the planner's best move.
    fn consult(
        &mut self,
        obs: &FleetObs,
        w: &mut Work,
        actions: &mut [Action],
    ) -> Result<(), PolicyError> {
        let progress = self.cfg.inherit && self.cfg.ranking.by_progress();
        let learned = self.cfg.crowd_policy == CrowdPolicy::Learned;
        let mut policy_agents = Vec::new();
        for (i, action) in actions.iter_mut().enumerate() {
            if !obs.active[i] || obs.is_held(i) || !learned || w.driven[i].is_some() {
                continue;
            }
            let all = self.cfg.upkeep == HiddenUpkeep::All;
            let ks = progress.then_some(w.keys[i].as_slice());
            if all || (w.reasons[i].is_policy() && ranking::needs_network(&self.cfg, ks)) {
                policy_agents.push(i);
            } else if w.reasons[i].is_policy() {
                // Its best option is unique: the network could not change it, and that
                // option is its proposal.
                *action = ranking::best_action(&w.keys[i]);
            }
        }
        w.infer_before = self.brain.infer_ms;
        let left_out = self.network(
            obs,
            policy_agents,
            w.deadlines,
            &w.reasons,
            actions,
            &mut w.probs,
        )?;
        for &i in &left_out {
            // Left out by the budget: the planner's move (the best by the ranking's keys).
            if w.reasons[i].is_policy() {
                actions[i] = match (w.keys[i].is_empty(), w.planned[i]) {
                    (true, Some(n)) => Action::between(obs.positions[i], n).unwrap_or(Action::Wait),
                    _ => ranking::best_action(&w.keys[i]),
                };
            }
        }
        w.fb.no_network = left_out.len() as u64;
        Ok(())
    }

    /// Stage 6: the joint action made conflict-free, by priority inheritance over each
    /// agent's ranked options (the fallback's agents first, on their plan's cell), or by
    /// the shield that turns conflicting moves into waits.
    fn resolve(&mut self, obs: &FleetObs, w: &mut Work, actions: &mut Vec<Action>) {
        w.swap_ms_before = self.resolution.tables.build_ms;
        w.proposed = actions.clone();
        if self.cfg.inherit {
            let ranked = self.ranked(obs, w, actions);
            // Only robots that turn read the first choices (`motion::realize`).
            self.wanted.clear();
            if !obs.headings.is_empty() {
                self.wanted
                    .extend(ranked.iter().zip(&obs.positions).map(|(r, &p)| {
                        r.first()
                            .and_then(|&c| Action::between(p, c))
                            .unwrap_or(Action::Wait)
                    }));
            }
            let dist: Vec<u32> = (0..obs.len())
                .map(|i| match obs.active[i] {
                    true => self
                        .fleet
                        .cost_to_goal(i, obs.positions[i])
                        .unwrap_or(u32::MAX),
                    false => u32::MAX,
                })
                .collect();
            let terrain = terrain::KnownTerrain {
                dims: self.dims,
                fleet: &self.fleet,
                goals: &obs.goals,
                tables: std::cell::RefCell::new(&mut self.resolution.tables),
                deadline: w.deadlines.map(|d| d.resolve),
                skipped: std::cell::Cell::new(0),
            };
            self.resolution.inheritance.urgent.clear();
            self.resolution
                .inheritance
                .urgent
                .extend(w.driven.iter().map(|c| c.is_some()));
            let (a, _first_choice_overridden) = self.resolution.inheritance.resolve(
                self.dims,
                &obs.positions,
                &obs.goals,
                &obs.active,
                &ranked,
                &dist,
                Some(&terrain),
            );
            w.fb.swap_skipped = terrain.skipped.get();
            *actions = a;
        } else if self.cfg.shield {
            let fleet = &self.fleet;
            self.resolution.shield.apply(
                self.dims,
                &obs.positions,
                &obs.active,
                actions,
                |i, c| fleet.knowledge.view(i).is_blocked(c),
            );
        }
    }

    /// Every agent's options for the inheritance: a held robot's cell, the fallback's
    /// cell, or its ranking without the cells a stalled group's plan holds.
    fn ranked(&mut self, obs: &FleetObs, w: &mut Work, actions: &[Action]) -> Vec<Vec<Cell>> {
        (0..obs.len())
            .map(|i| {
                if obs.is_held(i) {
                    vec![obs.positions[i]]
                } else if let Some(c) = w.driven[i] {
                    vec![c]
                } else if obs.active[i] {
                    let policy = w.probs[i].map(|p| (actions[i], p));
                    let k = std::mem::take(&mut w.keys[i]);
                    let mut r = self.ranked_options(obs, i, w.planned[i], policy, k);
                    // Out of a stalled group's way.
                    let dims = self.dims;
                    r.retain(|&c| c == obs.positions[i] || !self.rescue.reserved(dims.idx(c)));
                    r
                } else {
                    Vec::new()
                }
            })
            .collect()
    }

    /// Stage 7: the traffic record, the counters and timings, what the budget learned, and
    /// the decisions of the step.
    fn record(&mut self, obs: &FleetObs, w: Work, actions: &[Action]) {
        let n = obs.len();
        let shielded: Vec<bool> = (0..n)
            .map(|i| obs.active[i] && actions[i] != w.proposed[i])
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
            self.rank.flow.record(self.dims, &from, actions);
        }
        for i in 0..n {
            if obs.active[i] {
                self.occ[self.dims.idx(obs.positions[i]) as usize] = u32::MAX;
            }
        }
        let [t0, t1, t2, t_keys, t3] = w.clock;
        let t4 = Instant::now();
        let ms = |a: Instant, b: Instant| (b - a).as_secs_f64() * 1e3;
        self.stats.fuse_ms += ms(t0, t1);
        self.stats.plan_ms += ms(t1, t2);
        self.stats.keys_ms += ms(t2, t_keys);
        self.stats.policy_ms += ms(t_keys, t3);
        self.stats.infer_ms += self.brain.infer_ms - w.infer_before;
        self.stats.shield_ms += ms(t3, t4);
        self.stats.steps += 1;
        let mut fb = w.fb;
        if w.deadlines.is_some() {
            let live = obs.active.iter().filter(|a| **a).count();
            let swap_ms = self.resolution.tables.build_ms - w.swap_ms_before;
            self.budget
                .estimates
                .learn((ms(t3, t4) - swap_ms).max(0.0), live, 0.0, 0);
            fb.cut_steps = fb.any() as u64;
        }
        self.budget.fallbacks = fb;
        self.budget.fallback_sums.add(&fb);
        self.decisions = (0..n)
            .map(|i| Decision {
                action: actions[i],
                reason: w.reasons[i],
                shielded: shielded[i],
            })
            .collect();
    }
}

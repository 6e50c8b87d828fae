//! `lacam`: full-information LaCAM, planned once and executed one configuration a step,
//! replanned when the world deviates.

use super::moves::{apply_to_truth, moves_to};
use super::policy::{FleetError, FleetPolicy, PolicySetup, PolicyStats};
use crate::grid::{Action, Cell, Grid};
use crate::planners::{lacam, FollowRule, Pibt};
use crate::sim::{CollisionSystem, FleetObs, OnTarget};

/// `lacam`: full-information LaCAM. It plans the whole episode once, then executes the
/// plan one configuration at a time: an agent that the collision system held back (under
/// `priority`, following a higher index) simply tries again at the next step while the
/// others wait at the configuration. It replans when the world deviates (dynamic
/// obstacles, new goals) and falls back to a PIBT step while no plan is found.
pub struct LacamPolicy {
    grid: Grid,
    cycles: bool,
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
    pub fn new(setup: &PolicySetup) -> Result<Self, FleetError> {
        let grid = setup
            .known
            .ok_or(FleetError::NeedsTrueMap("lacam"))?
            .clone();
        Ok(LacamPolicy {
            grid,
            cycles: setup.collision == CollisionSystem::Soft,
            vanish: setup.on_target == OnTarget::Finish,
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

    /// Next cells for every agent (the expert's labels for the learned policy): the
    /// current LaCAM plan's next configuration, planned again when the goals changed, the
    /// fleet left the plan or stood still for 3 steps; PIBT's step while there is none.
    pub fn next_cells(&mut self, obs: &FleetObs) -> Vec<Cell> {
        let d = self.grid.dims();
        let goals: Vec<u32> = obs.goals.iter().map(|c| d.idx(*c)).collect();
        let pos: Vec<u32> = obs.positions.iter().map(|c| d.idx(*c)).collect();
        let mut replan = goals != self.goals;
        self.follow_goals(&goals);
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
        if self.plan.is_empty() && obs.step >= self.retry_at {
            self.solve(obs, &pos);
        }
        if self.plan.is_empty() {
            let pibt = self.pibt.as_mut().expect("created by follow_goals");
            return pibt
                .step(&self.grid, &pos, &obs.active)
                .into_iter()
                .map(|c| d.cell(c))
                .collect();
        }
        self.next_of_plan(obs, &pos)
    }

    /// The configuration generator, created at the first step, with every agent's goal.
    fn follow_goals(&mut self, goals: &[u32]) {
        let (cycles, rule, vanish) = (self.cycles, self.rule, self.vanish);
        let pibt = self.pibt.get_or_insert_with(|| {
            Pibt::new(&self.grid, goals, self.seed)
                .with_cycles(cycles)
                .with_rule(rule)
                .with_vanishing(vanish)
        });
        for (i, &g) in goals.iter().enumerate() {
            if pibt.goal(i) != Some(g) {
                pibt.set_goal(&self.grid, i, g);
            }
        }
    }

    /// A new LaCAM plan from where the fleet stands (a failed search waits 32 steps).
    fn solve(&mut self, obs: &FleetObs, pos: &[u32]) {
        let pibt = self.pibt.as_mut().expect("created by follow_goals");
        let starts: Vec<u32> = (0..pos.len())
            .map(|i| if obs.active[i] { pos[i] } else { lacam::GONE })
            .collect();
        self.plans += 1;
        match lacam::solve(
            &self.grid,
            &starts,
            &self.goals,
            pibt,
            lacam::LacamLimits {
                max_nodes: 20_000,
                ..Default::default()
            },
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

    /// The plan's next configuration past those the fleet has fully reached (a robot not
    /// next to its cell there waits).
    fn next_of_plan(&mut self, obs: &FleetObs, pos: &[u32]) -> Vec<Cell> {
        let d = self.grid.dims();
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

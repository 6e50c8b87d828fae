//! A LoRR run written in the competition's output JSON (the Start-Kit's
//! `BaseSystem::saveResults`, tag `2023-archive`), so that PlanViz
//! (MAPF-Competition/PlanViz) replays our actions and the Start-Kit's tools read them.
//!
//! Fields: `actionModel`, `AllValid` (`Yes` unless a joint action was refused or a plan came
//! late), `teamSize`, `start` (`[row, col, heading]`), `numTaskFinished`, `sumOfCost` and
//! `makespan` (every robot has a task every step, so `teamSize * steps` and `steps`),
//! `actualPaths` and `plannerPaths` (one comma-separated letter per step and robot),
//! `plannerTimes` (seconds per planner call), `errors` (`[agent, other, timestep,
//! message]`, `-1` for no robot), `events` (per robot `[task id, timestep, "assigned" |
//! "finished"]`) and `tasks` (`[task id, row, col]`).
//!
//! Robots that move on the grid write PlanViz's `MAPF` (grid moves, `U` up = row - 1, `D`,
//! `L`, `R`, `W` wait, `T` no action in time); robots that turn (`--motion rotate`) write the
//! Start-Kit's own `MAPF_T` (`F` forward, `R` clockwise, `C` counter-clockwise, `W`). Every
//! start heading is `E` (the Start-Kit's heading 0).

use super::lorr_judge::LorrFault;
use crate::grid::{Action, Dims};
use crate::motion::{Command, Motion};
use serde_json::{json, Value};

/// The output's `actionModel` for `motion`.
fn action_model(motion: Motion) -> &'static str {
    match motion {
        Motion::Grid => "MAPF",
        Motion::Rotate => "MAPF_T",
    }
}

/// One robot's action in a timestep: a grid move, or a turning robot's command.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Step {
    Move(Action),
    Turn(Command),
}

impl Step {
    /// Its letter in `actualPaths` and `plannerPaths`.
    fn letter(self) -> u8 {
        match self {
            Step::Move(Action::Up) => b'U',
            Step::Move(Action::Down) => b'D',
            Step::Move(Action::Left) => b'L',
            Step::Move(Action::Right) => b'R',
            Step::Move(Action::Wait) | Step::Turn(Command::Wait) => b'W',
            Step::Turn(c) => c.lorr_letter() as u8,
        }
    }
}

/// No action in time (the Start-Kit's `NA`).
const TIMEOUT: u8 = b'T';

/// Everything of a run that its output JSON needs, recorded step by step.
#[derive(Clone, Debug)]
pub struct LorrLog {
    motion: Motion,
    dims: Dims,
    starts: Vec<u32>,
    actual: Vec<Vec<u8>>,
    planned: Vec<Vec<u8>>,
    times: Vec<f64>,
    errors: Vec<Value>,
    events: Vec<Vec<Value>>,
    /// Task id -> cell, and each robot's current task id.
    tasks: Vec<u32>,
    current: Vec<usize>,
    finished: u64,
    all_valid: bool,
    steps: u32,
}

impl LorrLog {
    /// A log whose robots start at `starts` with their first tasks `first` (ids 0..n,
    /// assigned at timestep 0).
    pub fn new(motion: Motion, dims: Dims, starts: &[u32], first: &[u32]) -> LorrLog {
        let mut log = LorrLog {
            motion,
            dims,
            starts: starts.to_vec(),
            actual: vec![Vec::new(); starts.len()],
            planned: vec![Vec::new(); starts.len()],
            times: Vec::new(),
            errors: Vec::new(),
            events: vec![Vec::new(); starts.len()],
            tasks: Vec::new(),
            current: vec![0; starts.len()],
            finished: 0,
            all_valid: true,
            steps: 0,
        };
        for (k, &cell) in first.iter().enumerate() {
            log.assign(k, cell, 0);
        }
        log
    }

    /// One planner call that took `seconds`.
    pub fn planner_time(&mut self, seconds: f64) {
        self.times.push(seconds);
    }

    /// One timestep: what the planner asked (`None`: nothing in time), what was carried
    /// out, the fault that refused the plan, and the robots that finished their task and
    /// got their next one (index order), at timestep `t` (after the move).
    pub fn step(
        &mut self,
        t: u32,
        asked: Option<&[Step]>,
        done: &[Step],
        fault: Option<&LorrFault>,
    ) {
        for (k, &a) in done.iter().enumerate() {
            self.actual[k].push(a.letter());
            let p = asked.map_or(TIMEOUT, |asked| asked[k].letter());
            self.planned[k].push(p);
        }
        match (asked, fault) {
            (None, _) => {
                self.all_valid = false;
                self.errors
                    .push(json!([-1, -1, t, "incorrect vector size"]));
            }
            (Some(_), Some(f)) => {
                self.all_valid = false;
                let other = f.other.map_or(-1, |o| o as i64);
                self.errors.push(json!([f.agent, other, t, f.message]));
            }
            _ => {}
        }
        self.steps = t;
    }

    /// Robot `k` finished its task at timestep `t` and got the task at `next`.
    pub fn finished(&mut self, k: usize, next: u32, t: u32) {
        self.events[k].push(json!([self.current[k], t, "finished"]));
        self.finished += 1;
        self.assign(k, next, t);
    }

    fn assign(&mut self, k: usize, cell: u32, t: u32) {
        let id = self.tasks.len();
        self.tasks.push(cell);
        self.current[k] = id;
        self.events[k].push(json!([id, t, "assigned"]));
    }

    /// Tasks finished so far (`numTaskFinished`).
    pub fn tasks_finished(&self) -> u64 {
        self.finished
    }

    /// The output JSON.
    pub fn to_json(&self) -> Value {
        let rc = |cell: u32| {
            let c = self.dims.cell(cell);
            (c.row, c.col)
        };
        let paths = |p: &[Vec<u8>]| -> Vec<String> {
            p.iter()
                .map(|letters| {
                    let parts: Vec<String> =
                        letters.iter().map(|&l| (l as char).to_string()).collect();
                    parts.join(",")
                })
                .collect()
        };
        let n = self.starts.len();
        json!({
            "actionModel": action_model(self.motion),
            "AllValid": if self.all_valid { "Yes" } else { "No" },
            "teamSize": n,
            "start": self.starts.iter().map(|&s| { let (r, c) = rc(s); json!([r, c, "E"]) }).collect::<Vec<_>>(),
            "numTaskFinished": self.finished,
            "sumOfCost": n as u64 * u64::from(self.steps),
            "makespan": if n == 0 { 0 } else { self.steps },
            "actualPaths": paths(&self.actual),
            "plannerPaths": paths(&self.planned),
            "plannerTimes": self.times,
            "errors": self.errors,
            "events": self.events,
            "tasks": self.tasks.iter().enumerate().map(|(id, &cell)| { let (r, c) = rc(cell); json!([id, r, c]) }).collect::<Vec<_>>(),
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_log_writes_the_start_kits_fields() {
        let dims = crate::grid::Grid::new(2, 3).dims();
        let mut log = LorrLog::new(Motion::Grid, dims, &[0, 5], &[2, 3]);
        log.planner_time(0.01);
        let steps = [Step::Move(Action::Right), Step::Move(Action::Wait)];
        log.step(1, Some(&steps), &steps, None);
        log.step(2, None, &[Step::Move(Action::Wait); 2], None);
        log.finished(0, 4, 2);
        let j = log.to_json();
        assert_eq!(j["actionModel"], "MAPF");
        assert_eq!(j["AllValid"], "No", "a late plan");
        assert_eq!(j["start"], json!([[0, 0, "E"], [1, 2, "E"]]));
        assert_eq!(j["actualPaths"], json!(["R,W", "W,W"]));
        assert_eq!(j["plannerPaths"], json!(["R,T", "W,T"]));
        assert_eq!(j["numTaskFinished"], 1);
        assert_eq!(j["sumOfCost"], 4);
        assert_eq!(j["makespan"], 2);
        assert_eq!(
            j["events"][0],
            json!([[0, 0, "assigned"], [0, 2, "finished"], [2, 2, "assigned"]])
        );
        assert_eq!(j["tasks"], json!([[0, 0, 2], [1, 1, 0], [2, 1, 1]]));
        assert_eq!(j["errors"], json!([[-1, -1, 2, "incorrect vector size"]]));
        // Robots that turn write the Start-Kit's own model and letters.
        let mut log = LorrLog::new(Motion::Rotate, dims, &[0, 5], &[2, 3]);
        let steps = [Step::Turn(Command::Forward), Step::Turn(Command::TurnCcw)];
        log.step(1, Some(&steps), &steps, None);
        let steps = [Step::Turn(Command::TurnCw), Step::Turn(Command::Wait)];
        log.step(2, Some(&steps), &steps, None);
        let j = log.to_json();
        assert_eq!(j["actionModel"], "MAPF_T");
        assert_eq!(j["actualPaths"], json!(["F,R", "C,W"]));
    }
}

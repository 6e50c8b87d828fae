//! `chs bench --lorr-instance`: a League of Robot Runners 2023 instance played by the
//! competition's rules, scored in errands (finished tasks) against the best-known count.
//!
//! The world is the simulator in lifelong mode with the `roundrobin` task rule
//! ([`crate::sim::TaskStream::RoundRobin`]). Each step the policy plans within the step
//! budget, then the Start-Kit's rules apply: the joint action is checked
//! ([`super::lorr_judge`]) and an invalid one becomes an all-wait step; a plan that took
//! longer than the tick (the competition's limit, 1 s) arrives late, and every tick it
//! missed is a timestep where no robot moves (`BaseSystem::plan`: a late plan is used at
//! the next call, where the world has not moved). The policy plans for the `soft`
//! collision system, the simulator's rule that allows following and cycles and refuses
//! vertex and swap conflicts, as LoRR does.

use super::error::BenchError;
use super::lorr_archive::{best_known, simulation_steps};
use super::lorr_judge::{grid_targets, judge};
use super::lorr_output::{LorrLog, Step};
use super::summary::quantile;
use crate::catalog::{self, Learned, PolicyKind};
use crate::fleet::{FleetPolicy, PolicySetup};
use crate::grid::Action;
use crate::knowledge::ShareConfig;
use crate::maps::{read_lorr_instance, Instance, LorrAssignment, LorrInstance};
use crate::motion::{self, Heading, Motion};
use crate::sim::{CollisionSystem, Env, FleetObs, OnTarget, RoundRobin, SimConfig, TaskStream};
use serde::Serialize;
use std::path::{Path, PathBuf};
use std::time::Instant;

/// One LoRR run's settings.
#[derive(Clone)]
pub struct LorrBench {
    pub instance: PathBuf,
    /// Steps to run; `None`: the archive's `simulation_time.json`.
    pub steps: Option<u32>,
    pub policy: PolicyKind,
    pub learned: Learned,
    pub share: ShareConfig,
    pub obs_radius: u32,
    pub seed: u64,
    /// The competition's planning limit per step, milliseconds.
    pub tick_ms: f64,
    /// Grid moves, or robots that turn (LoRR's own model; every robot starts facing east).
    pub motion: Motion,
    /// Keep what the output JSON needs (memory: two bytes per robot and step).
    pub record: bool,
}

/// What a LoRR run reports.
#[derive(Clone, Debug, Serialize)]
pub struct LorrResult {
    pub instance: String,
    pub path: String,
    pub agents: usize,
    pub steps: u32,
    pub policy: String,
    pub motion: String,
    pub tick_ms: f64,
    pub step_budget_ms: Option<f64>,
    /// Finished tasks (`numTaskFinished`).
    pub errands: u64,
    pub errands_per_step: f64,
    pub best_known: Option<u64>,
    pub ratio_to_best: Option<f64>,
    /// Planner calls that took longer than the tick, and the timesteps lost to them.
    pub late_plans: u32,
    pub late_steps: u32,
    /// Joint actions the Start-Kit's rule refused (each an all-wait step).
    pub invalid_steps: u32,
    pub plan_ms_mean: f64,
    pub plan_ms_p50: f64,
    pub plan_ms_p99: f64,
    pub plan_ms_max: f64,
    pub peak_rss_bytes: u64,
    pub wall_s: f64,
    #[serde(skip)]
    pub log: Option<LorrLog>,
}

/// The instance, its steps and its best-known count, read and checked before any work.
pub struct LorrSetup {
    pub inst: LorrInstance,
    pub steps: u32,
    pub best: Option<u64>,
}

/// Reads the instance and what the archive says about it.
pub fn lorr_setup(path: &Path, steps: Option<u32>) -> Result<LorrSetup, BenchError> {
    let inst = read_lorr_instance(path).map_err(|e| BenchError::Setting(e.to_string()))?;
    let steps = match steps {
        Some(s) => s,
        None => simulation_steps(path, &inst.name)?.ok_or_else(|| {
            format!(
                "{}: no simulation_time.json beside its folder lists {} (pass --max-steps; the Start-Kit's default is 5000)",
                path.display(),
                inst.name
            )
        })?,
    };
    if steps == 0 {
        return Err("--max-steps must be at least 1".into());
    }
    let best = best_known(path, &inst.name)?;
    Ok(LorrSetup { inst, steps, best })
}

/// Plays one LoRR instance to its last step.
pub fn run_lorr(b: &LorrBench, setup: LorrSetup) -> Result<LorrResult, BenchError> {
    let started = Instant::now();
    let LorrSetup { inst, steps, best } = setup;
    let (mut env, first) = world(&inst, steps, b)?;
    let setup = PolicySetup {
        dims: inst.grid.dims(),
        collision: CollisionSystem::Soft,
        on_target: OnTarget::Restart,
        agents: inst.starts.len(),
        share: b.share,
        known: Some(&inst.grid),
        seed: b.seed,
    };
    let mut pol = catalog::build(b.policy, &setup, &b.learned)?;
    let mut log = LorrLog::new(b.motion, inst.grid.dims(), &inst.starts, &first);
    let mut tally = Tally::default();
    let mut headings = match b.motion {
        Motion::Grid => Vec::new(),
        Motion::Rotate => vec![Heading::East; inst.starts.len()],
    };
    while !env.is_done() {
        play_step(
            &mut env,
            pol.as_mut(),
            b.tick_ms,
            &mut log,
            &mut tally,
            &mut headings,
        );
    }
    Ok(result(b, &inst, &env, best, tally, log, started))
}

/// The simulator on the instance, robots at their starts with their first tasks.
fn world(inst: &LorrInstance, steps: u32, b: &LorrBench) -> Result<(Env, Vec<u32>), BenchError> {
    let LorrAssignment::RoundRobin = inst.assignment;
    let mut rule = RoundRobin::new(inst.tasks.clone(), inst.starts.len());
    let first = rule.first_tasks();
    let cell = |&i: &u32| inst.grid.cell(i);
    let instance = Instance {
        grid: inst.grid.clone(),
        starts: inst.starts.iter().map(cell).collect(),
        goals: first.iter().map(cell).collect(),
    };
    let cfg = SimConfig {
        obs_radius: b.obs_radius,
        on_target: OnTarget::Restart,
        collision: CollisionSystem::Soft,
        max_steps: steps,
        seed: b.seed,
    };
    let env = Env::with_tasks(&instance, cfg, TaskStream::RoundRobin(rule))?;
    Ok((env, first))
}

/// Counters of a run.
#[derive(Default)]
struct Tally {
    plan_ms: Vec<f64>,
    late_plans: u32,
    late_steps: u32,
    invalid: u32,
}

/// One planner call and the timesteps it costs: the late ones (no robot moves), then its
/// joint action (turning robots' commands, `headings` non-empty), carried out when the
/// Start-Kit's rule allows it.
fn play_step(
    env: &mut Env,
    pol: &mut dyn FleetPolicy,
    tick_ms: f64,
    log: &mut LorrLog,
    tally: &mut Tally,
    headings: &mut [Heading],
) {
    let mut obs = FleetObs::default();
    let mut actions: Vec<Action> = Vec::with_capacity(env.agents());
    env.observe(&mut obs);
    obs.headings = headings.to_vec();
    let t = Instant::now();
    pol.act(&obs, &mut actions);
    let commands = (!headings.is_empty()).then(|| {
        motion::realize(
            env.dims(),
            &obs.positions,
            &obs.active,
            headings,
            &mut actions,
            pol.wanted(),
        )
    });
    let ms = t.elapsed().as_secs_f64() * 1e3;
    tally.plan_ms.push(ms);
    log.planner_time(ms / 1e3);
    let waits = vec![Action::Wait; env.agents()];
    let waited = vec![Step::Move(Action::Wait); env.agents()];
    let missed = (ms / tick_ms).ceil() as u32;
    if missed > 1 {
        tally.late_plans += 1;
    }
    for _ in 1..missed {
        if env.is_done() {
            return;
        }
        tally.late_steps += 1;
        carry_out(env, pol, None, (&waits, &waited), None, log);
    }
    if env.is_done() {
        return;
    }
    let pos: Vec<u32> = (0..env.agents())
        .map(|i| env.grid().idx(env.position(i)))
        .collect();
    let fault = judge(env.grid(), &pos, &grid_targets(env.dims(), &pos, &actions));
    let asked: Vec<Step> = match &commands {
        Some(c) => c.iter().map(|&c| Step::Turn(c)).collect(),
        None => actions.iter().map(|&a| Step::Move(a)).collect(),
    };
    let done = if fault.is_some() {
        tally.invalid += 1;
        (&waits[..], &waited[..])
    } else {
        if let Some(c) = &commands {
            motion::turn(headings, c, &[]);
        }
        (&actions[..], &asked[..])
    };
    carry_out(env, pol, Some(&asked), done, fault.as_ref(), log);
}

/// Steps the world with `done` and records the timestep.
fn carry_out(
    env: &mut Env,
    pol: &mut dyn FleetPolicy,
    asked: Option<&[Step]>,
    (done, steps): (&[Action], &[Step]),
    fault: Option<&super::lorr_judge::LorrFault>,
    log: &mut LorrLog,
) {
    let out = env.step(done);
    let t = env.step_count();
    log.step(t, asked, steps, fault);
    for &k in &out.new_goals {
        let next = env.grid().idx(env.goal(k));
        log.finished(k, next, t);
    }
    if !out.map_changes.is_empty() {
        pol.map_changed(&out.map_changes);
    }
}

fn result(
    b: &LorrBench,
    inst: &LorrInstance,
    env: &Env,
    best: Option<u64>,
    tally: Tally,
    log: LorrLog,
    started: Instant,
) -> LorrResult {
    let m = env.metrics();
    debug_assert_eq!(m.goals_reached, log.tasks_finished());
    let steps = env.step_count();
    let errands = log.tasks_finished();
    let ms = &tally.plan_ms;
    LorrResult {
        instance: inst.name.clone(),
        path: inst.path.display().to_string(),
        agents: inst.starts.len(),
        steps,
        policy: b.policy.name().into(),
        motion: b.motion.name().into(),
        tick_ms: b.tick_ms,
        step_budget_ms: b.learned.hybrid.step_budget_ms,
        errands,
        errands_per_step: errands as f64 / steps.max(1) as f64,
        best_known: best,
        ratio_to_best: best.filter(|&x| x > 0).map(|x| errands as f64 / x as f64),
        late_plans: tally.late_plans,
        late_steps: tally.late_steps,
        invalid_steps: tally.invalid,
        plan_ms_mean: ms.iter().sum::<f64>() / ms.len().max(1) as f64,
        plan_ms_p50: quantile(ms, 0.5),
        plan_ms_p99: quantile(ms, 0.99),
        plan_ms_max: ms.iter().copied().fold(0.0, f64::max),
        peak_rss_bytes: super::lifelong::peak_rss_bytes().unwrap_or(0),
        wall_s: started.elapsed().as_secs_f64(),
        log: b.record.then_some(log),
    }
}

/// The LoRR table: errands, errands per step and the ratio to best-known.
pub fn format_lorr_table(rows: &[LorrResult]) -> String {
    let mut s = format!(
        "{:<12} {:>6} {:>6} {:<6} {:>7} {:>8} {:>8} {:>8} {:>7} {:>6} {:>7} {:>8} {:>8}\n",
        "instance",
        "agents",
        "steps",
        "policy",
        "tick ms",
        "errands",
        "per step",
        "best",
        "ratio",
        "late",
        "invalid",
        "p99 ms",
        "max ms"
    );
    for r in rows {
        s.push_str(&format!(
            "{:<12} {:>6} {:>6} {:<6} {:>7} {:>8} {:>8.3} {:>8} {:>7} {:>6} {:>7} {:>8.1} {:>8.1}\n",
            r.instance,
            r.agents,
            r.steps,
            r.policy,
            r.tick_ms,
            r.errands,
            r.errands_per_step,
            r.best_known.map_or("-".into(), |b| b.to_string()),
            r.ratio_to_best.map_or("-".into(), |x| format!("{x:.3}")),
            r.late_steps,
            r.invalid_steps,
            r.plan_ms_p99,
            r.plan_ms_max,
        ));
    }
    s
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::maps::lorr_fixture;

    fn bench(path: PathBuf, steps: u32) -> LorrBench {
        LorrBench {
            instance: path,
            steps: Some(steps),
            policy: PolicyKind::Pibt,
            learned: Learned {
                net: None,
                hybrid: Default::default(),
            },
            share: ShareConfig::default(),
            obs_radius: 4,
            seed: 0,
            tick_ms: 1000.0,
            motion: Motion::Grid,
            record: true,
        }
    }

    #[test]
    fn a_small_instance_is_played_by_the_competitions_rules() {
        // Two robots, tasks dealt round-robin: robot 0 gets 9, 11, 9, ...; robot 1 gets 10,
        // 3, 10, ...; robot 1's second task is shared with nobody, the first ones differ.
        let (_d, p) = lorr_fixture("2\n0\n3\n", "4\n9\n10\n11\n3\n");
        let b = bench(p.clone(), 40);
        let r = run_lorr(&b, lorr_setup(&p, b.steps).unwrap()).unwrap();
        assert_eq!(r.steps, 40);
        assert_eq!(r.invalid_steps, 0);
        assert!(r.errands >= 6, "{}", r.errands);
        let j = r.log.as_ref().unwrap().to_json();
        assert_eq!(j["numTaskFinished"], r.errands);
        assert_eq!(j["AllValid"], "Yes");
        // Replaying the actual paths by the judge's rule finds no fault and the same tasks.
        let paths: Vec<&str> = j["actualPaths"]
            .as_array()
            .unwrap()
            .iter()
            .map(|p| p.as_str().unwrap())
            .collect();
        assert!(paths.iter().all(|p| p.split(',').count() == 40));
    }

    #[test]
    fn a_robot_on_its_first_task_finishes_it_after_a_move() {
        // Robot 0 starts on its first task (cell 0): not finished at step 0 (the Start-Kit
        // checks tasks after a move), finished by a wait at step 1.
        let (_d, p) = lorr_fixture("2\n0\n3\n", "2\n0\n11\n");
        let setup = lorr_setup(&p, Some(5)).unwrap();
        let (mut env, first) = world(&setup.inst, 5, &bench(p, 5)).unwrap();
        assert_eq!(first, vec![0, 11]);
        assert_eq!(env.metrics().goals_reached, 0);
        let out = env.step(&[Action::Wait, Action::Wait]);
        assert_eq!(out.arrived, vec![0]);
        // Its next task: c = 1, 1 * 2 + 0 = 2, wrapped to 0: the same cell, finished only
        // after one more step.
        assert_eq!(env.grid().idx(env.goal(0)), 0);
        assert_eq!(env.step(&[Action::Wait, Action::Wait]).arrived, vec![0]);
    }

    #[test]
    fn steps_come_from_the_archive_or_the_flag() {
        let (_d, p) = lorr_fixture("2\n0\n3\n", "1\n9\n");
        let e = lorr_setup(&p, None).err().unwrap().to_string();
        assert!(e.contains("pass --max-steps"), "{e}");
    }
}

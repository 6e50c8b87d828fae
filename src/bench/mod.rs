//! The paper's experimental grid, as `chs bench` runs it: instances by (size, density,
//! agents, seed), one episode each, summarised per cell with a 95 % interval on SR.
//!
//! This file builds the jobs and runs them on worker threads; beside it, `summary` turns
//! episodes into the table's rows (with the paper's numbers), `lifelong` measures and
//! prints what a `restart` run reports (throughput, step-time quantiles, memory), `replan`
//! is `chs bench-replan`'s experiment and `inference` `chs bench-inference`'s timing;
//! `lorr` plays a League of Robot Runners instance by the competition's rules (its judge,
//! output JSON and the archive's best-known counts beside it). Their items
//! are re-exported here, so every path stays `chs::bench::...`.

mod error;
mod inference;
mod jobs;
mod lifelong;
mod lorr;
mod lorr_archive;
mod lorr_judge;
mod lorr_output;
mod record;
mod replan;
mod spec;
mod summary;

pub use error::BenchError;
pub use inference::{inference_latency, InferenceLatency};
pub use lifelong::{format_lifelong_table, peak_rss_bytes, reset_peak_rss};
pub use lorr::{format_lorr_table, lorr_setup, run_lorr, LorrBench, LorrResult, LorrSetup};
pub use lorr_archive::{best_known, best_solution_path, simulation_steps};
pub use lorr_judge::{grid_targets, judge, LorrFault};
pub use lorr_output::{LorrLog, Step as LorrStep};
pub use record::{EpisodeRecord, EpisodeRun};
pub use replan::{replan_experiment, ReplanResult};
pub use spec::{BenchSpec, MapSource};
pub use summary::{
    format_fallbacks, format_table, paper_cell, quantile, summarise, wilson95, PaperCell,
    SummaryRow,
};

use crate::catalog::{self, Learned, PolicyKind};
use crate::fleet::{PolicySetup, PolicyStats};
use crate::grid::Action;
use crate::knowledge::ShareConfig;
use crate::maps::Instance;
use crate::motion::{self, Heading, Motion};
use crate::sim::{
    default_max_steps, Delays, DynamicEvent, Env, EpisodeMetrics, FleetObs, SimConfig, TaskStream,
};
use jobs::{instance, jobs, Job};
use std::sync::atomic::{AtomicUsize, Ordering};
use std::sync::Mutex;
use std::time::Instant;

/// What an episode's world does besides executing the joint actions.
#[derive(Clone, Debug, Default)]
pub struct Disturbances {
    /// Scripted map changes (dynamic obstacles).
    pub events: Vec<DynamicEvent>,
    /// Each step, every robot fails to move with this probability.
    pub delay: f64,
    /// Robots frozen for [`crate::sim::FREEZE_STEPS`] steps at a random time.
    pub freeze: usize,
    /// How the robots move: on the grid, or turning in place first (each robot's first
    /// heading drawn from the episode's seed).
    pub motion: Motion,
}

/// Runs one episode to the end and records it.
pub fn run_episode(
    inst: &Instance,
    sim: SimConfig,
    policy: PolicyKind,
    share: ShareConfig,
    world: Disturbances,
    model: Option<std::sync::Arc<dyn crate::learned::PolicyNet>>,
    hybrid: crate::hybrid::HybridConfig,
) -> Result<(EpisodeMetrics, u32, f64, f64, PolicyStats), BenchError> {
    let learned = Learned { net: model, hybrid };
    let run = run_episode_with(
        inst,
        TaskStream::Component,
        sim,
        policy,
        share,
        world,
        learned,
    )?;
    let total: f64 = run.step_ms.iter().sum();
    let worst = run.step_ms.iter().copied().fold(0.0, f64::max);
    Ok((
        run.metrics,
        run.steps,
        total / run.steps.max(1) as f64,
        worst,
        run.stats,
    ))
}

/// [`run_episode`] with a task stream for `restart` goals, keeping every step's time.
pub fn run_episode_with(
    inst: &Instance,
    tasks: TaskStream,
    sim: SimConfig,
    policy: PolicyKind,
    share: ShareConfig,
    world: Disturbances,
    learned: Learned,
) -> Result<EpisodeRun, BenchError> {
    let mut env = Env::new(inst, sim.clone())?;
    env.set_tasks(tasks)?;
    env.schedule(world.events)?;
    let mut delays = Delays::new(
        world.delay,
        world.freeze,
        inst.agents(),
        sim.max_steps,
        sim.seed,
    )?;
    let setup = PolicySetup {
        dims: inst.grid.dims(),
        collision: sim.collision,
        on_target: sim.on_target,
        agents: inst.agents(),
        share,
        known: Some(&inst.grid),
        seed: sim.seed,
    };
    let mut pol = catalog::build(policy, &setup, &learned)?;
    let mut obs = FleetObs::default();
    let mut actions: Vec<Action> = Vec::with_capacity(inst.agents());
    let mut step_ms = Vec::with_capacity(sim.max_steps.min(1 << 16) as usize);
    let mut mem = 0;
    let mut body = Bodies::new(world.motion, inst.agents(), sim.seed);
    while !env.is_done() {
        env.observe(&mut obs);
        obs.headings.clone_from(&body.headings);
        let t = Instant::now();
        pol.act(&obs, &mut actions);
        step_ms.push(t.elapsed().as_secs_f64() * 1e3);
        let failed = if delays.is_none() {
            &[][..]
        } else {
            delays.draw(env.step_count(), actions.len())
        };
        body.realize(&env, &obs, &mut actions, pol.wanted(), failed);
        let out = env.step_failing(&actions, failed);
        if !out.map_changes.is_empty() {
            pol.map_changed(&out.map_changes);
        }
        if env.step_count() == 1 || env.step_count() % 64 == 0 {
            mem = mem.max(pol.stats().memory_bytes);
        }
    }
    let steps = env.step_count();
    let mut stats = pol.stats();
    stats.memory_bytes = stats.memory_bytes.max(mem);
    Ok(EpisodeRun {
        metrics: env.metrics(),
        steps,
        step_ms,
        stats,
        turns: body.turns,
    })
}

/// The headings of a rotating fleet beside the simulator that moves it (empty under grid
/// motion), and the turns made.
struct Bodies {
    headings: Vec<Heading>,
    turns: u64,
}

impl Bodies {
    fn new(motion: Motion, agents: usize, seed: u64) -> Bodies {
        use rand::{Rng, SeedableRng};
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed ^ 0x7u64.rotate_right(3));
        let headings = match motion {
            Motion::Grid => Vec::new(),
            Motion::Rotate => (0..agents)
                .map(|_| Heading::ALL[rng.random_range(0..4)])
                .collect(),
        };
        Bodies { headings, turns: 0 }
    }

    /// Under rotation, the joint move becomes the robots' commands (`actions` the moves
    /// they make), and every robot that does not fail turns as told.
    fn realize(
        &mut self,
        env: &Env,
        obs: &FleetObs,
        actions: &mut [Action],
        wanted: &[Action],
        failed: &[bool],
    ) {
        if self.headings.is_empty() {
            return;
        }
        let commands = motion::realize(
            env.dims(),
            &obs.positions,
            &obs.active,
            &self.headings,
            actions,
            wanted,
        );
        self.turns += motion::turn(&mut self.headings, &commands, failed);
    }
}

/// Random dynamic obstacles for one episode: `per_step` free cells (not starts or goals)
/// toggled at each step, reproducible from the seed.
pub fn random_events(inst: &Instance, per_step: u32, steps: u32, seed: u64) -> Vec<DynamicEvent> {
    use rand::{Rng, SeedableRng};
    if per_step == 0 {
        return Vec::new();
    }
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed ^ 0xd1ce);
    let d = inst.grid.dims();
    let reserved: std::collections::HashSet<_> = inst.starts.iter().chain(&inst.goals).collect();
    let mut blocked: Vec<bool> = (0..d.len() as u32)
        .map(|i| crate::grid::Passability::is_blocked(&inst.grid, i))
        .collect();
    let mut events = Vec::new();
    for step in 1..steps {
        for _ in 0..per_step {
            let c = d.cell(rng.random_range(0..d.len() as u32));
            if reserved.contains(&c) {
                continue;
            }
            let i = d.idx(c) as usize;
            blocked[i] = !blocked[i];
            events.push(DynamicEvent {
                step,
                cell: c,
                blocked: blocked[i],
            });
        }
    }
    events
}

/// Checks a spec before any work starts, so that bad input fails fast and clearly.
pub fn validate(spec: &BenchSpec) -> Result<(), BenchError> {
    if spec.agents.is_empty() || spec.agents.contains(&0) {
        return Err("--agents needs positive agent counts".into());
    }
    if spec.seeds == 0 {
        return Err("--seeds must be at least 1".into());
    }
    if spec.policies.is_empty() {
        return Err("--policy needs at least one policy".into());
    }
    if spec.policies.iter().any(|p| p.needs_model()) && spec.model.is_none() {
        return Err("policies epom and chs need the learned model (--model)".into());
    }
    if !(0.0..1.0).contains(&spec.delay) {
        return Err(BenchError::Setting(format!(
            "--delay must be in [0, 1), got {}",
            spec.delay
        )));
    }
    if let Some(&n) = spec.agents.iter().min().filter(|&&n| spec.freeze > n) {
        return Err(BenchError::Setting(format!(
            "--freeze {} is more robots than --agents {n}",
            spec.freeze
        )));
    }
    if spec.obs_radius == 0 || spec.obs_radius > 32 {
        return Err("--obs-radius must be in 1..=32".into());
    }
    if let MapSource::Lorr(l) = &spec.source {
        crate::maps::lorr_warehouse(l)?;
    }
    if let MapSource::Random { sizes, densities } = &spec.source {
        if let Some(d) = densities.iter().find(|d| !(0.0..1.0).contains(*d)) {
            return Err(BenchError::Setting(format!(
                "--density must be in [0, 1), got {d}"
            )));
        }
        if let Some(s) = sizes.iter().find(|s| **s < 2 || **s > 4096) {
            return Err(BenchError::Setting(format!(
                "--size must be in 2..=4096, got {s}"
            )));
        }
    }
    Ok(())
}

/// Runs every episode of `spec` on `spec.threads` threads; `progress(done, total)` is
/// called after each episode.
pub fn run(
    spec: &BenchSpec,
    progress: &(dyn Fn(usize, usize) + Sync),
) -> Result<(Vec<EpisodeRecord>, Vec<SummaryRow>), BenchError> {
    validate(spec)?;
    let jobs = jobs(spec);
    let next = AtomicUsize::new(0);
    let done = AtomicUsize::new(0);
    let results: Mutex<Vec<Option<Result<EpisodeRecord, BenchError>>>> =
        Mutex::new((0..jobs.len()).map(|_| None).collect());
    std::thread::scope(|scope| {
        for _ in 0..spec.threads.max(1) {
            scope.spawn(|| loop {
                let k = next.fetch_add(1, Ordering::Relaxed);
                let Some(job) = jobs.get(k) else { break };
                let r = run_job(spec, job);
                let failed = r.is_err();
                results.lock().expect("no panics while holding the lock")[k] = Some(r);
                progress(done.fetch_add(1, Ordering::Relaxed) + 1, jobs.len());
                if failed {
                    next.store(jobs.len(), Ordering::Relaxed);
                }
            });
        }
    });
    let mut records = Vec::with_capacity(jobs.len());
    for r in results
        .into_inner()
        .expect("threads joined")
        .into_iter()
        .flatten()
    {
        records.push(r?);
    }
    let summary = summarise(&records);
    Ok((records, summary))
}

fn run_job(spec: &BenchSpec, job: &Job) -> Result<EpisodeRecord, BenchError> {
    let (inst, tasks) = instance(spec, job)?;
    let max_steps = spec
        .max_steps
        .unwrap_or_else(|| default_max_steps(job.size));
    let sim = SimConfig {
        obs_radius: spec.obs_radius,
        on_target: spec.on_target,
        collision: spec.collision,
        max_steps,
        seed: job.seed,
    };
    let world = Disturbances {
        events: random_events(&inst, spec.dynamic_per_step, max_steps, job.seed),
        delay: spec.delay,
        freeze: spec.freeze,
        motion: spec.motion,
    };
    let learned = Learned {
        net: spec.model.clone(),
        hybrid: spec.hybrid,
    };
    let per_episode = spec.threads <= 1 && reset_peak_rss();
    let run = run_episode_with(&inst, tasks, sim, job.policy, spec.share, world, learned)?;
    let total: f64 = run.step_ms.iter().sum();
    Ok(EpisodeRecord {
        map: job.map.clone(),
        size: job.size,
        density: job.density,
        agents: job.agents,
        seed: job.seed,
        policy: job.policy.name().into(),
        label: match (&spec.label, spec.motion) {
            (Some(l), _) => format!("{} ({l})", job.policy.name()),
            (None, Motion::Rotate) => format!("{} (rotate)", job.policy.name()),
            (None, Motion::Grid) => job.policy.name().into(),
        },
        knowledge: format!("{:?}", spec.share.mode).to_lowercase(),
        collision: format!("{:?}", spec.collision).to_lowercase(),
        delay: spec.delay,
        freeze: spec.freeze,
        max_steps,
        on_target: format!("{:?}", spec.on_target).to_lowercase(),
        metrics: run.metrics,
        steps: run.steps,
        plan_ms_per_step: total / run.steps.max(1) as f64,
        plan_ms_max_step: run.step_ms.iter().copied().fold(0.0, f64::max),
        plan_ms_p50: quantile(&run.step_ms, 0.5),
        plan_ms_p99: quantile(&run.step_ms, 0.99),
        step_ms: run.step_ms,
        expansions: run.stats.expansions,
        traffic: run.stats.traffic,
        memory_bytes: run.stats.memory_bytes,
        peak_rss_bytes: peak_rss_bytes().unwrap_or(0),
        peak_rss_per_episode: per_episode,
        fallbacks: run.stats.fallbacks,
        stalls: run.stats.stalls,
        motion: spec.motion.name().into(),
        turns: run.turns,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::sim::{CollisionSystem, OnTarget};

    #[test]
    fn small_run_produces_rows() {
        let spec = BenchSpec {
            source: MapSource::Random {
                sizes: vec![12],
                densities: vec![0.1],
            },
            agents: vec![2, 4],
            seeds: 3,
            first_seed: 0,
            max_steps: Some(64),
            policies: vec![PolicyKind::Dstar, PolicyKind::Pibt],
            share: ShareConfig::default(),
            collision: CollisionSystem::Priority,
            obs_radius: 2,
            on_target: OnTarget::Finish,
            threads: 2,
            dynamic_per_step: 0,
            delay: 0.0,
            freeze: 0,
            model: None,
            hybrid: Default::default(),
            label: None,
            motion: Motion::Grid,
        };
        let (eps, rows) = run(&spec, &|_, _| {}).unwrap();
        assert_eq!(eps.len(), 12);
        assert_eq!(rows.len(), 4);
        assert!(rows.iter().all(|r| r.episodes == 3 && r.lower_bound > 0.0));
        let t = format_table(&rows, true);
        assert!(t.contains("pibt") && t.contains("dstar"));
    }
}

//! The paper's experimental grid, as `chs bench` runs it: instances by (size, density,
//! agents, seed), one episode each, summarised per cell with a 95 % interval on SR.

use crate::catalog::{self, Learned, PolicyKind};
use crate::fleet::{PolicySetup, PolicyStats};
use crate::grid::{Action, Grid};
use crate::knowledge::{ShareConfig, Traffic};
use crate::maps::{place_agents, Instance, ScenEntry};
use crate::sim::{
    default_max_steps, CollisionSystem, DynamicEvent, Env, EpisodeMetrics, FleetObs, OnTarget,
    SimConfig,
};
use serde::{Deserialize, Serialize};
use std::sync::atomic::{AtomicUsize, Ordering};
use std::sync::Mutex;
use std::time::Instant;

/// Where the instances come from.
#[derive(Clone, Debug)]
pub enum MapSource {
    /// POGEMA-style random maps of every listed side and density.
    Random {
        sizes: Vec<u32>,
        densities: Vec<f64>,
    },
    /// One map file; agents from a scenario (in file order) or placed by seed.
    File {
        name: String,
        grid: Grid,
        scen: Option<Vec<ScenEntry>>,
    },
}

/// Everything that defines a benchmark run.
#[derive(Clone, Debug)]
pub struct BenchSpec {
    pub source: MapSource,
    pub agents: Vec<usize>,
    pub seeds: u64,
    pub first_seed: u64,
    pub max_steps: Option<u32>,
    pub policies: Vec<PolicyKind>,
    pub share: ShareConfig,
    pub collision: CollisionSystem,
    pub obs_radius: u32,
    pub on_target: OnTarget,
    pub threads: usize,
    /// Random dynamic obstacles: this many cells toggled per step (0 = static maps).
    pub dynamic_per_step: u32,
    /// The learned policy, loaded once and shared by every episode (`epom`, `chs`).
    pub model: Option<std::sync::Arc<dyn crate::learned::PolicyNet>>,
    pub hybrid: crate::hybrid::HybridConfig,
    /// A name for this run's variant (an ablation), kept in every row.
    pub label: Option<String>,
}

/// One episode's record in `--json` output.
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct EpisodeRecord {
    pub map: String,
    pub size: u32,
    pub density: f64,
    pub agents: usize,
    pub seed: u64,
    pub policy: String,
    /// The run's variant label (`--label`), or the policy name.
    pub label: String,
    pub knowledge: String,
    pub collision: String,
    pub max_steps: u32,
    #[serde(flatten)]
    pub metrics: EpisodeMetrics,
    pub steps: u32,
    pub plan_ms_per_step: f64,
    pub plan_ms_max_step: f64,
    pub expansions: u64,
    pub traffic: Traffic,
    pub memory_bytes: u64,
}

/// The paper's numbers for one cell (40x40 table only).
#[derive(Clone, Copy, Debug, Serialize, Deserialize, PartialEq)]
pub struct PaperCell {
    pub chs_sr: f64,
    pub chs_el: f64,
    pub scrimp_sr: f64,
    pub scrimp_el: f64,
    pub dhc_sr: f64,
    pub dhc_el: f64,
}

/// One summary row in `--json` output (and one line of the printed table).
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct SummaryRow {
    pub map: String,
    pub size: u32,
    pub density: f64,
    pub agents: usize,
    pub policy: String,
    pub label: String,
    pub knowledge: String,
    pub collision: String,
    pub episodes: usize,
    pub sr: f64,
    pub sr_ci95: [f64; 2],
    pub isr: f64,
    pub el: f64,
    pub mean_arrival: f64,
    pub makespan: f64,
    pub lower_bound: f64,
    pub conflicts: f64,
    pub blocked_moves: f64,
    pub obstacle_bumps: f64,
    pub traffic_cells: f64,
    pub traffic_bytes: f64,
    pub full_sync_bytes: f64,
    pub expansions_per_step: f64,
    pub plan_ms_per_step: f64,
    pub plan_ms_max_step: f64,
    pub paper: Option<PaperCell>,
}

/// One unit of work: an instance and a policy.
#[derive(Clone, Debug)]
struct Job {
    map: String,
    size: u32,
    density: f64,
    agents: usize,
    seed: u64,
    policy: PolicyKind,
}

/// Runs one episode to the end and records it.
pub fn run_episode(
    inst: &Instance,
    sim: SimConfig,
    policy: PolicyKind,
    share: ShareConfig,
    events: Vec<DynamicEvent>,
    model: Option<std::sync::Arc<dyn crate::learned::PolicyNet>>,
    hybrid: crate::hybrid::HybridConfig,
) -> Result<(EpisodeMetrics, u32, f64, f64, PolicyStats), String> {
    let mut env = Env::new(inst, sim.clone())?;
    env.schedule(events)?;
    let setup = PolicySetup {
        dims: inst.grid.dims(),
        collision: sim.collision,
        on_target: sim.on_target,
        agents: inst.agents(),
        share,
        known: Some(&inst.grid),
        seed: sim.seed,
    };
    let learned = Learned { net: model, hybrid };
    let mut pol = catalog::build(policy, &setup, &learned)?;
    let mut obs = FleetObs::default();
    let mut actions: Vec<Action> = Vec::with_capacity(inst.agents());
    let mut total = 0.0f64;
    let mut worst = 0.0f64;
    let mut mem = 0;
    while !env.is_done() {
        env.observe(&mut obs);
        let t = Instant::now();
        pol.act(&obs, &mut actions);
        let ms = t.elapsed().as_secs_f64() * 1e3;
        total += ms;
        worst = worst.max(ms);
        let out = env.step(&actions);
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
    Ok((
        env.metrics(),
        steps,
        total / steps.max(1) as f64,
        worst,
        stats,
    ))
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

fn jobs(spec: &BenchSpec) -> Vec<Job> {
    let mut jobs = Vec::new();
    for &policy in &spec.policies {
        match &spec.source {
            MapSource::Random { sizes, densities } => {
                for &size in sizes {
                    for &density in densities {
                        for &agents in &spec.agents {
                            for s in 0..spec.seeds {
                                jobs.push(Job {
                                    map: format!("random-{size}"),
                                    size,
                                    density,
                                    agents,
                                    seed: spec.first_seed + s,
                                    policy,
                                });
                            }
                        }
                    }
                }
            }
            MapSource::File { name, grid, scen } => {
                let seeds = if scen.is_some() { 1 } else { spec.seeds };
                for &agents in &spec.agents {
                    for s in 0..seeds {
                        jobs.push(Job {
                            map: name.clone(),
                            size: grid.dims().width.max(grid.dims().height),
                            density: grid.density(),
                            agents,
                            seed: spec.first_seed + s,
                            policy,
                        });
                    }
                }
            }
        }
    }
    jobs
}

fn instance(spec: &BenchSpec, job: &Job) -> Result<Instance, String> {
    match &spec.source {
        MapSource::Random { .. } => Instance::random(job.size, job.density, job.agents, job.seed),
        MapSource::File { grid, scen, .. } => {
            let (starts, goals) = match scen {
                Some(entries) => {
                    if entries.len() < job.agents {
                        return Err(format!(
                            "the scenario has {} agents, {} asked for",
                            entries.len(),
                            job.agents
                        ));
                    }
                    entries[..job.agents]
                        .iter()
                        .map(|e| (e.start, e.goal))
                        .unzip()
                }
                None => place_agents(grid, job.agents, job.seed)?,
            };
            Ok(Instance {
                grid: grid.clone(),
                starts,
                goals,
            })
        }
    }
}

/// Checks a spec before any work starts, so that bad input fails fast and clearly.
pub fn validate(spec: &BenchSpec) -> Result<(), String> {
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
    if spec.obs_radius == 0 || spec.obs_radius > 32 {
        return Err("--obs-radius must be in 1..=32".into());
    }
    if let MapSource::Random { sizes, densities } = &spec.source {
        if let Some(d) = densities.iter().find(|d| !(0.0..1.0).contains(*d)) {
            return Err(format!("--density must be in [0, 1), got {d}"));
        }
        if let Some(s) = sizes.iter().find(|s| **s < 2 || **s > 4096) {
            return Err(format!("--size must be in 2..=4096, got {s}"));
        }
    }
    Ok(())
}

/// Runs every episode of `spec` on `spec.threads` threads; `progress(done, total)` is
/// called after each episode.
pub fn run(
    spec: &BenchSpec,
    progress: &(dyn Fn(usize, usize) + Sync),
) -> Result<(Vec<EpisodeRecord>, Vec<SummaryRow>), String> {
    validate(spec)?;
    let jobs = jobs(spec);
    let next = AtomicUsize::new(0);
    let done = AtomicUsize::new(0);
    let results: Mutex<Vec<Option<Result<EpisodeRecord, String>>>> =
        Mutex::new(vec![None; jobs.len()]);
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

fn run_job(spec: &BenchSpec, job: &Job) -> Result<EpisodeRecord, String> {
    let inst = instance(spec, job)?;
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
    let events = random_events(&inst, spec.dynamic_per_step, max_steps, job.seed);
    let (metrics, steps, plan_ms, worst, stats) = run_episode(
        &inst,
        sim,
        job.policy,
        spec.share,
        events,
        spec.model.clone(),
        spec.hybrid,
    )?;
    Ok(EpisodeRecord {
        map: job.map.clone(),
        size: job.size,
        density: job.density,
        agents: job.agents,
        seed: job.seed,
        policy: job.policy.name().into(),
        label: match &spec.label {
            Some(l) => format!("{} ({l})", job.policy.name()),
            None => job.policy.name().into(),
        },
        knowledge: format!("{:?}", spec.share.mode).to_lowercase(),
        collision: format!("{:?}", spec.collision).to_lowercase(),
        max_steps,
        metrics,
        steps,
        plan_ms_per_step: plan_ms,
        plan_ms_max_step: worst,
        expansions: stats.expansions,
        traffic: stats.traffic,
        memory_bytes: stats.memory_bytes,
    })
}

/// Wilson score interval for a proportion at 95 %.
pub fn wilson95(successes: usize, n: usize) -> [f64; 2] {
    if n == 0 {
        return [0.0, 1.0];
    }
    let z = 1.959_963_984_540_054_f64;
    let (n, p) = (n as f64, successes as f64 / n as f64);
    let denom = 1.0 + z * z / n;
    let centre = (p + z * z / (2.0 * n)) / denom;
    let half = z * (p * (1.0 - p) / n + z * z / (4.0 * n * n)).sqrt() / denom;
    [(centre - half).max(0.0), (centre + half).min(1.0)]
}

/// Groups records by (map, density, agents, policy) and averages them.
pub fn summarise(records: &[EpisodeRecord]) -> Vec<SummaryRow> {
    let mut rows: Vec<SummaryRow> = Vec::new();
    let mut groups: Vec<(String, u64, usize, String, Vec<&EpisodeRecord>)> = Vec::new();
    for r in records {
        let key = (
            r.map.clone(),
            r.density.to_bits(),
            r.agents,
            r.policy.clone(),
        );
        match groups
            .iter_mut()
            .find(|g| (g.0.clone(), g.1, g.2, g.3.clone()) == key)
        {
            Some(g) => g.4.push(r),
            None => groups.push((key.0, key.1, key.2, key.3, vec![r])),
        }
    }
    for (_, _, _, _, g) in groups {
        let n = g.len() as f64;
        let mean = |f: &dyn Fn(&EpisodeRecord) -> f64| g.iter().map(|r| f(r)).sum::<f64>() / n;
        let first = g[0];
        let successes = g.iter().filter(|r| r.metrics.csr >= 1.0).count();
        let total_steps: f64 = g.iter().map(|r| r.steps as f64).sum();
        rows.push(SummaryRow {
            map: first.map.clone(),
            size: first.size,
            density: first.density,
            agents: first.agents,
            policy: first.policy.clone(),
            label: first.label.clone(),
            knowledge: first.knowledge.clone(),
            collision: first.collision.clone(),
            episodes: g.len(),
            sr: successes as f64 / n,
            sr_ci95: wilson95(successes, g.len()),
            isr: mean(&|r| r.metrics.isr),
            el: mean(&|r| r.metrics.el as f64),
            mean_arrival: mean(&|r| r.metrics.mean_arrival),
            makespan: mean(&|r| r.metrics.makespan as f64),
            lower_bound: mean(&|r| r.metrics.lower_bound as f64),
            conflicts: mean(&|r| r.metrics.conflicts as f64),
            blocked_moves: mean(&|r| r.metrics.blocked_moves as f64),
            obstacle_bumps: mean(&|r| r.metrics.obstacle_bumps as f64),
            traffic_cells: mean(&|r| r.traffic.cells_sent as f64),
            traffic_bytes: mean(&|r| r.traffic.bytes_sent as f64),
            full_sync_bytes: mean(&|r| r.traffic.full_sync_bytes as f64),
            expansions_per_step: g.iter().map(|r| r.expansions as f64).sum::<f64>()
                / total_steps.max(1.0),
            plan_ms_per_step: g
                .iter()
                .map(|r| r.plan_ms_per_step * r.steps as f64)
                .sum::<f64>()
                / total_steps.max(1.0),
            plan_ms_max_step: g.iter().map(|r| r.plan_ms_max_step).fold(0.0, f64::max),
            paper: if first.map.starts_with("random-") {
                paper_cell(first.size, first.density, first.agents)
            } else {
                None
            },
        });
    }
    rows
}

/// The paper's 40x40 table (SR, EL) for CHS, SCRIMP and DHC.
pub fn paper_cell(size: u32, density: f64, agents: usize) -> Option<PaperCell> {
    if size != 40 {
        return None;
    }
    let col = [8, 16, 32, 64, 128].iter().position(|&a| a == agents)?;
    let d = [0.0, 0.15, 0.30]
        .iter()
        .position(|&x| (x - density).abs() < 1e-9)?;
    // [density][algorithm: CHS, SCRIMP, DHC][agents] = (SR, EL)
    const T: [[[(f64, f64); 5]; 3]; 3] = [
        [
            [
                (1.0, 45.50),
                (1.0, 52.73),
                (1.0, 58.09),
                (1.0, 64.07),
                (1.0, 69.13),
            ],
            [
                (1.0, 45.44),
                (1.0, 50.71),
                (1.0, 55.83),
                (1.0, 60.79),
                (1.0, 67.82),
            ],
            [
                (1.0, 47.76),
                (1.0, 56.14),
                (1.0, 59.62),
                (1.0, 64.36),
                (1.0, 68.87),
            ],
        ],
        [
            [
                (1.0, 50.34),
                (1.0, 55.21),
                (1.0, 61.74),
                (1.0, 68.40),
                (0.98, 85.85),
            ],
            [
                (1.0, 47.74),
                (1.0, 52.70),
                (1.0, 58.33),
                (1.0, 64.00),
                (1.0, 74.11),
            ],
            [
                (0.99, 59.36),
                (1.0, 61.92),
                (0.99, 70.17),
                (1.0, 72.67),
                (0.99, 85.24),
            ],
        ],
        [
            [
                (1.0, 85.04),
                (0.99, 95.86),
                (0.97, 105.19),
                (0.99, 131.70),
                (0.94, 207.51),
            ],
            [
                (1.0, 55.57),
                (1.0, 62.08),
                (1.0, 71.95),
                (0.94, 112.83),
                (0.51, 235.94),
            ],
            [
                (0.99, 64.37),
                (0.99, 73.11),
                (1.0, 83.80),
                (0.96, 127.63),
                (0.76, 221.88),
            ],
        ],
    ];
    let t = &T[d];
    Some(PaperCell {
        chs_sr: t[0][col].0,
        chs_el: t[0][col].1,
        scrimp_sr: t[1][col].0,
        scrimp_el: t[1][col].1,
        dhc_sr: t[2][col].0,
        dhc_el: t[2][col].1,
    })
}

/// The printed table.
pub fn format_table(rows: &[SummaryRow], compare_paper: bool) -> String {
    let mut s = format!(
        "{:<16} {:>5} {:>6} {:<12} {:>4} {:>5} {:>13} {:>6} {:>7} {:>7} {:>6} {:>9} {:>10} {:>9}",
        "map",
        "dens",
        "agents",
        "policy",
        "eps",
        "SR",
        "SR 95% CI",
        "ISR",
        "el",
        "mean_ar",
        "LB",
        "conflicts",
        "traffic",
        "ms/step"
    );
    if compare_paper {
        s.push_str(&format!(
            " {:>13} {:>13} {:>13}",
            "paper CHS", "SCRIMP", "DHC"
        ));
    }
    s.push('\n');
    for r in rows {
        s.push_str(&format!(
            "{:<16} {:>5.2} {:>6} {:<12} {:>4} {:>5.2} {:>13} {:>6.3} {:>7.2} {:>7.2} {:>6.1} {:>9.1} {:>10.0} {:>9.3}",
            r.map,
            r.density,
            r.agents,
            r.policy,
            r.episodes,
            r.sr,
            format!("[{:.2}, {:.2}]", r.sr_ci95[0], r.sr_ci95[1]),
            r.isr,
            r.el,
            r.mean_arrival,
            r.lower_bound,
            r.conflicts,
            r.traffic_cells,
            r.plan_ms_per_step
        ));
        if compare_paper {
            match r.paper {
                Some(p) => s.push_str(&format!(
                    " {:>13} {:>13} {:>13}",
                    format!("{:.2}/{:.1}", p.chs_sr, p.chs_el),
                    format!("{:.2}/{:.1}", p.scrimp_sr, p.scrimp_el),
                    format!("{:.2}/{:.1}", p.dhc_sr, p.dhc_el)
                )),
                None => s.push_str(&format!(" {:>13} {:>13} {:>13}", "-", "-", "-")),
            }
        }
        s.push('\n');
    }
    s
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn wilson_interval() {
        let [lo, hi] = wilson95(100, 100);
        assert!(lo > 0.96 && hi == 1.0);
        let [lo, hi] = wilson95(50, 100);
        assert!((lo - 0.404).abs() < 0.01 && (hi - 0.596).abs() < 0.01);
    }

    #[test]
    fn paper_numbers_are_looked_up() {
        let p = paper_cell(40, 0.3, 128).unwrap();
        assert_eq!((p.chs_sr, p.chs_el), (0.94, 207.51));
        assert_eq!(p.scrimp_sr, 0.51);
        assert!(paper_cell(20, 0.3, 128).is_none());
        assert!(paper_cell(40, 0.2, 128).is_none());
    }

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
            model: None,
            hybrid: Default::default(),
            label: None,
        };
        let (eps, rows) = run(&spec, &|_, _| {}).unwrap();
        assert_eq!(eps.len(), 12);
        assert_eq!(rows.len(), 4);
        assert!(rows.iter().all(|r| r.episodes == 3 && r.lower_bound > 0.0));
        let t = format_table(&rows, true);
        assert!(t.contains("pibt") && t.contains("dstar"));
    }
}

/// Result of [`replan_experiment`]: mean expansions per replanning call.
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct ReplanResult {
    pub on_path: bool,
    pub size: u32,
    pub density: f64,
    pub changes: usize,
    pub trials: usize,
    pub path_length: u32,
    pub dstar_initial_expansions: u64,
    pub dstar_mean_expansions: f64,
    pub astar_mean_expansions: f64,
    /// `astar_mean_expansions / dstar_mean_expansions`.
    pub ratio: f64,
}

/// D* Lite repair against A* from scratch, the situation D* Lite is for: an agent walks
/// towards a far goal; at each trial `changes` cells near its current path are toggled
/// (blocked or freed: what its sensors reveal ahead), keeping the goal reachable; then it
/// moves on a few steps. Counts the expansions of D* Lite's repair and of a fresh A* on
/// the same map, and checks that both find the same cost.
///
/// With `on_path`, every changed cell is a cell of the current path that becomes blocked
/// (the hardest case for the repair: the plan is always invalidated).
pub fn replan_experiment(
    size: u32,
    density: f64,
    changes: usize,
    trials: usize,
    seed: u64,
    on_path: bool,
) -> Result<ReplanResult, String> {
    use crate::grid::{Passability, UNREACHABLE};
    use crate::planners::{AStar, DStarLite};
    use rand::{Rng, SeedableRng};
    let mut grid = crate::maps::random_grid(size, size, density, seed)?;
    let d = grid.dims();
    // Start: the cell of the largest component nearest the top-left corner; goal: the
    // farthest cell reachable from it.
    let labels = grid.components();
    let mut counts = std::collections::HashMap::new();
    for l in labels.iter().filter(|l| **l != UNREACHABLE) {
        *counts.entry(*l).or_insert(0usize) += 1;
    }
    let big = counts
        .into_iter()
        .max_by_key(|&(l, n)| (n, std::cmp::Reverse(l)))
        .ok_or("the map has no free cell")?
        .0;
    let start = (0..d.len() as u32)
        .filter(|&i| labels[i as usize] == big)
        .min_by_key(|&i| d.cell(i).row + d.cell(i).col)
        .ok_or("the map has no free cell")?;
    let dist = grid.bfs_distances(start);
    let goal = (0..d.len() as u32)
        .filter(|&i| dist[i as usize] != UNREACHABLE)
        .max_by_key(|&i| dist[i as usize])
        .ok_or("no goal")?;
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
    let mut dstar = DStarLite::new(d, start, goal);
    let mut astar = AStar::default();
    let path_length = dstar.compute(&grid).ok_or("no path")?;
    let initial = dstar.expansions();
    let (mut ds, mut as_, mut done) = (0u64, 0u64, 0usize);
    let mut pos = start;
    let mut attempts = 0;
    while done < trials && attempts < trials * 20 {
        attempts += 1;
        let path = dstar.path(&grid, usize::MAX);
        if path.len() < 3 {
            break;
        }
        let mut changed = Vec::new();
        while changed.len() < changes {
            let p = d.cell(path[rng.random_range(1..path.len())]);
            let spread = if on_path { 0 } else { 2 };
            let r = (p.row as i64 + rng.random_range(-spread..=spread))
                .clamp(0, d.height as i64 - 1) as u32;
            let c = (p.col as i64 + rng.random_range(-spread..=spread)).clamp(0, d.width as i64 - 1)
                as u32;
            let cell = d.idx(crate::grid::Cell::new(r, c));
            if cell != pos && cell != goal && !changed.contains(&cell) {
                changed.push(cell);
            }
        }
        for &c in &changed {
            let b = grid.is_blocked(c);
            grid.set_blocked(c, !b);
        }
        let before = astar.expansions;
        let want = astar.cost_only(&grid, pos, goal);
        let astar_cost = astar.expansions - before;
        if want.is_none() {
            // Keep the goal reachable: undo and try other cells (D* Lite never saw these).
            for &c in &changed {
                let b = grid.is_blocked(c);
                grid.set_blocked(c, !b);
            }
            continue;
        }
        let before = dstar.expansions();
        dstar.notify_changed(&grid, &changed);
        let cost = dstar.compute(&grid);
        ds += dstar.expansions() - before;
        as_ += astar_cost;
        if cost != want {
            return Err(format!("D* Lite cost {cost:?} differs from A* {want:?}"));
        }
        done += 1;
        // Walk a few steps along the repaired plan.
        for _ in 0..3 {
            if let Some(n) = dstar.next_step(&grid) {
                pos = n;
                dstar.move_to(n);
            }
        }
    }
    let dm = ds as f64 / done.max(1) as f64;
    let am = as_ as f64 / done.max(1) as f64;
    Ok(ReplanResult {
        on_path,
        size,
        density,
        changes,
        trials: done,
        path_length,
        dstar_initial_expansions: initial,
        dstar_mean_expansions: dm,
        astar_mean_expansions: am,
        ratio: am / dm.max(1e-9),
    })
}

/// Latency of one batched policy inference (random 0/1 observations with one goal cell and
/// a carried hidden state), in milliseconds.
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct InferenceLatency {
    pub batch: usize,
    pub iterations: usize,
    pub p50_ms: f64,
    pub p99_ms: f64,
    pub mean_ms: f64,
    /// p50 divided by the batch: the cost of one agent's decision.
    pub p50_us_per_agent: f64,
}

/// Times `iterations` inferences at `batch` after 10 warm-up calls.
pub fn inference_latency(
    model: &dyn crate::learned::PolicyNet,
    batch: usize,
    iterations: usize,
) -> Result<InferenceLatency, String> {
    use rand::{Rng, SeedableRng};
    let (w, h) = (model.window(), model.hidden());
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(batch as u64);
    let mut obs = vec![0f32; batch * 3 * w * w];
    for b in 0..batch {
        for k in 0..2 * w * w {
            obs[b * 3 * w * w + k] = f32::from(rng.random_bool(0.15));
        }
        obs[b * 3 * w * w + 2 * w * w + rng.random_range(0..w * w)] = 1.0;
    }
    let scalars: Vec<f32> = (0..batch * 4)
        .map(|_| rng.random_range(-1.0..1.0))
        .collect();
    let mut hidden = vec![0f32; batch * h];
    let mut out = crate::learned::Inference::default();
    let mut times = Vec::with_capacity(iterations);
    for k in 0..iterations + 10 {
        let t = Instant::now();
        model
            .infer(batch, &obs, &scalars, &hidden, &mut out)
            .map_err(|e| e.to_string())?;
        let ms = t.elapsed().as_secs_f64() * 1e3;
        hidden.copy_from_slice(&out.hidden);
        if k >= 10 {
            times.push(ms);
        }
    }
    times.sort_by(f64::total_cmp);
    let q = |p: f64| times[((times.len() as f64 - 1.0) * p).round() as usize];
    Ok(InferenceLatency {
        batch,
        iterations,
        p50_ms: q(0.5),
        p99_ms: q(0.99),
        mean_ms: times.iter().sum::<f64>() / times.len() as f64,
        p50_us_per_agent: q(0.5) * 1e3 / batch as f64,
    })
}

//! `chs bench`: the flags of the paper's experimental grid (the hybrid's switches among
//! them), turned into a [`BenchSpec`] that the engine's `chs::bench` runs; this file prints
//! the table and writes the JSON and the charts.

use super::files::{read, write_json};
use super::model::{load_model, threads};
use chs::bench::{self, BenchSpec, MapSource};
use chs::catalog::PolicyKind;
use chs::hybrid::{CrowdPolicy, HiddenUpkeep, HybridConfig};
use chs::knowledge::{KnowledgeMode, ShareConfig};
use chs::learned::brain::Sampling;
use chs::learned::encode::ObstacleSource;
use chs::motion::Motion;
use chs::sim::{CollisionSystem, OnTarget};
use clap::Args;
use std::io::IsTerminal;
use std::path::PathBuf;

#[derive(Args)]
pub struct BenchArgs {
    /// Map sides of random maps (comma-separated).
    #[arg(long, value_delimiter = ',', default_value = "40")]
    size: Vec<u32>,
    /// Obstacle densities of random maps, each in [0, 1).
    #[arg(
        long,
        value_delimiter = ',',
        default_value = "0.3",
        allow_negative_numbers = true
    )]
    density: Vec<f64>,
    /// Agent counts (instances are nested: the first k agents of the largest).
    #[arg(long, value_delimiter = ',', default_value = "8,16,32,64,128")]
    agents: Vec<usize>,
    /// Instances per cell (seeds first-seed .. first-seed + N).
    #[arg(long, default_value_t = 100)]
    seeds: u64,
    #[arg(long, default_value_t = 0)]
    first_seed: u64,
    /// Step limit (default by size: 20 -> 256, 40 -> 320, 80 -> 480).
    #[arg(long)]
    max_steps: Option<u32>,
    /// Policies (comma-separated).
    #[arg(long, value_delimiter = ',', default_value = "dstar")]
    policy: Vec<PolicyKind>,
    /// Where planning knowledge comes from.
    #[arg(long, value_enum, default_value_t = KnowledgeMode::Shared)]
    knowledge: KnowledgeMode,
    /// Share deltas every N steps.
    #[arg(long, default_value_t = 1)]
    share_period: u32,
    /// Agents hear only teammates within this Chebyshev distance (default: everyone).
    #[arg(long)]
    comm_range: Option<u32>,
    #[arg(long, value_enum, default_value_t = CollisionSystem::Priority)]
    collision: CollisionSystem,
    #[arg(long, default_value_t = 4)]
    obs_radius: u32,
    #[arg(long, value_enum, default_value_t = OnTarget::Finish)]
    on_target: OnTarget,
    /// Dynamic obstacles: cells toggled per step at random (not starts or goals).
    #[arg(long, default_value_t = 0)]
    dynamic: u32,
    /// Each step, every robot fails to move with probability P (a late start, a blocked
    /// sensor); try it with `--collision simultaneous`.
    #[arg(long, default_value_t = 0.0, value_name = "P")]
    delay: f64,
    /// How robots move: `grid` (POGEMA's four moves) or `rotate` (LoRR's: a heading,
    /// forward and quarter turns, each a step; first headings drawn from the seed).
    #[arg(long, value_enum, default_value_t = Motion::Grid)]
    motion: Motion,
    /// K robots stand still for 20 steps each, from a random step.
    #[arg(long, default_value_t = 0, value_name = "K")]
    freeze: usize,
    /// A MovingAI .map file (or ASCII map) instead of random maps.
    #[arg(long)]
    map: Option<PathBuf>,
    /// A MovingAI .scen file for --map: agents in file order.
    #[arg(long, requires = "map")]
    scen: Option<PathBuf>,
    /// A generated LoRR-style warehouse of HEIGHTxWIDTH (e.g. 140x500) instead of random
    /// maps: racks in rows, aisles, stations on the short sides, one floor per seed; under
    /// `--on-target restart` robots fetch at racks and deliver at stations in turn.
    #[arg(long, value_name = "HxW", conflicts_with = "map")]
    lorr: Option<String>,
    /// Stations on each short side of a `--lorr` warehouse (default: height / 6).
    #[arg(long, requires = "lorr")]
    lorr_stations: Option<u32>,
    /// Fraction of the racks of a `--lorr` warehouse left out at random, in [0, 1).
    #[arg(long, requires = "lorr", default_value_t = 0.0)]
    lorr_missing: f64,
    /// League of Robot Runners 2023 instance JSONs (comma-separated), played by the
    /// competition's rules: its map, agents and tasks files, the `roundrobin` task rule,
    /// its validity check, errands against the archive's best-known count. Steps from the
    /// archive's simulation_time.json unless --max-steps; see docs/lorr.md.
    #[arg(long, value_delimiter = ',', conflicts_with_all = ["map", "lorr", "scen"])]
    lorr_instance: Vec<PathBuf>,
    /// LoRR: the planning limit per step in milliseconds (the competition's is 1000); a
    /// plan that takes longer costs a timestep without moves per tick it missed. The step
    /// budget (--step-budget-ms) defaults to it.
    #[arg(long, default_value_t = 1000.0, value_name = "MS")]
    lorr_tick_ms: f64,
    /// LoRR: write each run in the competition's output JSON (PlanViz replays it): a file
    /// for one instance, a folder for several.
    #[arg(long, value_name = "PATH")]
    lorr_output: Option<PathBuf>,
    /// Worker threads (default: all cores).
    #[arg(long)]
    threads: Option<usize>,
    /// Write every episode and every summary row as JSON.
    #[arg(long)]
    json: Option<PathBuf>,
    /// Put the paper's CHS, SCRIMP and DHC numbers beside each 40x40 cell.
    #[arg(long)]
    compare_paper: bool,
    /// Write SVG charts of SR and EL against agent count into this folder.
    #[arg(long)]
    plot: Option<PathBuf>,
    /// The learned policy (ONNX) for `epom` and `chs`.
    #[arg(long, default_value = chs::learned::onnx::SHIPPED_MODEL)]
    model: PathBuf,
    /// ONNX Runtime intra-op threads.
    #[arg(long, default_value_t = 1)]
    ort_threads: usize,
    #[command(flatten)]
    hybrid: HybridArgs,
    /// A name for this run's variant, kept in every JSON row (for ablations).
    #[arg(long)]
    label: Option<String>,
}

/// The hybrid controller's switches (the ablations of `--policy chs`).
#[derive(Args)]
pub struct HybridArgs {
    /// Chebyshev range in which other agents count as a crowd.
    #[arg(long, default_value_t = 4)]
    crowd_range: u32,
    /// Switch to the policy when more than this many other agents are in range.
    #[arg(long, default_value_t = 4)]
    crowd_threshold: usize,
    /// Turn off loop detection (x_t == x_{t-lag} -> policy).
    #[arg(long)]
    no_loop_detection: bool,
    #[arg(long, default_value_t = 2)]
    loop_lag: usize,
    /// Whose GRU state advances each step.
    #[arg(long, value_enum, default_value_t = HiddenUpkeep::OnDemand)]
    upkeep: HiddenUpkeep,
    /// Turn off conflict resolution: neither the shield nor priority inheritance (as a
    /// session's `shield: false`); the joint action is what the agents propose.
    #[arg(long)]
    no_shield: bool,
    /// Resolve conflicts with waits only (the plain shield) instead of priority
    /// inheritance among neighbours.
    #[arg(long)]
    no_inherit: bool,
    /// What drives an agent in policy mode: the learned policy or D* Lite (no network).
    #[arg(long, value_enum, default_value_t = CrowdPolicy::Planner)]
    crowd_policy: CrowdPolicy,
    #[arg(long, value_enum, default_value_t = Sampling::Sample)]
    sampling: Sampling,
    /// What the policy's obstacle channel reads.
    #[arg(long, value_enum, default_value_t = ObstacleSource::Memory)]
    policy_obstacles: ObstacleSource,
    /// D* Lite's guidance of the learned policy: a move one step nearer the goal on the
    /// agent's plan gets its probability multiplied by this weight (1: unguided, the
    /// paper's EPOM).
    #[arg(long, default_value_t = chs::hybrid::DEFAULT_GUIDANCE)]
    guidance: f32,
    /// Inheritance: do not retry first the moves the executor refused.
    #[arg(long)]
    no_retry: bool,
    /// Inheritance: keep the priority order through long stretches without an arrival.
    #[arg(long)]
    no_reshuffle: bool,
    /// Inheritance: order by time since the goal only, not by nearness to it.
    #[arg(long)]
    no_nearer_first: bool,
    /// Inheritance: no swap technique (an agent does not back off to let another through a
    /// corridor).
    #[arg(long)]
    no_swap: bool,
    /// Without the never-stuck fallback (LaCAM for a stalled group).
    #[arg(long)]
    no_rescue: bool,
    /// How inheritance ranks each agent's options: by progress towards its goal with random
    /// ties (the network's probabilities in policy mode), or the agent's own choice first.
    #[arg(long, value_enum, default_value_t = chs::hybrid::Ranking::Progress)]
    ranking: chs::hybrid::Ranking,
    /// Contraflow weight of the progress ranking: a move costs 1 + this weight times the
    /// recent moves the opposite way, so oncoming streams take different lanes (0: rank by
    /// D* Lite's costs).
    #[arg(long, default_value_t = chs::hybrid::DEFAULT_FLOW)]
    flow: f32,
    /// How much of the traffic record survives each step, in [0, 1).
    #[arg(long, default_value_t = chs::hybrid::DEFAULT_FLOW_DECAY)]
    flow_decay: f32,
    /// Rebuild each agent's contraflow distances at least every this many steps.
    #[arg(long, default_value_t = chs::hybrid::DEFAULT_FLOW_REFRESH)]
    flow_refresh: u32,
    /// An agent in policy mode goes through the network only when its best option is
    /// tied, where the network's draw decides; `false`: every agent in policy mode, every
    /// step (the default before 2026-12-21).
    #[arg(long, default_value_t = true, action = clap::ArgAction::Set, value_name = "BOOL")]
    network_ties_only: bool,
    /// Under the progress ranking and `--on-target restart`, order each agent's options by
    /// their contraflow distance to its goal, nearer first; `false`: by progress class
    /// alone, ties drawn (the default before 2026-12-22).
    #[arg(long, default_value_t = true, action = clap::ArgAction::Set, value_name = "BOOL")]
    graded: bool,
    /// A deadline for each step, milliseconds: work that does not fit falls back to
    /// cheaper decisions (the last plan, the Manhattan distance before a first search, the
    /// planner instead of the network), each counted in the results.
    #[arg(long, value_name = "MS")]
    step_budget_ms: Option<f64>,
}

impl HybridArgs {
    pub fn config(&self) -> HybridConfig {
        HybridConfig {
            crowd_range: self.crowd_range,
            crowd_threshold: self.crowd_threshold,
            loop_detection: !self.no_loop_detection,
            loop_lag: self.loop_lag,
            upkeep: self.upkeep,
            shield: !self.no_shield,
            inherit: !self.no_inherit && !self.no_shield,
            crowd_policy: self.crowd_policy,
            sampling: self.sampling,
            obstacles: self.policy_obstacles,
            guidance: self.guidance,
            retry: !self.no_retry,
            reshuffle: !self.no_reshuffle,
            nearer_first: !self.no_nearer_first,
            swap: !self.no_swap,
            rescue: !self.no_rescue,
            ranking: self.ranking,
            flow: self.flow,
            flow_decay: self.flow_decay,
            flow_refresh: self.flow_refresh,
            network_ties_only: self.network_ties_only,
            graded: self.graded,
            step_budget_ms: self.step_budget_ms,
        }
    }
}

pub fn run(a: BenchArgs) -> Result<(), String> {
    if !a.lorr_instance.is_empty() {
        return super::lorr::run(lorr_args(&a)?);
    }
    let source = map_source(&a)?;
    let threads = threads(a.threads);
    let spec = spec(&a, source, threads)?;
    let started = std::time::Instant::now();
    let (episodes, rows) = run_with_progress(&spec)?;
    if a.on_target == OnTarget::Restart {
        // Lifelong: nobody is ever done, so throughput and step times instead of SR / EL.
        print!("{}", bench::format_lifelong_table(&rows));
    } else {
        print!("{}", bench::format_table(&rows, a.compare_paper));
    }
    print!("{}", bench::format_fallbacks(&rows));
    eprintln!(
        "{} episodes in {:.1} s on {threads} threads",
        episodes.len(),
        started.elapsed().as_secs_f64()
    );
    if let Some(path) = &a.json {
        let doc = serde_json::json!({
            "command": std::env::args().collect::<Vec<_>>().join(" "),
            "episodes": episodes,
            "summary": rows,
        });
        write_json(path, &doc)?;
    }
    if let Some(dir) = &a.plot {
        std::fs::create_dir_all(dir)
            .map_err(|e| format!("cannot create {}: {e}", dir.display()))?;
        for (name, svg) in chs::plot::bench_charts(&rows) {
            let p = dir.join(name);
            std::fs::write(&p, svg).map_err(|e| format!("cannot write {}: {e}", p.display()))?;
        }
    }
    Ok(())
}

/// A LoRR run's settings: one policy, the first seed, the step budget defaulting to the
/// tick.
fn lorr_args(a: &BenchArgs) -> Result<super::lorr::LorrArgs, String> {
    let [policy] = a.policy[..] else {
        return Err("--lorr-instance plays one policy at a time (--policy chs, for one)".into());
    };
    let net = if policy.needs_model() {
        let m = load_model(&a.model, a.ort_threads, 1).map_err(|e| e.to_string())?;
        Some(std::sync::Arc::new(m) as std::sync::Arc<dyn chs::learned::PolicyNet>)
    } else {
        None
    };
    let mut hybrid = a.hybrid.config();
    hybrid.step_budget_ms = hybrid.step_budget_ms.or(Some(a.lorr_tick_ms));
    Ok(super::lorr::LorrArgs {
        instances: a.lorr_instance.clone(),
        steps: a.max_steps,
        tick_ms: a.lorr_tick_ms,
        output: a.lorr_output.clone(),
        json: a.json.clone(),
        bench: bench::LorrBench {
            instance: PathBuf::new(),
            steps: a.max_steps,
            policy,
            learned: chs::catalog::Learned { net, hybrid },
            share: ShareConfig {
                mode: a.knowledge,
                period: a.share_period.max(1),
                range: a.comm_range,
            },
            obs_radius: a.obs_radius,
            seed: a.first_seed,
            tick_ms: a.lorr_tick_ms,
            motion: a.motion,
            record: false,
        },
    })
}

/// Where the instances come from: a map file (MovingAI with an optional scenario, or
/// POGEMA's with its pools), a generated LoRR-style floor, or random maps.
fn map_source(a: &BenchArgs) -> Result<MapSource, String> {
    Ok(match (&a.map, &a.lorr) {
        (Some(path), _) => {
            let text = read(path, "map")?;
            let at = |e: chs::maps::MapError| format!("{}: {e}", path.display());
            let name = path
                .file_stem()
                .map_or("map".into(), |s| s.to_string_lossy().into_owned());
            if chs::maps::looks_like_pogema(&text) && a.scen.is_none() {
                // wfi_warehouse.pogema.txt names the map wfi_warehouse.
                let name = name.strip_suffix(".pogema").unwrap_or(&name).to_string();
                let map = chs::maps::parse_pogema(&text).map_err(at)?;
                MapSource::Pools { name, map }
            } else {
                let grid = chs::maps::parse_any(&text).map_err(at)?;
                let scen = match &a.scen {
                    Some(p) => Some(
                        chs::maps::parse_scen(&read(p, "scenario")?, Some(&grid))
                            .map_err(|e| format!("{}: {e}", p.display()))?,
                    ),
                    None => None,
                };
                MapSource::File { name, grid, scen }
            }
        }
        (None, Some(hw)) => {
            let (h, w) = hw
                .split_once(['x', 'X'])
                .and_then(|(h, w)| Some((h.trim().parse().ok()?, w.trim().parse().ok()?)))
                .ok_or_else(|| format!("--lorr wants HEIGHTxWIDTH, e.g. 140x500, got {hw:?}"))?;
            let mut spec = chs::maps::LorrSpec::sized(h, w, 0);
            if let Some(n) = a.lorr_stations {
                spec.stations = n;
            }
            spec.missing = a.lorr_missing;
            MapSource::Lorr(spec)
        }
        (None, None) => MapSource::Random {
            sizes: a.size.clone(),
            densities: a.density.clone(),
        },
    })
}

/// The benchmark's specification from the arguments (the model loaded when a policy needs
/// it), validated.
fn spec(a: &BenchArgs, source: MapSource, threads: usize) -> Result<BenchSpec, String> {
    let model = if a.policy.iter().any(|p| p.needs_model()) {
        let m = load_model(&a.model, a.ort_threads, threads).map_err(|e| e.to_string())?;
        Some(std::sync::Arc::new(m) as std::sync::Arc<dyn chs::learned::PolicyNet>)
    } else {
        None
    };
    let spec = BenchSpec {
        source,
        agents: a.agents.clone(),
        seeds: a.seeds,
        first_seed: a.first_seed,
        max_steps: a.max_steps,
        policies: a.policy.clone(),
        share: ShareConfig {
            mode: a.knowledge,
            period: a.share_period,
            range: a.comm_range,
        },
        collision: a.collision,
        obs_radius: a.obs_radius,
        on_target: a.on_target,
        threads,
        dynamic_per_step: a.dynamic,
        delay: a.delay,
        freeze: a.freeze,
        model,
        hybrid: a.hybrid.config(),
        label: a.label.clone(),
        motion: a.motion,
    };
    if a.share_period == 0 {
        return Err("--share-period must be at least 1".into());
    }
    bench::validate(&spec).map_err(|e| e.to_string())?;
    Ok(spec)
}

/// Runs the episodes, with a progress bar on a terminal.
fn run_with_progress(
    spec: &BenchSpec,
) -> Result<(Vec<bench::EpisodeRecord>, Vec<bench::SummaryRow>), String> {
    let bar = std::io::stderr().is_terminal().then(|| {
        let b = indicatif::ProgressBar::new(0);
        b.set_style(
            indicatif::ProgressStyle::with_template(
                "{bar:40} {pos}/{len} episodes, {elapsed} elapsed, eta {eta}",
            )
            .expect("valid template"),
        );
        b
    });
    let out = bench::run(spec, &|done, total| {
        if let Some(b) = &bar {
            b.set_length(total as u64);
            b.set_position(done as u64);
        }
    })
    .map_err(|e| e.to_string())?;
    if let Some(b) = bar {
        b.finish_and_clear();
    }
    Ok(out)
}

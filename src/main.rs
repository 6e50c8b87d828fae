//! The `chs` command line: `chs bench` (the paper's experimental grid) and
//! `chs bench-replan` (D* Lite repair against A* from scratch).

use chs::bench::{self, BenchSpec, MapSource};
use chs::catalog::PolicyKind;
use chs::hybrid::{CrowdPolicy, HiddenUpkeep, HybridConfig};
use chs::knowledge::{KnowledgeMode, ShareConfig};
use chs::learned::brain::Sampling;
use chs::learned::encode::ObstacleSource;
use chs::sim::{CollisionSystem, OnTarget};
use chs_api::limits::Limits;
use clap::{Args, Parser, Subcommand};
use std::io::IsTerminal;
use std::path::PathBuf;
use std::process::ExitCode;

#[derive(Parser)]
#[command(
    name = "chs",
    version,
    about = "Cooperative hybrid multi-agent pathfinding on shared exploration maps"
)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// Run the paper's experimental grid (instances x policies) and summarise it.
    Bench(BenchArgs),
    /// Count D* Lite repair expansions against A* from scratch after k changed cells.
    BenchReplan(ReplanArgs),
    /// Write expert demonstrations (LaCAM) for training the learned policy.
    Dataset(DatasetArgs),
    /// Time batched policy inference (p50 / p99) through ONNX Runtime.
    BenchInference(InferenceArgs),
    /// Run the planning service (REST, WebSocket, viewer) until SIGINT / SIGTERM.
    Serve(ServeArgs),
    /// Print the OpenAPI document (what `openapi/openapi.json` holds).
    Openapi,
    /// Exit 0 when the local server answers `/healthz` with 200 (the container healthcheck).
    Healthcheck(HealthArgs),
}

#[derive(Args)]
struct HealthArgs {
    #[arg(long, env = "CHS_PORT", default_value_t = 8080)]
    port: u16,
    /// Seconds to wait for the answer.
    #[arg(long, default_value_t = 2)]
    timeout: u64,
}

/// `chs serve`. Every flag can also be set by the environment variable named beside it.
#[derive(Args)]
struct ServeArgs {
    /// Address to listen on.
    #[arg(long, env = "CHS_BIND", default_value = "127.0.0.1")]
    bind: String,
    /// Port (0: any free port; the one chosen is printed).
    #[arg(long, env = "CHS_PORT", default_value_t = 8080)]
    port: u16,
    /// The learned policy. The server refuses to start without a loadable model.
    #[arg(long, env = "CHS_MODEL", default_value = "models/epom.onnx")]
    model: PathBuf,
    /// ONNX Runtime intra-op threads per inference (sessions already run in parallel).
    #[arg(long, env = "CHS_ORT_THREADS", default_value_t = 1)]
    ort_threads: usize,
    /// Create a simulated demo session at start (lifelong, stepping by itself), unless one
    /// was recovered from the data directory.
    #[arg(long, env = "CHS_DEMO")]
    demo: bool,
    /// Where sessions are stored (an embedded redb database, `chs.redb`); every accepted
    /// change is committed there before it is acknowledged, and recovered at start.
    #[arg(long, env = "CHS_DATA_DIR", default_value = "data")]
    data_dir: PathBuf,
    /// Keep sessions in memory only (nothing survives a restart).
    #[arg(long, env = "CHS_EPHEMERAL")]
    ephemeral: bool,
    /// Start even when some stored sessions cannot be recovered (they are reported and
    /// left in the store untouched); without it such a store stops the start-up.
    #[arg(long, env = "CHS_SKIP_BROKEN")]
    skip_broken: bool,
    /// Accepted bearer tokens, comma separated (none: authentication off). Never logged.
    #[arg(
        long = "token",
        env = "CHS_TOKENS",
        value_delimiter = ',',
        hide_env_values = true
    )]
    tokens: Vec<String>,
    /// Log filter (`info`, `debug`, `chs=debug,tower_http=info`, ...).
    #[arg(long, env = "CHS_LOG", default_value = "info")]
    log_level: String,
    /// Log lines as JSON objects instead of text.
    #[arg(long, env = "CHS_LOG_JSON")]
    log_json: bool,
    #[arg(long, env = "CHS_MAX_BODY_BYTES", default_value_t = Limits::default().max_body_bytes)]
    max_body_bytes: u64,
    #[arg(long, env = "CHS_MAX_CELLS", default_value_t = Limits::default().max_cells)]
    max_cells: u64,
    #[arg(long, env = "CHS_MAX_AGENTS", default_value_t = Limits::default().max_agents)]
    max_agents: u64,
    #[arg(long, env = "CHS_MAX_AGENT_CELLS", default_value_t = Limits::default().max_agent_cells)]
    max_agent_cells: u64,
    #[arg(long, env = "CHS_MAX_SESSIONS", default_value_t = Limits::default().max_sessions)]
    max_sessions: u64,
    #[arg(long, env = "CHS_MAX_CONCURRENCY", default_value_t = Limits::default().max_concurrency)]
    max_concurrency: u64,
    #[arg(long, env = "CHS_REQUEST_TIMEOUT_MS", default_value_t = Limits::default().request_timeout_ms)]
    request_timeout_ms: u64,
    #[arg(long, env = "CHS_WS_BUFFER", default_value_t = Limits::default().ws_buffer)]
    ws_buffer: u64,
    #[arg(long, env = "CHS_HEADER_TIMEOUT_MS", default_value_t = Limits::default().header_timeout_ms)]
    header_timeout_ms: u64,
}

#[derive(Args)]
struct InferenceArgs {
    #[arg(long, default_value = "models/epom.onnx")]
    model: PathBuf,
    #[arg(long, value_delimiter = ',', default_value = "1,8,32,128,512")]
    batch: Vec<usize>,
    #[arg(long, default_value_t = 300)]
    iterations: usize,
    /// ONNX Runtime intra-op threads.
    #[arg(long, default_value_t = 1)]
    ort_threads: usize,
    #[arg(long)]
    json: Option<PathBuf>,
}

#[derive(Args)]
struct DatasetArgs {
    /// Output folder (shards shard-NNNN.npz and manifest.json).
    #[arg(long)]
    out: PathBuf,
    #[arg(long, default_value_t = 64)]
    episodes: usize,
    #[arg(long, default_value_t = 0)]
    first_seed: u64,
    /// Map side.
    #[arg(long, default_value_t = 64)]
    size: u32,
    /// Obstacle density range of random maps, drawn uniformly per episode.
    #[arg(long, default_value_t = 0.15)]
    density_min: f64,
    #[arg(long, default_value_t = 0.45)]
    density_max: f64,
    #[arg(long, default_value_t = 64)]
    agents: usize,
    #[arg(long, default_value_t = 512)]
    max_steps: u32,
    /// Sequence length: each agent's first T steps of an episode.
    #[arg(long, default_value_t = 128)]
    seq_len: usize,
    /// Window side W of the policy's input (odd).
    #[arg(long, default_value_t = 15)]
    window: usize,
    /// What the obstacle channel reads.
    #[arg(long, value_enum, default_value_t = ObstacleSource::Memory)]
    obstacles: ObstacleSource,
    #[arg(long, default_value_t = 4)]
    obs_radius: u32,
    #[arg(long, default_value_t = 15)]
    maze_percent: u32,
    #[arg(long, default_value_t = 15)]
    warehouse_percent: u32,
    /// Loss weight of crowded steps (more than 4 other agents in view).
    #[arg(long, default_value_t = 3.0)]
    crowd_weight: f32,
    #[arg(long, default_value_t = 16)]
    episodes_per_shard: usize,
    #[arg(long)]
    threads: Option<usize>,
    /// DAgger: the learned policy that drives (the expert labels its states).
    #[arg(long)]
    student: Option<PathBuf>,
    /// DAgger: probability per step that the expert drives instead of the student.
    #[arg(long, default_value_t = 0.3)]
    beta: f64,
}

#[derive(Args)]
struct BenchArgs {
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
    /// A MovingAI .map file (or ASCII map) instead of random maps.
    #[arg(long)]
    map: Option<PathBuf>,
    /// A MovingAI .scen file for --map: agents in file order.
    #[arg(long, requires = "map")]
    scen: Option<PathBuf>,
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
    #[arg(long, default_value = "models/epom.onnx")]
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
struct HybridArgs {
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
    /// Turn off the collision shield.
    #[arg(long)]
    no_shield: bool,
    /// Resolve conflicts with waits only (the plain shield) instead of priority
    /// inheritance among neighbours.
    #[arg(long)]
    no_inherit: bool,
    /// What drives an agent in policy mode: the learned policy or D* Lite (no network).
    #[arg(long, value_enum, default_value_t = CrowdPolicy::Learned)]
    crowd_policy: CrowdPolicy,
    #[arg(long, value_enum, default_value_t = Sampling::Sample)]
    sampling: Sampling,
    /// What the policy's obstacle channel reads.
    #[arg(long, value_enum, default_value_t = ObstacleSource::Memory)]
    policy_obstacles: ObstacleSource,
    /// Under `priority` collisions, never plan a move into a higher-index agent's cell.
    #[arg(long)]
    follow_lower_only: bool,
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
}

impl HybridArgs {
    fn config(&self) -> HybridConfig {
        HybridConfig {
            crowd_range: self.crowd_range,
            crowd_threshold: self.crowd_threshold,
            loop_detection: !self.no_loop_detection,
            loop_lag: self.loop_lag,
            upkeep: self.upkeep,
            shield: !self.no_shield,
            inherit: !self.no_inherit,
            crowd_policy: self.crowd_policy,
            sampling: self.sampling,
            obstacles: self.policy_obstacles,
            follow_lower_only: self.follow_lower_only,
            guidance: self.guidance,
            retry: !self.no_retry,
            reshuffle: !self.no_reshuffle,
            nearer_first: !self.no_nearer_first,
            swap: !self.no_swap,
            ranking: self.ranking,
            flow: self.flow,
            flow_decay: self.flow_decay,
            flow_refresh: self.flow_refresh,
        }
    }
}

#[derive(Args)]
struct ReplanArgs {
    #[arg(long, value_delimiter = ',', default_value = "40,128,512")]
    size: Vec<u32>,
    #[arg(long, default_value_t = 0.2, allow_negative_numbers = true)]
    density: f64,
    /// Cells of the current path blocked per trial.
    #[arg(long, value_delimiter = ',', default_value = "1,4,16")]
    changes: Vec<usize>,
    #[arg(long, default_value_t = 50)]
    trials: usize,
    #[arg(long, default_value_t = 1)]
    seed: u64,
    /// Changed cells are cells of the current path that become blocked (default: cells
    /// within 2 of the path, toggled).
    #[arg(long)]
    on_path: bool,
    #[arg(long)]
    json: Option<PathBuf>,
}

fn main() -> ExitCode {
    let cli = Cli::parse();
    let r = match cli.command {
        Command::Bench(a) => run_bench(a),
        Command::BenchReplan(a) => run_replan(a),
        Command::Dataset(a) => run_dataset(a),
        Command::BenchInference(a) => run_inference(a),
        Command::Serve(a) => run_serve(a),
        Command::Healthcheck(a) => healthcheck(a),
        Command::Openapi => {
            print!("{}", chs::http::openapi::document());
            Ok(())
        }
    };
    match r {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("error: {e}");
            ExitCode::FAILURE
        }
    }
}

fn read(path: &PathBuf, what: &str) -> Result<String, String> {
    std::fs::read_to_string(path).map_err(|e| format!("cannot read {what} {}: {e}", path.display()))
}

fn run_bench(a: BenchArgs) -> Result<(), String> {
    let source = match &a.map {
        Some(path) => {
            let grid = chs::maps::parse_any(&read(path, "map")?)
                .map_err(|e| format!("{}: {e}", path.display()))?;
            let scen = match &a.scen {
                Some(p) => Some(
                    chs::maps::parse_scen(&read(p, "scenario")?, Some(&grid))
                        .map_err(|e| format!("{}: {e}", p.display()))?,
                ),
                None => None,
            };
            let name = path
                .file_stem()
                .map_or("map".into(), |s| s.to_string_lossy().into_owned());
            MapSource::File { name, grid, scen }
        }
        None => MapSource::Random {
            sizes: a.size.clone(),
            densities: a.density.clone(),
        },
    };
    let model = if a.policy.iter().any(|p| p.needs_model()) {
        let opts = chs::learned::onnx::LoadOptions {
            intra_threads: a.ort_threads,
            ort_library: ort_library(),
        };
        let m =
            chs::learned::onnx::PolicyModel::load(&a.model, &opts).map_err(|e| e.to_string())?;
        Some(std::sync::Arc::new(m) as std::sync::Arc<dyn chs::learned::PolicyNet>)
    } else {
        None
    };
    let threads = a
        .threads
        .unwrap_or_else(|| std::thread::available_parallelism().map_or(1, |n| n.get()));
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
        model,
        hybrid: a.hybrid.config(),
        label: a.label.clone(),
    };
    if a.share_period == 0 {
        return Err("--share-period must be at least 1".into());
    }
    bench::validate(&spec)?;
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
    let started = std::time::Instant::now();
    let (episodes, rows) = bench::run(&spec, &|done, total| {
        if let Some(b) = &bar {
            b.set_length(total as u64);
            b.set_position(done as u64);
        }
    })?;
    if let Some(b) = bar {
        b.finish_and_clear();
    }
    print!("{}", bench::format_table(&rows, a.compare_paper));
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
        std::fs::write(
            path,
            serde_json::to_string_pretty(&doc).map_err(|e| e.to_string())?,
        )
        .map_err(|e| format!("cannot write {}: {e}", path.display()))?;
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

fn run_replan(a: ReplanArgs) -> Result<(), String> {
    if !(0.0..1.0).contains(&a.density) {
        return Err(format!("--density must be in [0, 1), got {}", a.density));
    }
    let mut results = Vec::new();
    println!(
        "{:>6} {:>5} {:>7} {:>6} {:>7} {:>12} {:>12} {:>12} {:>8}",
        "size", "dens", "changes", "trials", "path", "dstar_init", "dstar_rep", "astar", "ratio"
    );
    for &size in &a.size {
        for &k in &a.changes {
            let r = bench::replan_experiment(size, a.density, k, a.trials, a.seed, a.on_path)?;
            println!(
                "{:>6} {:>5.2} {:>7} {:>6} {:>7} {:>12} {:>12.1} {:>12.1} {:>8.1}",
                r.size,
                r.density,
                r.changes,
                r.trials,
                r.path_length,
                r.dstar_initial_expansions,
                r.dstar_mean_expansions,
                r.astar_mean_expansions,
                r.ratio
            );
            results.push(r);
        }
    }
    if let Some(p) = &a.json {
        std::fs::write(
            p,
            serde_json::to_string_pretty(&results).map_err(|e| e.to_string())?,
        )
        .map_err(|e| format!("cannot write {}: {e}", p.display()))?;
    }
    Ok(())
}

fn run_dataset(a: DatasetArgs) -> Result<(), String> {
    if !(0.0..=1.0).contains(&a.beta) {
        return Err(format!("--beta must be in [0, 1], got {}", a.beta));
    }
    let student = match &a.student {
        Some(p) => {
            let opts = chs::learned::onnx::LoadOptions {
                intra_threads: 1,
                ort_library: ort_library(),
            };
            let m = chs::learned::onnx::PolicyModel::load(p, &opts).map_err(|e| e.to_string())?;
            if m.window() != a.window {
                return Err(format!(
                    "the student reads a {0}x{0} window but --window is {1}",
                    m.window(),
                    a.window
                ));
            }
            Some(std::sync::Arc::new(m) as std::sync::Arc<dyn chs::learned::PolicyNet>)
        }
        None => None,
    };
    let spec = chs::dataset::DatasetSpec {
        out: a.out,
        episodes: a.episodes,
        first_seed: a.first_seed,
        size: a.size,
        density_min: a.density_min,
        density_max: a.density_max,
        agents: a.agents,
        max_steps: a.max_steps,
        seq_len: a.seq_len,
        encode: chs::learned::encode::EncodeConfig {
            window: a.window,
            obstacles: a.obstacles,
        },
        obs_radius: a.obs_radius,
        maze_percent: a.maze_percent,
        warehouse_percent: a.warehouse_percent,
        crowd_weight: a.crowd_weight,
        episodes_per_shard: a.episodes_per_shard,
        student,
        student_path: a.student.clone(),
        beta: a.beta,
        threads: a
            .threads
            .unwrap_or_else(|| std::thread::available_parallelism().map_or(1, |n| n.get())),
    };
    let started = std::time::Instant::now();
    let stats = chs::dataset::generate(&spec, &|_, _| {})?;
    eprintln!(
        "{} episodes ({} random, {} maze, {} warehouse), {} sequences, {} steps ({} crowded), expert arrived {}/{}, {} shards in {:.1} s",
        stats.episodes,
        stats.kinds[0],
        stats.kinds[1],
        stats.kinds[2],
        stats.sequences,
        stats.valid_steps,
        stats.crowded_steps,
        stats.expert_arrivals,
        stats.expert_agents,
        stats.shards,
        started.elapsed().as_secs_f64()
    );
    Ok(())
}

/// The ONNX Runtime library: `ORT_DYLIB_PATH` when set, else the copy that
/// `scripts/setup.sh` put in `.ort/lib/` of the current directory, if any.
fn ort_library() -> Option<PathBuf> {
    if std::env::var_os("ORT_DYLIB_PATH").is_some() {
        return None;
    }
    let local = PathBuf::from(".ort/lib/libonnxruntime.so.1.32.0");
    local.exists().then_some(local)
}

fn run_inference(a: InferenceArgs) -> Result<(), String> {
    if a.iterations == 0 || a.batch.contains(&0) {
        return Err("--iterations and every --batch must be positive".into());
    }
    let opts = chs::learned::onnx::LoadOptions {
        intra_threads: a.ort_threads,
        ort_library: ort_library(),
    };
    let model =
        chs::learned::onnx::PolicyModel::load(&a.model, &opts).map_err(|e| e.to_string())?;
    println!(
        "model {} (window {}, hidden {}), {} intra-op thread(s)",
        a.model.display(),
        model.window(),
        model.hidden(),
        a.ort_threads
    );
    println!(
        "{:>6} {:>10} {:>10} {:>10} {:>14}",
        "batch", "p50 ms", "p99 ms", "mean ms", "p50 us/agent"
    );
    let mut rows = Vec::new();
    for &b in &a.batch {
        let r = bench::inference_latency(&model, b, a.iterations)?;
        println!(
            "{:>6} {:>10.3} {:>10.3} {:>10.3} {:>14.2}",
            r.batch, r.p50_ms, r.p99_ms, r.mean_ms, r.p50_us_per_agent
        );
        rows.push(r);
    }
    if let Some(p) = &a.json {
        std::fs::write(
            p,
            serde_json::to_string_pretty(&rows).map_err(|e| e.to_string())?,
        )
        .map_err(|e| format!("cannot write {}: {e}", p.display()))?;
    }
    Ok(())
}

fn run_serve(a: ServeArgs) -> Result<(), String> {
    use tracing_subscriber::EnvFilter;
    let filter = EnvFilter::try_new(&a.log_level)
        .map_err(|e| format!("--log-level {:?}: {e}", a.log_level))?;
    let builder = tracing_subscriber::fmt()
        .with_env_filter(filter)
        .with_target(false);
    if a.log_json {
        builder.json().init();
    } else {
        builder.init();
    }
    let limits = Limits {
        max_body_bytes: a.max_body_bytes,
        max_cells: a.max_cells,
        max_agents: a.max_agents,
        max_agent_cells: a.max_agent_cells,
        max_sessions: a.max_sessions,
        max_concurrency: a.max_concurrency,
        request_timeout_ms: a.request_timeout_ms,
        ws_buffer: a.ws_buffer,
        header_timeout_ms: a.header_timeout_ms,
    };
    for (name, v) in [
        ("--max-body-bytes", limits.max_body_bytes),
        ("--max-cells", limits.max_cells),
        ("--max-agents", limits.max_agents),
        ("--max-sessions", limits.max_sessions),
        ("--max-concurrency", limits.max_concurrency),
        ("--request-timeout-ms", limits.request_timeout_ms),
        ("--ws-buffer", limits.ws_buffer),
        ("--max-agent-cells", limits.max_agent_cells),
        ("--header-timeout-ms", limits.header_timeout_ms),
    ] {
        if v == 0 {
            return Err(format!("{name} must be positive"));
        }
    }
    if a.tokens.iter().any(|t| t.trim().is_empty()) {
        return Err("--token / CHS_TOKENS: empty token".into());
    }
    let opts = chs::learned::onnx::LoadOptions {
        intra_threads: a.ort_threads,
        ort_library: ort_library(),
    };
    let model = chs::learned::onnx::PolicyModel::load(&a.model, &opts)
        .map_err(|e| format!("cannot serve without the policy: {e}"))?;
    let model_name = a.model.display().to_string();
    let rt = tokio::runtime::Builder::new_multi_thread()
        .enable_all()
        .build()
        .map_err(|e| format!("cannot start the async runtime: {e}"))?;
    let model = std::sync::Arc::new(model);
    let registry = if a.ephemeral {
        tracing::warn!("--ephemeral: sessions are kept in memory only");
        chs::session::registry::Registry::new(model, limits)
    } else {
        let store = chs::session::store::Store::open(&a.data_dir).map_err(|e| e.to_string())?;
        let r = chs::session::registry::Registry::with_store(model, limits, store);
        let t = std::time::Instant::now();
        // Recovery needs the runtime (simulated sessions restart their clocks).
        let report = rt.block_on(async { r.recover() })?;
        for (id, why) in &report.broken {
            tracing::error!(session = %id, reason = %why, "stored session cannot be recovered");
        }
        if !report.broken.is_empty() && !a.skip_broken {
            let list: Vec<String> = report
                .broken
                .iter()
                .map(|(id, why)| format!("  session {id}: {why}"))
                .collect();
            return Err(format!(
                "{} stored session(s) in {} cannot be recovered:\n{}\nfix or move the data \
                 directory, or start with --skip-broken to serve the others (the broken ones \
                 stay in the store)",
                report.broken.len(),
                a.data_dir.display(),
                list.join("\n")
            ));
        }
        tracing::info!(
            sessions = report.sessions,
            replayed = report.replayed,
            ms = t.elapsed().as_millis() as u64,
            dir = %a.data_dir.display(),
            "sessions recovered"
        );
        r
    };
    rt.block_on(async move {
        let state = chs::http::AppState::new(registry.clone(), a.tokens.clone(), model_name);
        let listener = tokio::net::TcpListener::bind((a.bind.as_str(), a.port))
            .await
            .map_err(|e| format!("cannot listen on {}:{}: {e}", a.bind, a.port))?;
        let addr = listener
            .local_addr()
            .map_err(|e| format!("no local address: {e}"))?;
        let host = if addr.ip().is_unspecified() {
            format!("127.0.0.1:{}", addr.port())
        } else {
            addr.to_string()
        };
        println!(
            "chs {} listening on http://{host}",
            env!("CARGO_PKG_VERSION")
        );
        if a.demo && registry.is_empty() {
            let owner = a.tokens.first().map(|t| chs::session::store::owner_key(t));
            let reg = registry.clone();
            let h =
                tokio::task::spawn_blocking(move || reg.create(chs::http::demo_session(), owner))
                    .await
                    .map_err(|e| format!("demo session: {e}"))?
                    .map_err(|e| format!("demo session: {e}"))?;
            let token = if a.tokens.is_empty() {
                String::new()
            } else {
                "?token=<your token>".into()
            };
            println!("demo session: http://{host}/sessions/{}{token}", h.id);
        } else if !registry.is_empty() {
            println!(
                "{} session(s) recovered; viewer: http://{host}/",
                registry.len()
            );
        }
        println!("API: http://{host}/openapi.json   health: http://{host}/healthz");
        use std::io::Write;
        let _ = std::io::stdout().flush();
        chs::http::serve(listener, state, chs::http::shutdown_signal())
            .await
            .map_err(|e| format!("server failed: {e}"))?;
        tracing::info!("stopped");
        Ok::<(), String>(())
    })
}

/// A dependency-free HTTP probe: the slim runtime image has no curl.
fn healthcheck(a: HealthArgs) -> Result<(), String> {
    use std::io::{Read, Write};
    let t = std::time::Duration::from_secs(a.timeout.max(1));
    let addr = std::net::SocketAddr::from(([127, 0, 0, 1], a.port));
    let mut s = std::net::TcpStream::connect_timeout(&addr, t)
        .map_err(|e| format!("cannot connect to {addr}: {e}"))?;
    s.set_read_timeout(Some(t)).map_err(|e| e.to_string())?;
    s.write_all(b"GET /healthz HTTP/1.1\r\nHost: localhost\r\nConnection: close\r\n\r\n")
        .map_err(|e| format!("cannot send: {e}"))?;
    let mut head = [0u8; 12];
    s.read_exact(&mut head)
        .map_err(|e| format!("no answer: {e}"))?;
    if &head[9..12] == b"200" {
        Ok(())
    } else {
        Err(format!("unhealthy: {}", String::from_utf8_lossy(&head)))
    }
}

//! `chs dataset`: the flags of the expert demonstrations (LaCAM, or DAgger with a student
//! policy, or the fleet's own stalls with the never-stuck fallback's moves) that train the
//! learned policy; `chs::dataset` writes them.

use super::model::{load_model, threads};
use chs::dataset::Teacher;
use chs::learned::encode::ObstacleSource;
use chs::learned::PolicyNet;
use chs::sim::CollisionSystem;
use clap::Args;
use std::path::PathBuf;

#[derive(Args)]
pub struct DatasetArgs {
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
    /// Who drives and labels: `lacam` (full information, every step) or `stalls` (the
    /// hybrid with arrived robots staying; only the steps its never-stuck fallback
    /// moves an agent, with the fallback's moves).
    #[arg(long, value_enum, default_value_t = Teacher::Lacam)]
    teacher: Teacher,
    /// The executor of the `stalls` episodes.
    #[arg(long, value_enum, default_value_t = CollisionSystem::Priority)]
    collision: CollisionSystem,
    /// The model the hybrid is built with (`stalls`).
    #[arg(long, default_value = "models/epom-int8.onnx")]
    model: PathBuf,
}

pub fn run(a: DatasetArgs) -> Result<(), String> {
    if !(0.0..=1.0).contains(&a.beta) {
        return Err(format!("--beta must be in [0, 1], got {}", a.beta));
    }
    let student = match &a.student {
        Some(p) => {
            let m = load_model(p, 1, threads(a.threads)).map_err(|e| e.to_string())?;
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
    let net = match a.teacher {
        Teacher::Stalls => Some(std::sync::Arc::new(
            load_model(&a.model, 1, threads(a.threads)).map_err(|e| e.to_string())?,
        ) as std::sync::Arc<dyn PolicyNet>),
        Teacher::Lacam => None,
    };
    let spec = chs::dataset::DatasetSpec {
        teacher: a.teacher,
        collision: a.collision,
        net,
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
        threads: threads(a.threads),
    };
    let started = std::time::Instant::now();
    let stats = chs::dataset::generate(&spec, &|_, _| {}).map_err(|e| e.to_string())?;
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

//! `chs bench-replan`: D* Lite's repair against A* from scratch, one table row per map size
//! and number of changed cells (the experiment is the engine's `bench::replan_experiment`).

use super::files::write_json;
use chs::bench;
use clap::Args;
use std::path::PathBuf;

#[derive(Args)]
pub struct ReplanArgs {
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

pub fn run(a: ReplanArgs) -> Result<(), String> {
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
            let r = bench::replan_experiment(size, a.density, k, a.trials, a.seed, a.on_path)
                .map_err(|e| e.to_string())?;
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
        write_json(p, &results)?;
    }
    Ok(())
}

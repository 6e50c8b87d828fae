//! `chs bench-inference`: batched inference latency of the learned policy through ONNX
//! Runtime, one row per batch size (timed by the engine's `bench::inference_latency`).

use super::files::write_json;
use super::model::load_model;
use chs::bench;
use chs::learned::PolicyNet;
use clap::Args;
use std::path::PathBuf;

#[derive(Args)]
pub struct InferenceArgs {
    #[arg(long, default_value = chs::learned::onnx::SHIPPED_MODEL)]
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

pub fn run(a: InferenceArgs) -> Result<(), String> {
    if a.iterations == 0 || a.batch.contains(&0) {
        return Err("--iterations and every --batch must be positive".into());
    }
    let model = load_model(&a.model, a.ort_threads, 1).map_err(|e| e.to_string())?;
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
        let r = bench::inference_latency(&model, b, a.iterations).map_err(|e| e.to_string())?;
        println!(
            "{:>6} {:>10.3} {:>10.3} {:>10.3} {:>14.2}",
            r.batch, r.p50_ms, r.p99_ms, r.mean_ms, r.p50_us_per_agent
        );
        rows.push(r);
    }
    if let Some(p) = &a.json {
        write_json(p, &rows)?;
    }
    Ok(())
}

//! `chs bench-inference`'s timing: the latency of batched inference of a learned policy
//! (any [`PolicyNet`](crate::learned::PolicyNet)).

use super::error::BenchError;
use serde::{Deserialize, Serialize};
use std::time::Instant;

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
) -> Result<InferenceLatency, BenchError> {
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
        model.infer(batch, &obs, &scalars, &hidden, &mut out)?;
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

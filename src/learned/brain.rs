//! The learned policy at run time: per-agent recurrent state, batched inference over the
//! agents that need the policy in a step, and the action choice.

use super::encode::{encode_agent, EncodeConfig, ObstacleSource, SCALARS};
use super::error::PolicyError;
use super::net::ActionProbs;
use super::net::{Inference, PolicyNet};
use crate::grid::{Action, Cell};
use crate::knowledge::FleetKnowledge;
use crate::sim::FleetObs;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};
use std::sync::Arc;

/// How an action is chosen from the policy's logits.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Default, Serialize, Deserialize)]
#[cfg_attr(feature = "clap", derive(clap::ValueEnum))]
#[serde(rename_all = "lowercase")]
pub enum Sampling {
    /// The most likely action (deterministic; a behaviour-cloned policy then tends to
    /// oscillate where its expert's choice was ambiguous).
    Argmax,
    /// Drawn from the softmax, from a seeded stream, as EPOM did. The default: it breaks the
    /// oscillations (measured in docs/results.md).
    #[default]
    Sample,
}

/// One loaded model plus every agent's GRU state. The model itself is shared (an `Arc`)
/// by all sessions; the state belongs to one fleet.
pub struct Brain {
    model: Arc<dyn PolicyNet>,
    enc: EncodeConfig,
    sampling: Sampling,
    rng: ChaCha8Rng,
    hidden: Vec<Vec<f32>>,
    starts: Vec<Option<Cell>>,
    goals: Vec<Option<Cell>>,
    obs: Vec<u8>,
    obs_f: Vec<f32>,
    scalars: Vec<f32>,
    hid: Vec<f32>,
    out: Inference,
    /// Agents run through the network, over the brain's lifetime.
    pub inferences: u64,
    /// Wall time spent in ONNX Runtime, milliseconds.
    pub infer_ms: f64,
}

impl Brain {
    /// A brain for `agents` agents; `obstacles` picks the obstacle channel's source.
    pub fn new(
        model: Arc<dyn PolicyNet>,
        obstacles: ObstacleSource,
        sampling: Sampling,
        seed: u64,
        agents: usize,
    ) -> Self {
        let enc = EncodeConfig {
            window: model.window(),
            obstacles,
        };
        Brain {
            model,
            enc,
            sampling,
            rng: ChaCha8Rng::seed_from_u64(seed ^ 0xb4a1),
            hidden: vec![Vec::new(); agents],
            starts: vec![None; agents],
            goals: vec![None; agents],
            obs: Vec::new(),
            obs_f: Vec::new(),
            scalars: Vec::new(),
            hid: Vec::new(),
            out: Inference::default(),
            inferences: 0,
            infer_ms: 0.0,
        }
    }

    /// Forgets agent `i`'s recurrent state (it arrived, left, or got a new goal).
    pub fn reset(&mut self, i: usize) {
        if i < self.hidden.len() {
            self.hidden[i].clear();
            self.starts[i] = None;
            self.goals[i] = None;
        }
    }

    fn grow(&mut self, n: usize) {
        while self.hidden.len() < n {
            self.hidden.push(Vec::new());
            self.starts.push(None);
            self.goals.push(None);
        }
    }

    /// Runs the network for `agents` (one batch) and returns each one's action and its
    /// action probabilities. Moves into cells that the obstacle channel shows blocked are
    /// never chosen. The GRU state of every listed agent advances.
    pub fn decide(
        &mut self,
        knowledge: &FleetKnowledge,
        obs: &FleetObs,
        agents: &[usize],
    ) -> Result<Vec<(Action, ActionProbs)>, PolicyError> {
        self.decide_guided(knowledge, obs, agents, &[])
    }

    /// [`Brain::decide`] with each agent's probabilities multiplied by `guide[k]` (one
    /// weight per action, for `agents[k]`) and renormalised before the action is chosen;
    /// an empty `guide` leaves them as they are.
    pub fn decide_guided(
        &mut self,
        knowledge: &FleetKnowledge,
        obs: &FleetObs,
        agents: &[usize],
        guide: &[ActionProbs],
    ) -> Result<Vec<(Action, ActionProbs)>, PolicyError> {
        self.grow(obs.len());
        let (olen, h) = (self.enc.obs_len(), self.model.hidden());
        let b = agents.len();
        self.obs.resize(b * olen, 0);
        self.scalars.resize(b * SCALARS, 0.0);
        self.hid.clear();
        for (k, &i) in agents.iter().enumerate() {
            if self.goals[i] != Some(obs.goals[i]) {
                // A new goal (or a new agent) starts a new recurrent episode.
                let start = self.starts[i].unwrap_or(obs.positions[i]);
                self.reset(i);
                self.starts[i] = Some(start);
                self.goals[i] = Some(obs.goals[i]);
            }
            if self.hidden[i].len() != h {
                self.hidden[i] = vec![0.0; h];
            }
            self.hid.extend_from_slice(&self.hidden[i]);
            let start = self.starts[i].expect("set above");
            let mut sc = [0f32; SCALARS];
            let row = &mut self.obs[k * olen..(k + 1) * olen];
            encode_agent(&self.enc, knowledge, obs, i, start, row, &mut sc);
            self.scalars[k * SCALARS..(k + 1) * SCALARS].copy_from_slice(&sc);
        }
        self.obs_f.clear();
        self.obs_f.extend(self.obs.iter().map(|&v| v as f32));
        let t = std::time::Instant::now();
        self.model
            .infer(b, &self.obs_f, &self.scalars, &self.hid, &mut self.out)?;
        self.infer_ms += t.elapsed().as_secs_f64() * 1e3;
        self.inferences += b as u64;
        let w = self.enc.window;
        let c = w / 2;
        let mut result = Vec::with_capacity(b);
        for (k, &i) in agents.iter().enumerate() {
            self.hidden[i].copy_from_slice(&self.out.hidden[k * h..(k + 1) * h]);
            let logits = &self.out.logits[k * 5..(k + 1) * 5];
            let obst = &self.obs[k * olen..k * olen + w * w];
            let mut p = softmax(logits);
            for a in Action::MOVES {
                let (dr, dc) = a.delta();
                let cell = ((c as i32 + dr) as usize) * w + (c as i32 + dc) as usize;
                if obst[cell] != 0 {
                    p[a.index() as usize] = 0.0;
                }
            }
            if let Some(g) = guide.get(k) {
                p.iter_mut().zip(g).for_each(|(v, w)| *v *= w);
            }
            let total: f32 = p.iter().sum();
            p.iter_mut().for_each(|v| *v /= total.max(1e-12));
            let a = match self.sampling {
                Sampling::Argmax => argmax(&p),
                Sampling::Sample => sample(&p, self.rng.random::<f32>()),
            };
            result.push((Action::from_index(a as u8).expect("0..5"), p));
        }
        Ok(result)
    }
}

fn softmax(l: &[f32]) -> ActionProbs {
    let m = l.iter().cloned().fold(f32::MIN, f32::max);
    let mut p = [0f32; 5];
    let mut s = 0.0;
    for (j, v) in l.iter().enumerate() {
        p[j] = (v - m).exp();
        s += p[j];
    }
    p.iter_mut().for_each(|v| *v /= s);
    p
}

/// The action a uniform draw `x` in [0, 1) picks from the probabilities `p`: never one of
/// probability 0 (a known wall). Rounding can leave `x` above the sum of `p`; the draw then
/// goes to the last action that has any probability, and to waiting (0) when none has.
fn sample(p: &ActionProbs, mut x: f32) -> usize {
    let mut last = 0;
    for (j, &v) in p.iter().enumerate() {
        if v <= 0.0 {
            continue;
        }
        if x < v {
            return j;
        }
        x -= v;
        last = j;
    }
    last
}

fn argmax(p: &ActionProbs) -> usize {
    let mut best = 0;
    for j in 1..5 {
        if p[j] > p[best] {
            best = j;
        }
    }
    best
}

#[cfg(test)]
mod tests {
    use super::sample;

    /// A draw past the sum (rounding) used to pick the last action even when it was a wall.
    #[test]
    fn a_draw_past_the_sum_never_picks_a_wall() {
        let p = [0.2, 0.3, 0.5 - 1e-6, 0.0, 0.0];
        assert_eq!(sample(&p, 0.999_999_9), 2);
        assert_eq!(sample(&p, 0.1), 0);
        assert_eq!(sample(&p, 0.25), 1);
        assert_eq!(sample(&[0.0; 5], 0.5), 0, "nothing allowed: wait");
        assert_eq!(sample(&[0.0, 0.0, 0.0, 0.0, 1.0], 0.3), 4);
    }
}

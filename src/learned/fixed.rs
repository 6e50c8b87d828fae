//! [`FixedNet`]: a small policy network written in Rust, with no weights and no ONNX
//! Runtime. It exists so that the hybrid, the sessions and the HTTP layer can be tested
//! (and run) without the real runtime: it has the shipped model's interface, is
//! deterministic, and heads for the goal, so that episodes driven by it make progress.

use super::encode::SCALARS;
use super::error::PolicyError;
use super::net::{Inference, PolicyNet, ACTIONS};
use std::sync::atomic::{AtomicU64, Ordering};

/// A goal-seeking network: each move's logit is how far it takes the agent towards its
/// goal, read from the scalars `[x, y, tx, ty]` (offsets from the start), and waiting
/// scores 0. Its recurrent state counts the steps the agent was run through it (element 0
/// of `hidden_out` is `hidden[0] + 1`), so that tests can see whose state advanced.
#[derive(Debug)]
pub struct FixedNet {
    window: usize,
    hidden: usize,
    rows: AtomicU64,
    calls: AtomicU64,
}

impl FixedNet {
    /// A net for windows of side `window` (odd) and recurrent states of `hidden` (>= 1)
    /// values.
    ///
    /// # Panics
    /// If `window` is even or `hidden` is 0: a fixed net is made by tests, not users.
    pub fn new(window: usize, hidden: usize) -> Self {
        assert!(window % 2 == 1, "the window must be odd");
        assert!(hidden >= 1, "the hidden state needs at least one value");
        FixedNet {
            window,
            hidden,
            rows: AtomicU64::new(0),
            calls: AtomicU64::new(0),
        }
    }

    /// The shipped model's window (15, EPOM's default), with a small recurrent state of 8
    /// values (the shipped model's has 256; nothing outside the net depends on its size).
    pub fn shipped_shape() -> Self {
        Self::new(15, 8)
    }

    /// Agents run through the net so far (rows over all calls).
    pub fn rows(&self) -> u64 {
        self.rows.load(Ordering::Relaxed)
    }

    /// Non-empty batches run so far.
    pub fn calls(&self) -> u64 {
        self.calls.load(Ordering::Relaxed)
    }
}

impl PolicyNet for FixedNet {
    fn window(&self) -> usize {
        self.window
    }

    fn hidden(&self) -> usize {
        self.hidden
    }

    fn run(
        &self,
        batch: usize,
        _obs: &[f32],
        scalars: &[f32],
        hidden: &[f32],
        out: &mut Inference,
    ) -> Result<(), PolicyError> {
        self.calls.fetch_add(1, Ordering::Relaxed);
        self.rows.fetch_add(batch as u64, Ordering::Relaxed);
        for k in 0..batch {
            let s = &scalars[k * SCALARS..(k + 1) * SCALARS];
            let (dr, dc) = (s[2] - s[0], s[3] - s[1]);
            // POGEMA's order: wait, up, down, left, right.
            let logits: [f32; ACTIONS] = [0.0, -dr * 8.0, dr * 8.0, -dc * 8.0, dc * 8.0];
            out.logits.extend_from_slice(&logits);
            out.value.push(0.0);
            let h = &hidden[k * self.hidden..(k + 1) * self.hidden];
            out.hidden.push(h[0] + 1.0);
            out.hidden.extend_from_slice(&h[1..]);
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::learned::encode::CHANNELS;

    #[test]
    fn heads_for_the_goal_and_counts_its_steps() {
        let net = FixedNet::new(3, 2);
        let obs = vec![0.0; 2 * CHANNELS * 9];
        // Agent 0: goal below (row offset +0.5); agent 1: goal to the left.
        let scalars = [0.0, 0.0, 0.5, 0.0, 0.0, 0.0, 0.0, -0.25];
        let hidden = [3.0, 7.0, 0.0, 0.0];
        let mut out = Inference::default();
        net.infer(2, &obs, &scalars, &hidden, &mut out).unwrap();
        let best = |row: usize| {
            let l = out.logits_of(row);
            (0..ACTIONS).max_by(|&a, &b| l[a].total_cmp(&l[b])).unwrap()
        };
        assert_eq!(best(0), 2, "down");
        assert_eq!(best(1), 3, "left");
        assert_eq!(out.hidden, vec![4.0, 7.0, 1.0, 0.0]);
        assert_eq!((net.calls(), net.rows()), (1, 2));
    }

    #[test]
    fn refuses_inputs_of_the_wrong_length() {
        let net = FixedNet::new(3, 2);
        let mut out = Inference::default();
        let err = net
            .infer(1, &[0.0; 5], &[0.0; 4], &[0.0; 2], &mut out)
            .unwrap_err();
        assert!(
            err.to_string().contains("policy input `obs` has 5 values"),
            "{err}"
        );
        assert!(out.logits.is_empty());
    }
}

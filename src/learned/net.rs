//! The seam between the engine and whatever runs the policy network: the [`PolicyNet`]
//! trait and its batched [`Inference`] buffers. The hybrid and the service hold an
//! `Arc<dyn PolicyNet>`, so that ONNX Runtime is one implementation
//! (`learned::onnx::PolicyModel`) and tests can use a small fixed one
//! ([`FixedNet`](super::FixedNet)).

use super::encode::{CHANNELS, SCALARS};
use super::error::PolicyError;
use crate::grid::Action;

/// Number of action logits per agent (POGEMA's 5 actions).
pub const ACTIONS: usize = Action::ALL.len();

/// A distribution over the [`ACTIONS`] actions, in [`Action::ALL`]'s order.
pub type ActionProbs = [f32; ACTIONS];

/// One step of the recurrent policy for a batch of agents (see `learned::onnx` for the
/// tensors): `Send + Sync`, so that one network serves every fleet of a process.
pub trait PolicyNet: Send + Sync + std::fmt::Debug {
    /// The observation window W (odd): `obs` is `[batch, 3, W, W]`.
    fn window(&self) -> usize;
    /// The recurrent state size H: `hidden` and `hidden_out` are `[batch, H]`.
    fn hidden(&self) -> usize;
    /// Runs one step for `batch` agents.
    ///
    /// `obs` is `batch * 3 * W * W`, `scalars` `batch * 4`, `hidden` `batch * H` values, all
    /// row-major (row `i` is agent `i`); a length that does not fit is an error. `out` is
    /// cleared and refilled with `batch` rows (kept empty on error). `batch == 0` returns
    /// empty outputs without running the network.
    fn infer(
        &self,
        batch: usize,
        obs: &[f32],
        scalars: &[f32],
        hidden: &[f32],
        out: &mut Inference,
    ) -> Result<(), PolicyError> {
        out.clear();
        check_inputs(self.window(), self.hidden(), batch, obs, scalars, hidden)?;
        if batch == 0 {
            return Ok(());
        }
        let result = self.run(batch, obs, scalars, hidden, out);
        if result.is_err() {
            out.clear();
        }
        result
    }

    /// What [`PolicyNet::infer`] runs once it has checked the inputs: a batch of at least
    /// one agent whose buffers have the right lengths, appended to the cleared `out`.
    /// Callers use `infer`; only implementations write this.
    fn run(
        &self,
        batch: usize,
        obs: &[f32],
        scalars: &[f32],
        hidden: &[f32],
        out: &mut Inference,
    ) -> Result<(), PolicyError>;
}

/// Checks the three input buffers of [`PolicyNet::infer`] against the batch and the
/// network's W and H.
fn check_inputs(
    window: usize,
    hidden_size: usize,
    batch: usize,
    obs: &[f32],
    scalars: &[f32],
    hidden: &[f32],
) -> Result<(), PolicyError> {
    let (w, h) = (window, hidden_size);
    check_len("obs", batch, CHANNELS * w * w, obs.len(), || {
        format!("[{batch}, {CHANNELS}, {w}, {w}]")
    })?;
    check_len("scalars", batch, SCALARS, scalars.len(), || {
        format!("[{batch}, {SCALARS}]")
    })?;
    check_len("hidden", batch, h, hidden.len(), || {
        format!("[{batch}, {h}]")
    })
}

/// Outputs of one batched [`PolicyModel::infer`] call, flat and row-major.
///
/// Exists so that a caller can keep one per fleet and hand it to every step: the vectors are
/// cleared and refilled in place, so after the first step they have the capacity they need and
/// a step allocates nothing of its own.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct Inference {
    /// `batch * 5` action logits.
    pub logits: Vec<f32>,
    /// `batch` values (not meaningful for a behaviour-cloned model).
    pub value: Vec<f32>,
    /// `batch * H` new hidden states, to be passed back as `hidden` at the next step.
    pub hidden: Vec<f32>,
}

impl Inference {
    /// Empty outputs.
    pub fn new() -> Self {
        Self::default()
    }

    /// Empty outputs with room for `batch` rows of a model with hidden size `hidden`.
    pub fn with_capacity(batch: usize, hidden: usize) -> Self {
        Inference {
            logits: Vec::with_capacity(batch * ACTIONS),
            value: Vec::with_capacity(batch),
            hidden: Vec::with_capacity(batch * hidden),
        }
    }

    /// Number of rows of the last call.
    pub fn batch(&self) -> usize {
        self.value.len()
    }

    /// The 5 logits of row `row`.
    ///
    /// # Panics
    /// If `row >= self.batch()`.
    pub fn logits_of(&self, row: usize) -> &[f32] {
        &self.logits[row * ACTIONS..(row + 1) * ACTIONS]
    }

    /// The new hidden state of row `row`.
    ///
    /// # Panics
    /// If `row >= self.batch()`.
    pub fn hidden_of(&self, row: usize) -> &[f32] {
        let h = self.hidden.len() / self.batch().max(1);
        &self.hidden[row * h..(row + 1) * h]
    }

    pub(crate) fn clear(&mut self) {
        self.logits.clear();
        self.value.clear();
        self.hidden.clear();
    }
}

/// Checks a flat input buffer's length; the expected length saturates so that an absurd batch
/// is reported as a mismatch rather than overflowing.
fn check_len(
    tensor: &'static str,
    batch: usize,
    per_row: usize,
    found: usize,
    shape: impl FnOnce() -> String,
) -> Result<(), PolicyError> {
    let expected = batch.saturating_mul(per_row);
    if found == expected {
        Ok(())
    } else {
        Err(PolicyError::InputLength {
            tensor,
            batch,
            per_row,
            found,
            expected,
            shape: shape(),
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    #[test]
    fn input_length_is_checked_without_overflow() {
        assert!(check_len("obs", 2, 3, 6, String::new).is_ok());
        assert!(check_len("obs", 0, 3, 0, String::new).is_ok());
        let err = check_len("scalars", 3, 4, 11, || "[3, 4]".into()).unwrap_err();
        assert_eq!(
            err.to_string(),
            "policy input `scalars` has 11 values, expected 12 = batch 3 x 4 (shape [3, 4])"
        );
        assert!(check_len("obs", usize::MAX, 363, 0, String::new).is_err());
    }

    #[test]
    fn inference_rows() {
        let out = Inference {
            logits: (0..10).map(|x| x as f32).collect(),
            value: vec![0.5, 1.5],
            hidden: (0..6).map(|x| x as f32).collect(),
        };
        assert_eq!(out.batch(), 2);
        assert_eq!(out.logits_of(1), &[5.0, 6.0, 7.0, 8.0, 9.0]);
        assert_eq!(out.hidden_of(1), &[3.0, 4.0, 5.0]);
    }
}

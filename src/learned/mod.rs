//! The learned policy (EPOM-style): the observation encoding shared by training data and
//! serving, the [`PolicyNet`] seam with its implementations (ONNX Runtime's
//! [`onnx::PolicyModel`] behind the `onnx` feature, the fixed [`FixedNet`] for tests), the
//! per-fleet [`brain::Brain`] that batches agents through a net, and the `epom` fleet
//! policy that drives every agent with it.

pub mod brain;
pub mod encode;
mod epom;
mod error;
mod fixed;
#[cfg(feature = "onnx")]
mod interface;
mod net;
#[cfg(feature = "onnx")]
pub mod onnx;

pub use epom::EpomPolicy;
pub use error::{PolicyError, TensorMismatch, TensorRole};
pub use fixed::FixedNet;
pub use net::{ActionProbs, Inference, PolicyNet, ACTIONS};

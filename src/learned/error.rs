//! What can go wrong loading or running a policy network, with messages that say how to
//! fix it: one error type for every [`PolicyNet`](super::PolicyNet), so that callers (the
//! hybrid, the service) handle it whatever runs the network.

use std::fmt;
use std::io;
use std::path::PathBuf;

/// Everything that can go wrong loading or running the policy model.
///
/// It exists so that callers (the hybrid controller, the service) can tell a configuration
/// problem (wrong file, missing runtime, wrong model) from a failure at inference, and so that
/// every message carries what is needed to fix it: the file, the library path, and for a model
/// with the wrong interface each offending tensor with what it is and what it should be.
#[derive(Debug, thiserror::Error)]
pub enum PolicyError {
    /// The model file does not exist.
    #[error("policy model {} not found", .path.display())]
    ModelNotFound { path: PathBuf },
    /// The model file exists but cannot be read (permissions, a directory, ...).
    #[error("cannot read policy model {}: {source}", .path.display())]
    ModelUnreadable {
        path: PathBuf,
        #[source]
        source: io::Error,
    },
    /// ONNX Runtime rejected the file: corrupt, truncated, or not an ONNX model.
    #[error(
        "policy model {} is not a valid ONNX model (corrupt, truncated or not an ONNX file): {reason}",
        .path.display()
    )]
    InvalidModel { path: PathBuf, reason: String },
    /// Neither [`LoadOptions::ort_library`] nor `ORT_DYLIB_PATH` names an ONNX Runtime library.
    #[error(
        "no ONNX Runtime library configured: set ORT_DYLIB_PATH (or LoadOptions::ort_library) to \
         libonnxruntime.so; run `bash scripts/setup.sh` to install it into .ort/lib/"
    )]
    LibraryNotConfigured,
    /// The ONNX Runtime library path does not exist.
    #[error(
        "ONNX Runtime library {} not found; run `bash scripts/setup.sh` to install it into .ort/lib/",
        .path.display()
    )]
    LibraryMissing { path: PathBuf },
    /// The ONNX Runtime library exists but cannot be loaded (not a shared library, wrong
    /// architecture, a version older than `ort` needs, ...).
    #[error(
        "cannot load ONNX Runtime library {}: {reason}; run `bash scripts/setup.sh` to install \
         the supported version into .ort/lib/",
        .path.display()
    )]
    LibraryUnloadable { path: PathBuf, reason: String },
    /// ONNX Runtime is already initialised in this process from another library file.
    #[error(
        "ONNX Runtime is already initialised in this process from {}; cannot also load {} \
         (one library per process)",
        .loaded.display(),
        .requested.display()
    )]
    LibraryConflict { loaded: PathBuf, requested: PathBuf },
    /// ONNX Runtime itself failed to set up an environment or session options.
    #[error("ONNX Runtime setup failed: {reason}")]
    Runtime { reason: String },
    /// The model loads but its inputs/outputs are not the policy's.
    #[error(
        "policy model {} does not have the policy's interface (inputs obs float32 [batch, 3, W, W] \
         with W odd, scalars float32 [batch, 4], hidden float32 [batch, H]; outputs logits float32 \
         [batch, 5], value float32 [batch, 1], hidden_out float32 [batch, H]; batch dynamic): {}",
        .path.display(),
        list(.problems)
    )]
    Interface {
        path: PathBuf,
        problems: Vec<TensorMismatch>,
    },
    /// The model's `window` / `hidden` metadata disagree with its tensor shapes.
    #[error(
        "policy model {}: metadata {key} = {value:?} disagrees with the tensor shapes, which give \
         {key} = {from_shapes}",
        .path.display()
    )]
    Metadata {
        path: PathBuf,
        key: &'static str,
        value: String,
        from_shapes: usize,
    },
    /// An input buffer given to [`PolicyModel::infer`] has the wrong length for the batch.
    #[error(
        "policy input `{tensor}` has {found} values, expected {expected} = batch {batch} x {per_row} \
         (shape {shape})"
    )]
    InputLength {
        tensor: &'static str,
        batch: usize,
        per_row: usize,
        found: usize,
        expected: usize,
        shape: String,
    },
    /// ONNX Runtime failed while running the model, or returned outputs of the wrong shape.
    #[error("inference with policy model {} failed: {reason}", .path.display())]
    Inference { path: PathBuf, reason: String },
}

fn list(problems: &[TensorMismatch]) -> String {
    problems
        .iter()
        .map(ToString::to_string)
        .collect::<Vec<_>>()
        .join("; ")
}

/// Whether a mismatched tensor is a model input or output.
///
/// Exists so that [`TensorMismatch`] can say which side of the graph is wrong (`hidden` and
/// `hidden_out` have the same expected shape but are fixed in different places).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum TensorRole {
    Input,
    Output,
}

impl fmt::Display for TensorRole {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(match self {
            TensorRole::Input => "input",
            TensorRole::Output => "output",
        })
    }
}

/// One tensor of a model that does not match the policy's interface.
///
/// Exists so that [`PolicyError::Interface`] can report every problem of a model at once, each
/// with what was found and what was expected, and so that tests can inspect them.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct TensorMismatch {
    pub role: TensorRole,
    /// The tensor's name in the model (or the expected name when it is missing).
    pub name: String,
    /// Type and shape found in the model, e.g. `float32 [batch, 4, 11, 11]`; `None` when the
    /// tensor is missing.
    pub found: Option<String>,
    /// Type and shape expected, e.g. `float32 [batch, 3, 11, 11]`; `None` when the model has a
    /// tensor the policy does not use.
    pub expected: Option<String>,
}

impl fmt::Display for TensorMismatch {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "{} `{}`: ", self.role, self.name)?;
        match (&self.found, &self.expected) {
            (Some(found), Some(expected)) => write!(f, "found {found}, expected {expected}"),
            (None, Some(expected)) => write!(f, "missing, expected {expected}"),
            (Some(found), None) => write!(f, "found {found}, expected no such {}", self.role),
            (None, None) => f.write_str("invalid"),
        }
    }
}

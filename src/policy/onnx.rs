//! ONNX Runtime inference for the learned policy.
//!
//! The policy is the model `training/chs_train/export.py` writes: one step of the recurrent
//! policy for a batch of agents,
//!
//! ```text
//! inputs   obs     float32 [batch, 3, W, W]   (W odd; the encoding of `policy::encode`)
//!          scalars float32 [batch, 4]
//!          hidden  float32 [batch, H]         (zeros for a new episode)
//! outputs  logits     float32 [batch, 5]      (POGEMA's actions: wait, up, down, left, right)
//!          value      float32 [batch, 1]      (untrained in a behaviour-cloned model)
//!          hidden_out float32 [batch, H]      (the state to feed back at the next step)
//! ```
//!
//! with a dynamic batch dimension. [`PolicyModel::load`] checks exactly this interface (names,
//! element types, shapes, and the `window` / `hidden` entries of the model's metadata when
//! present) before anything runs, so a model that does not fit fails at load with a message
//! naming the file and every offending tensor, never in the middle of an episode.
//!
//! ONNX Runtime is loaded at run time (`ort`'s `load-dynamic`) from the library that
//! `bash scripts/setup.sh` installs into `.ort/lib/`, once per process: the first successful
//! [`PolicyModel::load`] initialises it and every later load must name the same library (or
//! none). A missing or broken library is an error, not a panic.
//!
//! One [`PolicyModel`] serves every session of a process: it is `Send + Sync`, and
//! [`PolicyModel::infer`] takes `&self`. ONNX Runtime's `Session::run` needs exclusive
//! access (some of its internals are not thread safe), so the session sits behind a mutex held
//! only for the duration of one run; callers batch all their agents into one call instead of
//! running them one by one.

use std::fmt;
use std::fs::File;
use std::io;
use std::path::{Path, PathBuf};
use std::sync::{Mutex, OnceLock, PoisonError};

use ort::environment::Environment;
use ort::session::{Session, SessionOutputs};
use ort::value::{Outlet, TensorRef, ValueType};

use super::encode::{CHANNELS, SCALARS};
use crate::grid::Action;

/// Number of action logits per agent (POGEMA's 5 actions).
pub const ACTIONS: usize = Action::ALL.len();

/// The environment variable naming the ONNX Runtime library when [`LoadOptions::ort_library`]
/// is `None` (the same variable `ort` itself reads; `.cargo/config.toml` sets it for
/// `cargo run` / `cargo test`).
pub const ORT_DYLIB_ENV: &str = "ORT_DYLIB_PATH";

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
        "no ONNX Runtime library configured: set {ORT_DYLIB_ENV} (or LoadOptions::ort_library) to \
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

/// How [`PolicyModel::load`] finds ONNX Runtime and configures the session.
///
/// Exists because the library location differs between a development checkout (`.ort/lib/`,
/// via `ORT_DYLIB_PATH`), tests and a deployed service, and because the number of threads a
/// model may use is a deployment decision (the planners share the same cores).
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct LoadOptions {
    /// The ONNX Runtime shared library (`libonnxruntime.so.1.32.0`). `None`: the
    /// `ORT_DYLIB_PATH` environment variable at load time. A relative path is resolved against
    /// the current directory.
    pub ort_library: Option<PathBuf>,
    /// ONNX Runtime intra-op threads for this model; 0 lets ONNX Runtime choose (one per
    /// core). Default 1: small batches gain nothing from more, and the simulator and planners
    /// need the other cores.
    pub intra_threads: usize,
}

impl Default for LoadOptions {
    fn default() -> Self {
        LoadOptions {
            ort_library: None,
            intra_threads: 1,
        }
    }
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

    fn clear(&mut self) {
        self.logits.clear();
        self.value.clear();
        self.hidden.clear();
    }
}

/// The process-wide ONNX Runtime: the library it was loaded from and its one environment.
///
/// Exists because ONNX Runtime allows one library and one environment per process: every
/// model shares them, and a later load is checked against the library recorded here.
#[derive(Debug)]
struct Runtime {
    library: PathBuf,
    env: Environment,
}

/// Set once, by the first load that initialises ONNX Runtime successfully.
static RUNTIME: OnceLock<Runtime> = OnceLock::new();
/// Serialises initialisation; holds the library `ort::init_from` accepted, if any (it stays
/// loaded for the life of the process even if creating the environment then failed).
static RUNTIME_INIT: Mutex<Option<PathBuf>> = Mutex::new(None);

/// Resolves and checks a library path before anything is handed to ONNX Runtime, so that a
/// wrong path is reported as such whatever state the runtime is in.
fn check_library(path: &Path) -> Result<PathBuf, PolicyError> {
    let canonical = std::fs::canonicalize(path).map_err(|e| match e.kind() {
        io::ErrorKind::NotFound => PolicyError::LibraryMissing {
            path: path.to_path_buf(),
        },
        _ => PolicyError::LibraryUnloadable {
            path: path.to_path_buf(),
            reason: e.to_string(),
        },
    })?;
    if !canonical.is_file() {
        return Err(PolicyError::LibraryUnloadable {
            path: path.to_path_buf(),
            reason: "not a file".into(),
        });
    }
    Ok(canonical)
}

/// The runtime, initialised from `requested` on first use.
fn runtime(requested: Option<&Path>) -> Result<&'static Runtime, PolicyError> {
    let requested = requested.map(check_library).transpose()?;
    let mut dlopened = RUNTIME_INIT.lock().unwrap_or_else(PoisonError::into_inner);
    if let Some(rt) = RUNTIME.get() {
        return match requested {
            Some(req) if req != rt.library => Err(PolicyError::LibraryConflict {
                loaded: rt.library.clone(),
                requested: req,
            }),
            _ => Ok(rt),
        };
    }
    let library = match (requested, dlopened.as_ref()) {
        (Some(req), Some(prev)) if req != *prev => {
            return Err(PolicyError::LibraryConflict {
                loaded: prev.clone(),
                requested: req,
            })
        }
        (Some(req), _) => req,
        (None, Some(prev)) => prev.clone(),
        (None, None) => return Err(PolicyError::LibraryNotConfigured),
    };
    let builder = if dlopened.is_some() {
        ort::init()
    } else {
        let builder = ort::init_from(&library).map_err(|e| PolicyError::LibraryUnloadable {
            path: library.clone(),
            reason: e.to_string(),
        })?;
        *dlopened = Some(library.clone());
        builder
    };
    let env = builder
        .with_name("chs-policy")
        .with_telemetry(false)
        .build()
        .map_err(|e| PolicyError::Runtime {
            reason: format!(
                "cannot create the ONNX Runtime environment ({}): {e}",
                library.display()
            ),
        })?;
    Ok(RUNTIME.get_or_init(|| Runtime { library, env }))
}

/// One dimension of a model tensor as ONNX Runtime reports it.
///
/// Exists to tell the dynamic batch (any symbol) from fixed sizes without `ort`'s `-1`
/// convention leaking into the checks and messages.
#[derive(Clone, Debug, PartialEq, Eq)]
enum Dim {
    Fixed(i64),
    /// A dynamic dimension with its symbol (empty when unnamed).
    Dynamic(String),
}

/// A model input or output reduced to what the interface check needs: a pure value, so that
/// the check can be unit-tested without ONNX Runtime.
#[derive(Clone, Debug, PartialEq, Eq)]
struct TensorDesc {
    name: String,
    /// Element type (`float32`, `int64`, ...) of a tensor, or a description of a non-tensor.
    ty: String,
    /// `None` for a non-tensor value (sequence, map, optional).
    dims: Option<Vec<Dim>>,
}

impl TensorDesc {
    fn from_outlet(outlet: &Outlet) -> Self {
        match outlet.dtype() {
            ValueType::Tensor {
                ty,
                shape,
                dimension_symbols,
            } => TensorDesc {
                name: outlet.name().to_string(),
                ty: format!("{ty:?}").to_lowercase(),
                dims: Some(
                    shape
                        .iter()
                        .enumerate()
                        .map(|(i, &d)| {
                            if d < 0 {
                                Dim::Dynamic(dimension_symbols.get(i).cloned().unwrap_or_default())
                            } else {
                                Dim::Fixed(d)
                            }
                        })
                        .collect(),
                ),
            },
            other => TensorDesc {
                name: outlet.name().to_string(),
                ty: other.to_string(),
                dims: None,
            },
        }
    }

    /// `float32 [batch, 3, 11, 11]`; unnamed dynamic dimensions print as `?`.
    fn describe(&self) -> String {
        match &self.dims {
            None => format!("{} (not a tensor)", self.ty),
            Some(dims) => {
                let dims: Vec<String> = dims
                    .iter()
                    .map(|d| match d {
                        Dim::Fixed(n) => n.to_string(),
                        Dim::Dynamic(s) if s.is_empty() => "?".to_string(),
                        Dim::Dynamic(s) => s.clone(),
                    })
                    .collect();
                format!("{} [{}]", self.ty, dims.join(", "))
            }
        }
    }

    /// The fixed size of dimension `i` of a float32 tensor of rank `rank`.
    fn fixed(&self, rank: usize, i: usize) -> Option<i64> {
        match self.dims.as_deref() {
            Some(dims) if self.ty == "float32" && dims.len() == rank => match dims[i] {
                Dim::Fixed(n) => Some(n),
                Dim::Dynamic(_) => None,
            },
            _ => None,
        }
    }
}

/// One expected dimension of the policy's interface.
///
/// Exists because W and H are not constants: they are read from the model and must then be
/// the same everywhere they appear (`obs` twice, `hidden` and `hidden_out`).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
enum Want {
    /// The batch: must be dynamic (a model exported with a fixed batch cannot serve a fleet).
    Batch,
    Fixed(usize),
    /// The window W, odd, read from `obs`.
    Window,
    /// The hidden size H, read from `hidden`.
    Hidden,
}

/// The policy's interface: (name, expected dims), all float32.
const INPUTS: [(&str, &[Want]); 3] = [
    (
        "obs",
        &[
            Want::Batch,
            Want::Fixed(CHANNELS),
            Want::Window,
            Want::Window,
        ],
    ),
    ("scalars", &[Want::Batch, Want::Fixed(SCALARS)]),
    ("hidden", &[Want::Batch, Want::Hidden]),
];
const OUTPUTS: [(&str, &[Want]); 3] = [
    ("logits", &[Want::Batch, Want::Fixed(ACTIONS)]),
    ("value", &[Want::Batch, Want::Fixed(1)]),
    ("hidden_out", &[Want::Batch, Want::Hidden]),
];

/// Window and hidden size of a model whose interface checked out: what the rest of the load
/// (metadata cross-check) and [`PolicyModel`] need from the check.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
struct Interface {
    window: usize,
    hidden: usize,
}

/// `float32 [batch, 3, W, W] (W odd)`, with W and H filled in where they are known.
fn describe_want(want: &[Want], window: Option<usize>, hidden: Option<usize>) -> String {
    let mut needs_odd = false;
    let dims: Vec<String> = want
        .iter()
        .map(|w| match w {
            Want::Batch => "batch".to_string(),
            Want::Fixed(n) => n.to_string(),
            Want::Window => window.map_or_else(
                || {
                    needs_odd = true;
                    "W".to_string()
                },
                |w| w.to_string(),
            ),
            Want::Hidden => hidden.map_or_else(|| "H".to_string(), |h| h.to_string()),
        })
        .collect();
    let odd = if needs_odd { " (W odd)" } else { "" };
    format!("float32 [{}]{odd}", dims.join(", "))
}

fn matches(desc: &TensorDesc, want: &[Want], window: Option<usize>, hidden: Option<usize>) -> bool {
    let Some(dims) = desc.dims.as_deref() else {
        return false;
    };
    let fixed = |d: &Dim, n: Option<usize>| matches!((d, n), (Dim::Fixed(a), Some(b)) if *a >= 0 && *a as usize == b);
    desc.ty == "float32"
        && dims.len() == want.len()
        && dims.iter().zip(want).all(|(d, w)| match w {
            Want::Batch => matches!(d, Dim::Dynamic(_)),
            Want::Fixed(n) => fixed(d, Some(*n)),
            Want::Window => fixed(d, window),
            Want::Hidden => fixed(d, hidden),
        })
}

/// Checks a model's inputs and outputs against the policy's interface (any order, exact set)
/// and reads W and H from the shapes; returns every mismatch at once.
fn check_interface(
    inputs: &[TensorDesc],
    outputs: &[TensorDesc],
) -> Result<Interface, Vec<TensorMismatch>> {
    let find = |list: &'_ [TensorDesc], name: &str| list.iter().find(|d| d.name == name).cloned();
    let window = find(inputs, "obs").and_then(|obs| match (obs.fixed(4, 2), obs.fixed(4, 3)) {
        (Some(a), Some(b)) if a == b && a > 0 && a % 2 == 1 => Some(a as usize),
        _ => None,
    });
    let hidden_of = |d: TensorDesc| d.fixed(2, 1).filter(|&h| h > 0).map(|h| h as usize);
    let hidden = find(inputs, "hidden")
        .and_then(hidden_of)
        .or_else(|| find(outputs, "hidden_out").and_then(hidden_of));

    let mut problems = Vec::new();
    for (role, list, spec) in [
        (TensorRole::Input, inputs, &INPUTS),
        (TensorRole::Output, outputs, &OUTPUTS),
    ] {
        for (name, want) in spec.iter() {
            let found = find(list, name);
            if !found
                .as_ref()
                .is_some_and(|d| matches(d, want, window, hidden))
            {
                problems.push(TensorMismatch {
                    role,
                    name: name.to_string(),
                    found: found.map(|d| d.describe()),
                    expected: Some(describe_want(want, window, hidden)),
                });
            }
        }
        for extra in list
            .iter()
            .filter(|d| !spec.iter().any(|(n, _)| *n == d.name))
        {
            problems.push(TensorMismatch {
                role,
                name: extra.name.clone(),
                found: Some(extra.describe()),
                expected: None,
            });
        }
    }
    match (window, hidden) {
        (Some(window), Some(hidden)) if problems.is_empty() => Ok(Interface { window, hidden }),
        _ => Err(problems),
    }
}

/// Checks a metadata entry (`window`, `hidden`) against the value the shapes give; an absent
/// entry is fine (a model not made by export.py), an unparsable one is not.
fn check_metadata(
    path: &Path,
    key: &'static str,
    value: Option<String>,
    from_shapes: usize,
) -> Result<(), PolicyError> {
    match value {
        Some(v) if v.trim().parse::<usize>().ok() != Some(from_shapes) => {
            Err(PolicyError::Metadata {
                path: path.to_path_buf(),
                key,
                value: v,
                from_shapes,
            })
        }
        _ => Ok(()),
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

/// One loaded policy model, shared by all sessions of the process.
///
/// Exists so that the model is loaded and checked once (at startup, with clear errors) and
/// then serves every fleet: it is `Send + Sync` (share it in an `Arc`), and
/// [`infer`](Self::infer) runs one batch under a mutex held only for that run.
pub struct PolicyModel {
    path: PathBuf,
    window: usize,
    hidden: usize,
    session: Mutex<Session>,
}

impl fmt::Debug for PolicyModel {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.debug_struct("PolicyModel")
            .field("path", &self.path)
            .field("window", &self.window)
            .field("hidden", &self.hidden)
            .finish_non_exhaustive()
    }
}

impl PolicyModel {
    /// Loads and checks an exported policy model.
    ///
    /// In order: the model file must exist and be readable; ONNX Runtime is initialised (first
    /// load of the process) from `opts.ort_library` or `ORT_DYLIB_PATH`; ONNX Runtime must
    /// accept the file; its inputs and outputs must be the policy's (see the module docs), W
    /// and H are read from the shapes, and the `window` / `hidden` metadata, when present,
    /// must agree with them.
    pub fn load(model: &Path, opts: &LoadOptions) -> Result<PolicyModel, PolicyError> {
        let path = model.to_path_buf();
        match std::fs::metadata(model) {
            Err(e) if e.kind() == io::ErrorKind::NotFound => {
                return Err(PolicyError::ModelNotFound { path })
            }
            Err(source) => return Err(PolicyError::ModelUnreadable { path, source }),
            Ok(m) if !m.is_file() => {
                return Err(PolicyError::ModelUnreadable {
                    path,
                    source: io::Error::other("not a regular file"),
                })
            }
            Ok(_) => {}
        }
        if let Err(source) = File::open(model) {
            return Err(PolicyError::ModelUnreadable { path, source });
        }

        let library = opts.ort_library.clone().or_else(|| {
            std::env::var_os(ORT_DYLIB_ENV)
                .filter(|v| !v.is_empty())
                .map(PathBuf::from)
        });
        let rt = runtime(library.as_deref())?;

        let setup = |e: ort::Error| PolicyError::Runtime {
            reason: format!("session options for {}: {e}", model.display()),
        };
        let mut builder = Session::builder(&rt.env)
            .map_err(setup)?
            .with_intra_threads(opts.intra_threads)
            .map_err(|e| setup(e.into()))?;
        let session = builder
            .commit_from_file(model)
            .map_err(|e| PolicyError::InvalidModel {
                path: path.clone(),
                reason: e.to_string(),
            })?;

        let inputs: Vec<TensorDesc> = session
            .inputs()
            .iter()
            .map(TensorDesc::from_outlet)
            .collect();
        let outputs: Vec<TensorDesc> = session
            .outputs()
            .iter()
            .map(TensorDesc::from_outlet)
            .collect();
        let Interface { window, hidden } =
            check_interface(&inputs, &outputs).map_err(|problems| PolicyError::Interface {
                path: path.clone(),
                problems,
            })?;
        {
            let meta = session.metadata().map_err(|e| PolicyError::InvalidModel {
                path: path.clone(),
                reason: format!("cannot read metadata: {e}"),
            })?;
            check_metadata(&path, "window", meta.custom("window"), window)?;
            check_metadata(&path, "hidden", meta.custom("hidden"), hidden)?;
        }

        Ok(PolicyModel {
            path,
            window,
            hidden,
            session: Mutex::new(session),
        })
    }

    /// The observation window W (odd): `obs` is `[batch, 3, W, W]`.
    pub fn window(&self) -> usize {
        self.window
    }

    /// The recurrent state size H: `hidden` and `hidden_out` are `[batch, H]`.
    pub fn hidden(&self) -> usize {
        self.hidden
    }

    /// The model file this was loaded from.
    pub fn path(&self) -> &Path {
        &self.path
    }

    /// Runs one step for `batch` agents.
    ///
    /// `obs` is `batch * 3 * W * W`, `scalars` `batch * 4`, `hidden` `batch * H` values, all
    /// row-major (row `i` is agent `i`); a length that does not fit is an error. `out` is
    /// cleared and refilled with `batch` rows (kept empty on error). `batch == 0` returns empty
    /// outputs without calling ONNX Runtime.
    pub fn infer(
        &self,
        batch: usize,
        obs: &[f32],
        scalars: &[f32],
        hidden: &[f32],
        out: &mut Inference,
    ) -> Result<(), PolicyError> {
        let (w, h) = (self.window, self.hidden);
        out.clear();
        check_len("obs", batch, CHANNELS * w * w, obs.len(), || {
            format!("[{batch}, {CHANNELS}, {w}, {w}]")
        })?;
        check_len("scalars", batch, SCALARS, scalars.len(), || {
            format!("[{batch}, {SCALARS}]")
        })?;
        check_len("hidden", batch, h, hidden.len(), || {
            format!("[{batch}, {h}]")
        })?;
        if batch == 0 {
            return Ok(());
        }
        let result = self.run(batch, obs, scalars, hidden, out);
        if result.is_err() {
            out.clear();
        }
        result
    }

    fn run(
        &self,
        batch: usize,
        obs: &[f32],
        scalars: &[f32],
        hidden: &[f32],
        out: &mut Inference,
    ) -> Result<(), PolicyError> {
        let (w, h) = (self.window, self.hidden);
        let fail = |reason: String| PolicyError::Inference {
            path: self.path.clone(),
            reason,
        };
        let tensor = |name: &str, e: ort::Error| fail(format!("input `{name}`: {e}"));
        let obs = TensorRef::from_array_view(([batch, CHANNELS, w, w], obs))
            .map_err(|e| tensor("obs", e))?;
        let scalars = TensorRef::from_array_view(([batch, SCALARS], scalars))
            .map_err(|e| tensor("scalars", e))?;
        let hidden =
            TensorRef::from_array_view(([batch, h], hidden)).map_err(|e| tensor("hidden", e))?;

        let mut session = self.session.lock().unwrap_or_else(PoisonError::into_inner);
        let outputs = session
            .run(ort::inputs!["obs" => obs, "scalars" => scalars, "hidden" => hidden])
            .map_err(|e| fail(e.to_string()))?;
        copy_output(&outputs, "logits", [batch, ACTIONS], &mut out.logits).map_err(fail)?;
        copy_output(&outputs, "value", [batch, 1], &mut out.value).map_err(fail)?;
        copy_output(&outputs, "hidden_out", [batch, h], &mut out.hidden).map_err(fail)?;
        Ok(())
    }
}

/// Appends output `name` to `dst` after checking that it is float32 of shape `shape`.
fn copy_output(
    outputs: &SessionOutputs<'_>,
    name: &str,
    shape: [usize; 2],
    dst: &mut Vec<f32>,
) -> Result<(), String> {
    let value = outputs
        .get(name)
        .ok_or_else(|| format!("no output `{name}`"))?;
    let (found, data) = value
        .try_extract_tensor::<f32>()
        .map_err(|e| format!("output `{name}`: {e}"))?;
    if found.len() != 2 || found[0] != shape[0] as i64 || found[1] != shape[1] as i64 {
        return Err(format!(
            "output `{name}` has shape {found}, expected [{}, {}]",
            shape[0], shape[1]
        ));
    }
    dst.extend_from_slice(data);
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn t(name: &str, dims: &[i64]) -> TensorDesc {
        TensorDesc {
            name: name.to_string(),
            ty: "float32".to_string(),
            dims: Some(
                dims.iter()
                    .map(|&d| {
                        if d < 0 {
                            Dim::Dynamic("batch".to_string())
                        } else {
                            Dim::Fixed(d)
                        }
                    })
                    .collect(),
            ),
        }
    }

    fn good(w: i64, h: i64) -> (Vec<TensorDesc>, Vec<TensorDesc>) {
        (
            vec![
                t("obs", &[-1, 3, w, w]),
                t("scalars", &[-1, 4]),
                t("hidden", &[-1, h]),
            ],
            vec![
                t("logits", &[-1, 5]),
                t("value", &[-1, 1]),
                t("hidden_out", &[-1, h]),
            ],
        )
    }

    fn problems(inputs: &[TensorDesc], outputs: &[TensorDesc]) -> Vec<String> {
        check_interface(inputs, outputs)
            .expect_err("interface should be rejected")
            .iter()
            .map(ToString::to_string)
            .collect()
    }

    #[test]
    fn policy_model_is_send_and_sync() {
        fn assert_send_sync<T: Send + Sync>() {}
        assert_send_sync::<PolicyModel>();
        assert_send_sync::<PolicyError>();
    }

    #[test]
    fn accepts_the_exported_interface_and_reads_w_and_h() {
        let (i, o) = good(15, 128);
        assert_eq!(
            check_interface(&i, &o),
            Ok(Interface {
                window: 15,
                hidden: 128
            })
        );
        let (i, o) = good(11, 16);
        assert_eq!(
            check_interface(&i, &o),
            Ok(Interface {
                window: 11,
                hidden: 16
            })
        );
    }

    #[test]
    fn accepts_any_order_and_unnamed_batch() {
        let (mut i, mut o) = good(7, 8);
        i.reverse();
        o.rotate_left(1);
        i[0].dims.as_mut().unwrap()[0] = Dim::Dynamic(String::new());
        assert_eq!(
            check_interface(&i, &o),
            Ok(Interface {
                window: 7,
                hidden: 8
            })
        );
    }

    #[test]
    fn reports_wrong_channels_and_scalars_with_expected_shapes() {
        let (mut i, o) = good(11, 16);
        i[0] = t("obs", &[-1, 4, 11, 11]);
        i[1] = t("scalars", &[-1, 3]);
        assert_eq!(
            problems(&i, &o),
            [
                "input `obs`: found float32 [batch, 4, 11, 11], expected float32 [batch, 3, 11, 11]",
                "input `scalars`: found float32 [batch, 3], expected float32 [batch, 4]",
            ]
        );
    }

    #[test]
    fn rejects_even_or_non_square_or_dynamic_window() {
        for dims in [[-1, 3, 10, 10], [-1, 3, 11, 13], [-1, 3, -1, -1]] {
            let (mut i, o) = good(11, 16);
            i[0] = t("obs", &dims);
            let p = problems(&i, &o);
            assert_eq!(p.len(), 1, "{p:?}");
            assert!(p[0].starts_with("input `obs`"), "{p:?}");
            assert!(
                p[0].ends_with("expected float32 [batch, 3, W, W] (W odd)"),
                "{p:?}"
            );
        }
    }

    #[test]
    fn rejects_a_fixed_batch() {
        // The exporter silently fixes the batch when traced with 1 row: such a model must not
        // load, since a fleet runs with any batch.
        let (mut i, o) = good(11, 16);
        i[2] = t("hidden", &[1, 16]);
        assert_eq!(
            problems(&i, &o),
            ["input `hidden`: found float32 [1, 16], expected float32 [batch, 16]"]
        );
    }

    #[test]
    fn hidden_out_must_match_hidden() {
        let (i, mut o) = good(11, 16);
        o[2] = t("hidden_out", &[-1, 32]);
        assert_eq!(
            problems(&i, &o),
            ["output `hidden_out`: found float32 [batch, 32], expected float32 [batch, 16]"]
        );
    }

    #[test]
    fn reports_missing_extra_and_wrongly_typed_tensors() {
        let (mut i, mut o) = good(11, 16);
        i.push(t("mask", &[-1, 5]));
        o.retain(|d| d.name != "value");
        o[0].ty = "float16".to_string();
        assert_eq!(
            problems(&i, &o),
            [
                "input `mask`: found float32 [batch, 5], expected no such input",
                "output `logits`: found float16 [batch, 5], expected float32 [batch, 5]",
                "output `value`: missing, expected float32 [batch, 1]",
            ]
        );
    }

    #[test]
    fn rejects_non_tensors() {
        let (i, mut o) = good(11, 16);
        o[1] = TensorDesc {
            name: "value".into(),
            ty: "Sequence<Tensor<f32>(batch)>".into(),
            dims: None,
        };
        assert_eq!(
            problems(&i, &o),
            ["output `value`: found Sequence<Tensor<f32>(batch)> (not a tensor), expected float32 [batch, 1]"]
        );
    }

    #[test]
    fn all_missing_gives_one_problem_per_tensor() {
        let p = problems(&[], &[]);
        assert_eq!(p.len(), 6, "{p:?}");
        assert_eq!(
            p[0],
            "input `obs`: missing, expected float32 [batch, 3, W, W] (W odd)"
        );
        assert_eq!(p[2], "input `hidden`: missing, expected float32 [batch, H]");
    }

    #[test]
    fn interface_error_names_file_and_every_problem() {
        let (mut i, o) = good(11, 16);
        i[1] = t("scalars", &[-1, 3]);
        let err = PolicyError::Interface {
            path: "models/x.onnx".into(),
            problems: check_interface(&i, &o).unwrap_err(),
        };
        let msg = err.to_string();
        assert!(
            msg.starts_with("policy model models/x.onnx does not have"),
            "{msg}"
        );
        assert!(
            msg.ends_with("input `scalars`: found float32 [batch, 3], expected float32 [batch, 4]"),
            "{msg}"
        );
    }

    #[test]
    fn metadata_must_agree_when_present() {
        let p = Path::new("m.onnx");
        assert!(check_metadata(p, "window", None, 11).is_ok());
        assert!(check_metadata(p, "window", Some("11".into()), 11).is_ok());
        assert!(check_metadata(p, "window", Some(" 11\n".into()), 11).is_ok());
        let err = check_metadata(p, "window", Some("15".into()), 11).unwrap_err();
        assert_eq!(
            err.to_string(),
            "policy model m.onnx: metadata window = \"15\" disagrees with the tensor shapes, which give window = 11"
        );
        assert!(check_metadata(p, "hidden", Some("sixteen".into()), 16).is_err());
    }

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
    fn missing_library_is_reported_before_init() {
        let err = runtime(Some(Path::new("/nonexistent/libonnxruntime.so"))).unwrap_err();
        assert!(matches!(err, PolicyError::LibraryMissing { .. }), "{err:?}");
        let msg = err.to_string();
        assert!(msg.contains("/nonexistent/libonnxruntime.so"), "{msg}");
        assert!(msg.contains("bash scripts/setup.sh"), "{msg}");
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

    #[test]
    fn describe_prints_dynamic_dims_by_name() {
        let mut d = t("obs", &[-1, 3, 11, 11]);
        d.dims.as_mut().unwrap()[0] = Dim::Dynamic(String::new());
        assert_eq!(d.describe(), "float32 [?, 3, 11, 11]");
        assert_eq!(t("x", &[-1, 2]).describe(), "float32 [batch, 2]");
    }
}

//! ONNX Runtime inference for the learned policy: [`PolicyModel`], the
//! [`PolicyNet`](super::PolicyNet) that serves the shipped model.
//!
//! The policy is the model `training/chs_train/export.py` writes: one step of the recurrent
//! policy for a batch of agents,
//!
//! ```text
//! inputs   obs     float32 [batch, 3, W, W]   (W odd; the encoding of `learned::encode`)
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
//! access (some of its internals are not thread safe), so the model holds a pool of ONNX
//! Runtime sessions ([`LoadOptions::sessions`], one per core by default), each behind its own
//! mutex held only for the duration of one run: fleets stepping on different cores infer in
//! parallel instead of queueing for one session. Callers batch all their agents into one
//! call instead of running them one by one.

use std::fmt;
use std::fs::File;
use std::io;
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicUsize, Ordering};
use std::sync::{Mutex, MutexGuard, OnceLock, PoisonError};

use ort::environment::Environment;
use ort::session::{Session, SessionOutputs};
use ort::value::{Outlet, TensorRef, ValueType};

use super::encode::{CHANNELS, SCALARS};
use super::error::PolicyError;
use super::interface::{check_interface, check_metadata, Dim, Interface, TensorDesc};
use super::net::{Inference, PolicyNet, ACTIONS};

/// The environment variable naming the ONNX Runtime library when [`LoadOptions::ort_library`]
/// is `None` (the same variable `ort` itself reads; `.cargo/config.toml` sets it for
/// `cargo run` / `cargo test`).
pub const ORT_DYLIB_ENV: &str = "ORT_DYLIB_PATH";

/// The policy the service and `chs bench` load unless told otherwise (`--model`,
/// `CHS_MODEL`), relative to the repository root: the int8 copy of `models/epom.onnx` (its
/// GRU lowered to matrix products, the projection and GRU weights int8; `models/README.md`).
/// `models/epom.onnx` is the float32 export it was made from.
pub const SHIPPED_MODEL: &str = "models/epom-int8.onnx";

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
    /// ONNX Runtime sessions in the pool: how many inferences can run at once. Default: one
    /// per core ([`std::thread::available_parallelism`]); 0 is taken as 1. Each holds its own
    /// copy of the weights (the shipped model: well under 1 MB).
    pub sessions: usize,
}

impl Default for LoadOptions {
    fn default() -> Self {
        LoadOptions {
            ort_library: None,
            intra_threads: 1,
            sessions: cores(),
        }
    }
}

/// The cores this process may use (1 when unknown).
fn cores() -> usize {
    std::thread::available_parallelism().map_or(1, |n| n.get())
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

/// A model input or output as the interface check sees it.
fn describe_outlet(outlet: &Outlet) -> TensorDesc {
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

/// One loaded policy model, shared by all sessions of the process.
///
/// Exists so that the model is loaded and checked once (at startup, with clear errors) and
/// then serves every fleet: it is `Send + Sync` (share it in an `Arc`), and
/// [`infer`](Self::infer) runs one batch on a free session of its pool.
pub struct PolicyModel {
    path: PathBuf,
    window: usize,
    hidden: usize,
    pool: Vec<Mutex<Session>>,
    /// Where the next run starts looking for a free session.
    next: AtomicUsize,
}

impl fmt::Debug for PolicyModel {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.debug_struct("PolicyModel")
            .field("path", &self.path)
            .field("window", &self.window)
            .field("hidden", &self.hidden)
            .field("sessions", &self.pool.len())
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
        let open = || -> Result<Session, PolicyError> {
            let mut builder = Session::builder(&rt.env)
                .map_err(setup)?
                .with_intra_threads(opts.intra_threads)
                .map_err(|e| setup(e.into()))?;
            builder
                .commit_from_file(model)
                .map_err(|e| PolicyError::InvalidModel {
                    path: path.clone(),
                    reason: e.to_string(),
                })
        };
        let session = open()?;

        let inputs: Vec<TensorDesc> = session.inputs().iter().map(describe_outlet).collect();
        let outputs: Vec<TensorDesc> = session.outputs().iter().map(describe_outlet).collect();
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

        // The first session was checked; the others are the same file.
        let mut pool = vec![Mutex::new(session)];
        for _ in 1..opts.sessions.max(1) {
            pool.push(Mutex::new(open()?));
        }
        Ok(PolicyModel {
            path,
            window,
            hidden,
            pool,
            next: AtomicUsize::new(0),
        })
    }

    /// How many inferences can run at once.
    pub fn sessions(&self) -> usize {
        self.pool.len()
    }

    /// A free session of the pool, or (all busy) the next one in turn, waited for.
    fn session(&self) -> MutexGuard<'_, Session> {
        let n = self.pool.len();
        let start = self.next.fetch_add(1, Ordering::Relaxed);
        for k in 0..n {
            if let Ok(s) = self.pool[(start + k) % n].try_lock() {
                return s;
            }
        }
        self.pool[start % n]
            .lock()
            .unwrap_or_else(PoisonError::into_inner)
    }

    /// The model file this was loaded from.
    pub fn path(&self) -> &Path {
        &self.path
    }
}

/// [`PolicyNet`] on ONNX Runtime: one session of the pool is locked for the duration of one
/// run.
impl PolicyNet for PolicyModel {
    fn window(&self) -> usize {
        self.window
    }

    fn hidden(&self) -> usize {
        self.hidden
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
        let unreadable = |e: OutputError| fail(e.into());
        let tensor = |name: &str, e: ort::Error| fail(format!("input `{name}`: {e}"));
        let obs = TensorRef::from_array_view(([batch, CHANNELS, w, w], obs))
            .map_err(|e| tensor("obs", e))?;
        let scalars = TensorRef::from_array_view(([batch, SCALARS], scalars))
            .map_err(|e| tensor("scalars", e))?;
        let hidden =
            TensorRef::from_array_view(([batch, h], hidden)).map_err(|e| tensor("hidden", e))?;

        let mut session = self.session();
        let outputs = session
            .run(ort::inputs!["obs" => obs, "scalars" => scalars, "hidden" => hidden])
            .map_err(|e| fail(e.to_string()))?;
        copy_output(&outputs, "logits", [batch, ACTIONS], &mut out.logits).map_err(unreadable)?;
        copy_output(&outputs, "value", [batch, 1], &mut out.value).map_err(unreadable)?;
        copy_output(&outputs, "hidden_out", [batch, h], &mut out.hidden).map_err(unreadable)?;
        Ok(())
    }
}

/// Why an output could not be read (the reason of a [`PolicyError::Inference`]).
#[derive(Debug, thiserror::Error)]
#[error("{0}")]
struct OutputError(String);

impl From<OutputError> for String {
    fn from(e: OutputError) -> String {
        e.0
    }
}

/// Appends output `name` to `dst` after checking that it is float32 of shape `shape`.
fn copy_output(
    outputs: &SessionOutputs<'_>,
    name: &str,
    shape: [usize; 2],
    dst: &mut Vec<f32>,
) -> Result<(), OutputError> {
    let value = outputs
        .get(name)
        .ok_or_else(|| OutputError(format!("no output `{name}`")))?;
    let (found, data) = value
        .try_extract_tensor::<f32>()
        .map_err(|e| OutputError(format!("output `{name}`: {e}")))?;
    if found.len() != 2 || found[0] != shape[0] as i64 || found[1] != shape[1] as i64 {
        return Err(OutputError(format!(
            "output `{name}` has shape {found}, expected [{}, {}]",
            shape[0], shape[1]
        )));
    }
    dst.extend_from_slice(data);
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    #[test]
    fn policy_model_is_send_and_sync() {
        fn assert_send_sync<T: Send + Sync>() {}
        assert_send_sync::<PolicyModel>();
        assert_send_sync::<PolicyError>();
    }

    #[test]
    fn missing_library_is_reported_before_init() {
        let err = runtime(Some(Path::new("/nonexistent/libonnxruntime.so"))).unwrap_err();
        assert!(matches!(err, PolicyError::LibraryMissing { .. }), "{err:?}");
        let msg = err.to_string();
        assert!(msg.contains("/nonexistent/libonnxruntime.so"), "{msg}");
        assert!(msg.contains("bash scripts/setup.sh"), "{msg}");
    }
}

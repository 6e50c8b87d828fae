//! The learned policy as the commands load it (the ONNX Runtime library found beside the
//! checkout when `ORT_DYLIB_PATH` is not set), and how many worker threads they use.

use chs::learned::onnx::{LoadOptions, PolicyModel};
use std::path::{Path, PathBuf};

/// The ONNX Runtime library: `ORT_DYLIB_PATH` when set, else the copy that
/// `scripts/setup.sh` put in `.ort/lib/` of the current directory, if any.
fn ort_library() -> Option<PathBuf> {
    if std::env::var_os("ORT_DYLIB_PATH").is_some() {
        return None;
    }
    let local = PathBuf::from(".ort/lib/libonnxruntime.so.1.32.0");
    local.exists().then_some(local)
}

/// Loads the learned policy with `intra_threads` ONNX Runtime threads per inference and
/// `sessions` inferences at once (0: one per core).
pub fn load_model(
    path: &Path,
    intra_threads: usize,
    sessions: usize,
) -> Result<PolicyModel, chs::learned::PolicyError> {
    let mut opts = LoadOptions {
        intra_threads,
        ort_library: ort_library(),
        ..LoadOptions::default()
    };
    if sessions > 0 {
        opts.sessions = sessions;
    }
    PolicyModel::load(path, &opts)
}

/// Worker threads: the ones asked for, else all cores.
pub fn threads(asked: Option<usize>) -> usize {
    asked.unwrap_or_else(|| std::thread::available_parallelism().map_or(1, |n| n.get()))
}

//! The learned policy through ONNX Runtime (`chs::policy::onnx`): parity with PyTorch on the
//! exporter's fixture, batching, buffer reuse, sharing across threads, and every load error.
//!
//! Assets are in tests/fixtures/ (see its README.md for the command that regenerates them).
//! ONNX Runtime comes from `ORT_DYLIB_PATH`, which `.cargo/config.toml` sets for `cargo test`
//! (`bash scripts/setup.sh` installs the library).
//!
//! ONNX Runtime can be initialised only once per process, so the errors of a fresh process
//! (no library configured, a file that is not a library, retrying with the right one) are
//! checked in a child process: `fresh_process_library_errors` re-runs this test binary with
//! only `child_fresh_process_library_errors` selected and an environment variable that
//! enables it.

use std::path::{Path, PathBuf};
use std::process::Command;
use std::sync::Arc;

use chs::learned::onnx::{LoadOptions, PolicyModel};
use chs::learned::{Inference, PolicyError, PolicyNet, TensorRole};
use serde_json::Value;

const TOLERANCE: f32 = 1e-5;
const CHILD_ENV: &str = "CHS_ONNX_TEST_CHILD";
const REAL_ORT_ENV: &str = "CHS_ONNX_TEST_REAL_ORT";
const CHILD_MARKER: &str = "CHS-ONNX-CHILD-OK";

fn fixtures() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/fixtures")
}

fn tiny_model_path() -> PathBuf {
    fixtures().join("tiny_policy.onnx")
}

fn load_tiny() -> PolicyModel {
    PolicyModel::load(&tiny_model_path(), &LoadOptions::default())
        .unwrap_or_else(|e| panic!("loading the tiny policy: {e}"))
}

/// A unique path in the temp dir for this test and process, removed when dropped (also when
/// the test fails).
struct TempPath(PathBuf);

impl TempPath {
    fn new(name: &str) -> Self {
        TempPath(std::env::temp_dir().join(format!("chs-onnx-test-{}-{name}", std::process::id())))
    }
}

impl Drop for TempPath {
    fn drop(&mut self) {
        std::fs::remove_file(&self.0).ok();
    }
}

/// One tensor of the fixture: shape and row-major data (exact float32 decimals).
struct FixtureTensor {
    shape: Vec<usize>,
    data: Vec<f32>,
}

impl FixtureTensor {
    fn row(&self, i: usize) -> &[f32] {
        let n: usize = self.shape[1..].iter().product();
        &self.data[i * n..(i + 1) * n]
    }
}

struct Fixture {
    /// The largest difference the fixture allows (its `tolerance`): 1e-5 for a float32
    /// model against PyTorch, looser for the int8 copy.
    tolerance: f32,
    window: usize,
    hidden: usize,
    batch: usize,
    obs: FixtureTensor,
    scalars: FixtureTensor,
    hidden_in: FixtureTensor,
    logits: FixtureTensor,
    value: FixtureTensor,
    hidden_out: FixtureTensor,
}

fn fixture() -> Fixture {
    fixture_at(
        &fixtures().join("tiny_policy_fixture.json"),
        "tiny_policy.onnx",
    )
}

fn fixture_at(path: &Path, model: &str) -> Fixture {
    let text = std::fs::read_to_string(path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
    let doc: Value = serde_json::from_str(&text).unwrap();
    assert_eq!(doc["format"], "chs-epom-fixture");
    assert_eq!(doc["model"], model);
    let tensor = |group: &str, name: &str| {
        let t = &doc[group][name];
        let shape: Vec<usize> = t["shape"]
            .as_array()
            .unwrap_or_else(|| panic!("fixture {group}.{name} has no shape"))
            .iter()
            .map(|d| d.as_u64().unwrap() as usize)
            .collect();
        let data: Vec<f32> = t["data"]
            .as_array()
            .unwrap()
            .iter()
            .map(|x| x.as_f64().unwrap() as f32)
            .collect();
        assert_eq!(
            shape.iter().product::<usize>(),
            data.len(),
            "{group}.{name}"
        );
        FixtureTensor { shape, data }
    };
    let f = Fixture {
        tolerance: doc["tolerance"].as_f64().expect("fixture has a tolerance") as f32,
        window: doc["window"].as_u64().unwrap() as usize,
        hidden: doc["hidden"].as_u64().unwrap() as usize,
        batch: 0,
        obs: tensor("inputs", "obs"),
        scalars: tensor("inputs", "scalars"),
        hidden_in: tensor("inputs", "hidden"),
        logits: tensor("outputs", "logits"),
        value: tensor("outputs", "value"),
        hidden_out: tensor("outputs", "hidden_out"),
    };
    Fixture {
        batch: f.obs.shape[0],
        ..f
    }
}

fn max_abs_diff(a: &[f32], b: &[f32]) -> f32 {
    assert_eq!(a.len(), b.len(), "lengths differ");
    a.iter()
        .zip(b)
        .map(|(x, y)| (x - y).abs())
        // NaN counts as infinitely far, so that it always fails.
        .fold(
            0.0,
            |m, d| if d.is_nan() { f32::INFINITY } else { m.max(d) },
        )
}

fn assert_close(name: &str, got: &[f32], want: &[f32], tol: f32) {
    let d = max_abs_diff(got, want);
    assert!(d <= tol, "{name}: max abs diff {d:e} > {tol:e}");
}

/// The float32 policy replays the fixture its export wrote (PyTorch's outputs) to 1e-5.
#[test]
fn float_model_matches_its_fixture() {
    let (model, fx) = shipped("epom.onnx", &LoadOptions::default());
    assert_eq!((model.window(), model.hidden()), (fx.window, fx.hidden));
    assert_eq!(fx.tolerance, TOLERANCE);
    replays(&model, &fx, &mut Inference::new());
}

/// The int8 copy (`python3 -m chs_train.quantize`) replays the outputs ONNX Runtime gave it
/// in Python, and chooses the float32 model's action on the float fixture's rows.
#[test]
fn int8_model_matches_its_fixture_and_the_float_actions() {
    let (int8, fx) = shipped("epom-int8.onnx", &LoadOptions::default());
    assert_eq!((int8.window(), int8.hidden()), (fx.window, fx.hidden));
    assert!(
        fx.tolerance <= 1e-3,
        "the int8 fixture's tolerance {}",
        fx.tolerance
    );
    replays(&int8, &fx, &mut Inference::new());
    let (_, float_fx) = shipped("epom.onnx", &LoadOptions::default());
    let mut out = Inference::new();
    int8.infer(
        float_fx.batch,
        &float_fx.obs.data,
        &float_fx.scalars.data,
        &float_fx.hidden_in.data,
        &mut out,
    )
    .unwrap();
    let argmax = |l: &[f32]| (0..l.len()).max_by(|&a, &b| l[a].total_cmp(&l[b])).unwrap();
    for r in 0..float_fx.batch {
        assert_eq!(
            argmax(out.logits_of(r)),
            argmax(float_fx.logits.row(r)),
            "row {r}: int8 logits {:?}, float32 {:?}",
            out.logits_of(r),
            float_fx.logits.row(r)
        );
    }
}

/// A shipped policy (`models/<name>`) loaded with `opts`, and the fixture written with it.
fn shipped(name: &str, opts: &LoadOptions) -> (PolicyModel, Fixture) {
    let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("models");
    let stem = name.strip_suffix(".onnx").unwrap();
    let fx = fixture_at(&root.join(format!("{stem}_fixture.json")), name);
    let model = PolicyModel::load(&root.join(name), opts)
        .unwrap_or_else(|e| panic!("loading the shipped policy {name}: {e}"));
    (model, fx)
}

/// Runs the fixture's batch through `model` and checks every output against PyTorch's.
fn replays(model: &PolicyModel, fx: &Fixture, out: &mut Inference) {
    model
        .infer(
            fx.batch,
            &fx.obs.data,
            &fx.scalars.data,
            &fx.hidden_in.data,
            out,
        )
        .unwrap();
    assert_close("logits", &out.logits, &fx.logits.data, fx.tolerance);
    assert_close("value", &out.value, &fx.value.data, fx.tolerance);
    assert_close("hidden_out", &out.hidden, &fx.hidden_out.data, fx.tolerance);
}

/// A pool of sessions gives every thread the fixture's answer, with inferences running at
/// once on several threads (each holds a session of its own while it runs).
#[test]
fn a_pool_of_sessions_answers_every_thread_alike() {
    let (model, fx) = shipped(
        "epom-int8.onnx",
        &LoadOptions {
            sessions: 3,
            ..LoadOptions::default()
        },
    );
    assert_eq!(model.sessions(), 3);
    std::thread::scope(|scope| {
        for _ in 0..4 {
            scope.spawn(|| {
                let mut out = Inference::new();
                for _ in 0..50 {
                    replays(&model, &fx, &mut out);
                }
            });
        }
    });
    let (one, _) = shipped(
        "epom-int8.onnx",
        &LoadOptions {
            sessions: 0,
            ..LoadOptions::default()
        },
    );
    assert_eq!(one.sessions(), 1, "0 sessions is taken as 1");
}

#[test]
fn parity_with_pytorch_fixture() {
    let fx = fixture();
    let model = load_tiny();
    assert_eq!(model.window(), fx.window);
    assert_eq!(model.hidden(), fx.hidden);
    assert_eq!(model.window(), 11);
    assert_eq!(model.hidden(), 16);
    assert_eq!(model.path(), tiny_model_path());
    assert_eq!(fx.obs.shape, [fx.batch, 3, fx.window, fx.window]);
    assert!(fx.batch >= 2, "the fixture should hold several rows");
    // The reference must be informative: outputs that are all the same would hide a model
    // that ignores its inputs.
    assert!(fx
        .logits
        .data
        .iter()
        .any(|&x| (x - fx.logits.data[0]).abs() > 1e-3));

    let mut out = Inference::new();
    model
        .infer(
            fx.batch,
            &fx.obs.data,
            &fx.scalars.data,
            &fx.hidden_in.data,
            &mut out,
        )
        .unwrap();
    assert_eq!(out.batch(), fx.batch);
    assert_close("logits", &out.logits, &fx.logits.data, TOLERANCE);
    assert_close("value", &out.value, &fx.value.data, TOLERANCE);
    assert_close("hidden_out", &out.hidden, &fx.hidden_out.data, TOLERANCE);
    for i in 0..fx.batch {
        assert_eq!(out.logits_of(i), &out.logits[i * 5..i * 5 + 5]);
        assert_close(
            "hidden_of",
            out.hidden_of(i),
            fx.hidden_out.row(i),
            TOLERANCE,
        );
    }
}

#[test]
fn one_row_at_a_time_matches_the_batch() {
    let fx = fixture();
    let model = load_tiny();
    let mut batched = Inference::new();
    model
        .infer(
            fx.batch,
            &fx.obs.data,
            &fx.scalars.data,
            &fx.hidden_in.data,
            &mut batched,
        )
        .unwrap();
    let mut single = Inference::new();
    for i in 0..fx.batch {
        model
            .infer(
                1,
                fx.obs.row(i),
                fx.scalars.row(i),
                fx.hidden_in.row(i),
                &mut single,
            )
            .unwrap();
        assert_eq!(single.batch(), 1);
        assert_close("logits", &single.logits, batched.logits_of(i), 1e-6);
        assert_close("value", &single.value, &batched.value[i..i + 1], 1e-6);
        assert_close("hidden_out", &single.hidden, batched.hidden_of(i), 1e-6);
        assert_close(
            "logits vs PyTorch",
            &single.logits,
            fx.logits.row(i),
            TOLERANCE,
        );
    }
}

#[test]
fn large_batch_matches_the_fixture_rows() {
    // 128 rows cycling through the fixture's rows: every row must give its fixture output.
    let fx = fixture();
    let model = load_tiny();
    let batch = 128;
    let tile = |t: &FixtureTensor| -> Vec<f32> {
        (0..batch)
            .flat_map(|i| t.row(i % fx.batch).to_vec())
            .collect()
    };
    let mut out = Inference::new();
    model
        .infer(
            batch,
            &tile(&fx.obs),
            &tile(&fx.scalars),
            &tile(&fx.hidden_in),
            &mut out,
        )
        .unwrap();
    assert_eq!(out.batch(), batch);
    assert_eq!(out.logits.len(), batch * 5);
    assert_eq!(out.hidden.len(), batch * fx.hidden);
    for i in 0..batch {
        let r = i % fx.batch;
        assert_close("logits", out.logits_of(i), fx.logits.row(r), TOLERANCE);
        assert_close("value", &out.value[i..i + 1], fx.value.row(r), TOLERANCE);
        assert_close(
            "hidden_out",
            out.hidden_of(i),
            fx.hidden_out.row(r),
            TOLERANCE,
        );
    }
}

#[test]
fn hidden_state_is_an_input() {
    // The recurrent state must reach the output: zeroing it changes the logits.
    let fx = fixture();
    let model = load_tiny();
    let mut a = Inference::new();
    let mut b = Inference::new();
    model
        .infer(
            fx.batch,
            &fx.obs.data,
            &fx.scalars.data,
            &fx.hidden_in.data,
            &mut a,
        )
        .unwrap();
    let zeros = vec![0.0; fx.hidden_in.data.len()];
    model
        .infer(fx.batch, &fx.obs.data, &fx.scalars.data, &zeros, &mut b)
        .unwrap();
    assert!(max_abs_diff(&a.logits, &b.logits) > 1e-4);
}

#[test]
fn output_buffers_are_reused() {
    let fx = fixture();
    let model = load_tiny();
    let mut out = Inference::new();
    model
        .infer(
            fx.batch,
            &fx.obs.data,
            &fx.scalars.data,
            &fx.hidden_in.data,
            &mut out,
        )
        .unwrap();
    let first = out.clone();
    let ptrs = (out.logits.as_ptr(), out.value.as_ptr(), out.hidden.as_ptr());
    for _ in 0..3 {
        model
            .infer(
                fx.batch,
                &fx.obs.data,
                &fx.scalars.data,
                &fx.hidden_in.data,
                &mut out,
            )
            .unwrap();
        assert_eq!(out, first, "same inputs, same outputs");
        assert_eq!(
            (out.logits.as_ptr(), out.value.as_ptr(), out.hidden.as_ptr()),
            ptrs,
            "a repeated call must refill the same buffers, not allocate new ones"
        );
    }
    // A smaller batch reuses them too (cleared, not reallocated) and leaves no stale rows.
    model
        .infer(
            1,
            fx.obs.row(0),
            fx.scalars.row(0),
            fx.hidden_in.row(0),
            &mut out,
        )
        .unwrap();
    assert_eq!(out.batch(), 1);
    assert_eq!(out.logits.len(), 5);
    assert_eq!(out.hidden.len(), fx.hidden);
    assert_eq!(out.logits.as_ptr(), ptrs.0);
}

#[test]
fn batch_zero_returns_empty_outputs() {
    let model = load_tiny();
    let mut out = Inference {
        logits: vec![1.0; 10],
        value: vec![1.0; 2],
        hidden: vec![1.0; 32],
    };
    model.infer(0, &[], &[], &[], &mut out).unwrap();
    assert_eq!(out, Inference::new());
    assert_eq!(out.batch(), 0);
    // Buffers that do not fit batch 0 are still an error.
    let err = model.infer(0, &[0.0; 3], &[], &[], &mut out).unwrap_err();
    assert!(
        matches!(err, PolicyError::InputLength { tensor: "obs", .. }),
        "{err}"
    );
}

#[test]
fn wrong_input_lengths_are_errors() {
    let fx = fixture();
    let model = load_tiny();
    let (obs, scalars, hidden) = (&fx.obs.data, &fx.scalars.data, &fx.hidden_in.data);
    let mut out = Inference::new();
    let cases: [(&str, Result<(), PolicyError>); 4] = [
        (
            "obs",
            model.infer(fx.batch, &obs[1..], scalars, hidden, &mut out),
        ),
        (
            "scalars",
            model.infer(fx.batch, obs, &scalars[..4], hidden, &mut out),
        ),
        (
            "hidden",
            model.infer(fx.batch, obs, scalars, &hidden[..16], &mut out),
        ),
        (
            "obs",
            model.infer(fx.batch + 1, obs, scalars, hidden, &mut out),
        ),
    ];
    for (tensor, result) in cases {
        let err = result.expect_err("a wrong length must be an error");
        match &err {
            PolicyError::InputLength { tensor: t, .. } => assert_eq!(*t, tensor, "{err}"),
            other => panic!("expected InputLength for {tensor}, got {other}"),
        }
        assert!(err.to_string().contains(&format!("`{tensor}`")), "{err}");
        assert_eq!(out, Inference::new(), "outputs are left empty on error");
    }
    let err = model
        .infer(2, &obs[..363 * 2], &scalars[..8], &hidden[..31], &mut out)
        .unwrap_err();
    assert_eq!(
        err.to_string(),
        "policy input `hidden` has 31 values, expected 32 = batch 2 x 16 (shape [2, 16])"
    );
}

#[test]
fn one_model_serves_many_threads() {
    let fx = Arc::new(fixture());
    let model = Arc::new(load_tiny());
    let mut reference = Inference::new();
    model
        .infer(
            fx.batch,
            &fx.obs.data,
            &fx.scalars.data,
            &fx.hidden_in.data,
            &mut reference,
        )
        .unwrap();
    let threads: Vec<_> = (0..4)
        .map(|_| {
            let (fx, model) = (Arc::clone(&fx), Arc::clone(&model));
            std::thread::spawn(move || {
                let mut out = Inference::new();
                for _ in 0..20 {
                    model
                        .infer(
                            fx.batch,
                            &fx.obs.data,
                            &fx.scalars.data,
                            &fx.hidden_in.data,
                            &mut out,
                        )
                        .unwrap();
                }
                out
            })
        })
        .collect();
    for t in threads {
        assert_eq!(t.join().unwrap(), reference);
    }
}

#[test]
fn missing_model_file_names_the_path() {
    let path = fixtures().join("no_such_model.onnx");
    let err = PolicyModel::load(&path, &LoadOptions::default()).unwrap_err();
    assert!(matches!(err, PolicyError::ModelNotFound { .. }), "{err:?}");
    assert!(
        err.to_string().contains(&path.display().to_string()),
        "{err}"
    );
}

#[test]
fn directory_as_model_is_unreadable() {
    let err = PolicyModel::load(&fixtures(), &LoadOptions::default()).unwrap_err();
    assert!(
        matches!(err, PolicyError::ModelUnreadable { .. }),
        "{err:?}"
    );
    assert!(
        err.to_string().contains(&fixtures().display().to_string()),
        "{err}"
    );
}

#[test]
fn corrupt_model_file_names_the_file() {
    let temp = TempPath::new("corrupt.onnx");
    let path = &temp.0;
    // A few arbitrary bytes, then a truncated copy of the real model: neither is an ONNX model.
    let real = std::fs::read(tiny_model_path()).unwrap();
    for (i, bytes) in [
        vec![0x13, 0x37, 0xde, 0xad, 0xbe, 0xef, 0xff, 0x00, 0x42],
        real[..real.len() / 2].to_vec(),
    ]
    .into_iter()
    .enumerate()
    {
        std::fs::write(path, &bytes).unwrap();
        let result = PolicyModel::load(path, &LoadOptions::default());
        let err = result.expect_err("a corrupt file must not load");
        assert!(
            matches!(err, PolicyError::InvalidModel { .. }),
            "case {i}: {err:?}"
        );
        let msg = err.to_string();
        assert!(msg.contains(&path.display().to_string()), "{msg}");
        assert!(msg.contains("not a valid ONNX model"), "{msg}");
    }
}

#[test]
fn wrong_shapes_name_each_tensor_and_the_expected_shape() {
    let path = fixtures().join("wrong_shapes.onnx");
    let err = PolicyModel::load(&path, &LoadOptions::default()).unwrap_err();
    let PolicyError::Interface { path: p, problems } = &err else {
        panic!("expected an interface error, got {err}");
    };
    assert_eq!(p, &path);
    let names: Vec<(&str, TensorRole)> =
        problems.iter().map(|m| (m.name.as_str(), m.role)).collect();
    assert_eq!(
        names,
        [("obs", TensorRole::Input), ("scalars", TensorRole::Input)]
    );
    assert_eq!(
        problems[0].found.as_deref(),
        Some("float32 [batch, 4, 11, 11]")
    );
    assert_eq!(
        problems[0].expected.as_deref(),
        Some("float32 [batch, 3, 11, 11]")
    );
    assert_eq!(problems[1].found.as_deref(), Some("float32 [batch, 3]"));
    assert_eq!(problems[1].expected.as_deref(), Some("float32 [batch, 4]"));
    let msg = err.to_string();
    assert!(msg.contains(&path.display().to_string()), "{msg}");
    assert!(
        msg.contains(
            "input `obs`: found float32 [batch, 4, 11, 11], expected float32 [batch, 3, 11, 11]"
        ),
        "{msg}"
    );
    assert!(
        msg.contains("input `scalars`: found float32 [batch, 3], expected float32 [batch, 4]"),
        "{msg}"
    );
}

#[test]
fn metadata_disagreeing_with_shapes_is_an_error() {
    let path = fixtures().join("wrong_metadata.onnx");
    let err = PolicyModel::load(&path, &LoadOptions::default()).unwrap_err();
    assert!(
        matches!(
            &err,
            PolicyError::Metadata {
                key: "window",
                from_shapes: 11,
                ..
            }
        ),
        "{err:?}"
    );
    assert!(
        err.to_string().contains(&path.display().to_string()),
        "{err}"
    );
}

#[test]
fn missing_library_path_is_an_error() {
    // Checked before ONNX Runtime is touched, so it holds whether or not another test of this
    // process has initialised it already.
    let lib = Path::new("/nonexistent/chs/libonnxruntime.so.1.32.0");
    let opts = LoadOptions {
        ort_library: Some(lib.to_path_buf()),
        ..LoadOptions::default()
    };
    let err = PolicyModel::load(&tiny_model_path(), &opts).unwrap_err();
    assert!(matches!(err, PolicyError::LibraryMissing { .. }), "{err:?}");
    let msg = err.to_string();
    assert!(msg.contains(&lib.display().to_string()), "{msg}");
    assert!(msg.contains("bash scripts/setup.sh"), "{msg}");
}

#[test]
fn second_library_in_one_process_is_an_error() {
    let _ = load_tiny(); // ONNX Runtime is now initialised from ORT_DYLIB_PATH.
    let other = fixtures().join("tiny_policy.json"); // exists, and is not that library
    let opts = LoadOptions {
        ort_library: Some(other.clone()),
        ..LoadOptions::default()
    };
    let err = PolicyModel::load(&tiny_model_path(), &opts).unwrap_err();
    let PolicyError::LibraryConflict { loaded, requested } = &err else {
        panic!("expected a library conflict, got {err}");
    };
    assert_eq!(requested, &std::fs::canonicalize(&other).unwrap());
    let configured = std::env::var_os("ORT_DYLIB_PATH").expect("cargo test sets ORT_DYLIB_PATH");
    assert_eq!(loaded, &std::fs::canonicalize(configured).unwrap());
    let msg = err.to_string();
    assert!(msg.contains(&loaded.display().to_string()), "{msg}");
    assert!(msg.contains(&requested.display().to_string()), "{msg}");
    // The same library, named explicitly, is fine.
    let same = LoadOptions {
        ort_library: Some(loaded.clone()),
        ..LoadOptions::default()
    };
    PolicyModel::load(&tiny_model_path(), &same).unwrap();
}

/// Runs `child_fresh_process_library_errors` in a fresh process of this test binary, where
/// ONNX Runtime has not been initialised yet, without `ORT_DYLIB_PATH`.
#[test]
fn fresh_process_library_errors() {
    let real = std::env::var_os("ORT_DYLIB_PATH").expect("cargo test sets ORT_DYLIB_PATH");
    let output = Command::new(std::env::current_exe().unwrap())
        .args([
            "--exact",
            "child_fresh_process_library_errors",
            "--nocapture",
            "--test-threads=1",
        ])
        .env(CHILD_ENV, "1")
        .env(REAL_ORT_ENV, real)
        .env_remove("ORT_DYLIB_PATH")
        .output()
        .unwrap();
    let stdout = String::from_utf8_lossy(&output.stdout);
    let stderr = String::from_utf8_lossy(&output.stderr);
    assert!(
        output.status.success() && stdout.contains(CHILD_MARKER) && stdout.contains("1 passed"),
        "child process failed ({}):\n--- stdout\n{stdout}\n--- stderr\n{stderr}",
        output.status
    );
}

/// The body of `fresh_process_library_errors`; does nothing unless that test started this
/// process (ONNX Runtime is per process, so it can only run in a fresh one).
#[test]
fn child_fresh_process_library_errors() {
    if std::env::var_os(CHILD_ENV).is_none() {
        return;
    }
    let real = PathBuf::from(std::env::var_os(REAL_ORT_ENV).expect("parent passes the library"));
    assert!(std::env::var_os("ORT_DYLIB_PATH").is_none());
    let model = tiny_model_path();
    let with = |lib: Option<&Path>| LoadOptions {
        ort_library: lib.map(Path::to_path_buf),
        ..LoadOptions::default()
    };

    // 1. Nothing configured.
    let err = PolicyModel::load(&model, &with(None)).unwrap_err();
    assert!(matches!(err, PolicyError::LibraryNotConfigured), "{err:?}");
    assert!(err.to_string().contains("bash scripts/setup.sh"), "{err}");

    // 2. A file that exists but is not a shared library: an error from ort::init_from, not a
    //    panic, naming the file.
    let temp = TempPath::new("libonnxruntime.so");
    let fake = &temp.0;
    std::fs::write(fake, b"not an ELF file").unwrap();
    let fake_canonical = std::fs::canonicalize(fake).unwrap().display().to_string();
    let result = PolicyModel::load(&model, &with(Some(fake)));
    let err = result.expect_err("a fake library must not load");
    assert!(
        matches!(err, PolicyError::LibraryUnloadable { .. }),
        "{err:?}"
    );
    let msg = err.to_string();
    eprintln!("child: {msg}");
    assert!(msg.contains(&fake_canonical), "{msg}");
    assert!(msg.contains("bash scripts/setup.sh"), "{msg}");

    // 3. A failed initialisation can be retried with the right library.
    let loaded = PolicyModel::load(&model, &with(Some(&real))).unwrap();
    assert_eq!(loaded.window(), 11);
    // ...after which no library configured means "the one already loaded".
    PolicyModel::load(&model, &with(None)).unwrap();

    // 4. Another library after that is a conflict naming both.
    let err = PolicyModel::load(&model, &with(Some(fake))).unwrap_err();
    assert!(
        matches!(err, PolicyError::LibraryConflict { .. }),
        "{err:?}"
    );
    let msg = err.to_string();
    assert!(
        msg.contains(&std::fs::canonicalize(&real).unwrap().display().to_string()),
        "{msg}"
    );
    assert!(msg.contains(&fake_canonical), "{msg}");
    eprintln!("child: {msg}");
    println!("{CHILD_MARKER}");
}

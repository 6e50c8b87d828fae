"""Export a trained policy to ONNX, prove ONNX Runtime agrees with PyTorch, write a Rust fixture.

The exported graph is `EpomPolicy.forward`, one step for a batch of agents:
    inputs  obs [B,3,W,W] f32, scalars [B,4] f32, hidden [B,H] f32
    outputs logits [B,5] f32, value [B,1] f32, hidden_out [B,H] f32
with B dynamic. The example batch used for tracing has 2 rows: tracing with 1 row lets the
exporter specialise the batch dimension to the constant 1 without any error.

The export fails loudly (non-zero exit) unless ONNX Runtime's outputs match PyTorch's to
--tolerance (max abs difference) at batch sizes 1, 3 and 17. The same metadata dict is put
into the model's metadata_props and written beside it as <model>.json, so the Rust loader can
check window and hidden size against its own configuration before it runs anything.
"""

from __future__ import annotations

import argparse
import copy
import json
import logging
import warnings
from pathlib import Path

import numpy as np
import onnx
import onnxruntime as ort
import torch

from .inputs import INPUT_NAMES, OUTPUT_NAMES, random_obs, step_inputs, write_fixture_doc
from .model import NUM_ACTIONS, NUM_SCALARS, OBS_CHANNELS, EpomPolicy, PolicyConfig

OPSET = 18
PARITY_BATCHES = (1, 3, 17)
TRACE_BATCH = 2
MAX_BATCH = 1 << 16
MODELS_DIR = Path(__file__).resolve().parents[2] / "models"  # <repo>/models, whatever the cwd


def load_policy(checkpoint: str | Path) -> tuple[EpomPolicy, dict]:
    """Rebuild the policy from a train.py checkpoint, in float32 eval mode."""
    ckpt = torch.load(checkpoint, map_location="cpu", weights_only=True)
    model = EpomPolicy(PolicyConfig(**ckpt["config"]))
    model.load_state_dict(ckpt["model"])
    return model.eval(), ckpt


def random_inputs(config: PolicyConfig, batch: int, seed: int) -> dict[str, np.ndarray]:
    """Seeded single-step inputs: realistic obs, scalars and hidden uniform in [-1, 1]."""
    return step_inputs(np.random.default_rng(seed), batch, config.window, config.hidden)


@torch.no_grad()
def torch_outputs(model: EpomPolicy, inputs: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
    outs = model(*(torch.from_numpy(inputs[name]) for name in INPUT_NAMES))
    return {name: t.numpy() for name, t in zip(OUTPUT_NAMES, outs)}


def export_onnx(model: EpomPolicy, path: Path) -> None:
    """Dynamo export with a dynamic batch dimension, everything in one file."""
    example = random_inputs(model.config, TRACE_BATCH, seed=0)
    batch = torch.export.Dim("batch", min=1, max=MAX_BATCH)
    torch.onnx.export(
        model,
        tuple(torch.from_numpy(example[name]) for name in INPUT_NAMES),
        str(path),
        dynamo=True,
        opset_version=OPSET,
        external_data=False,
        input_names=INPUT_NAMES,
        output_names=OUTPUT_NAMES,
        dynamic_shapes={name: {0: batch} for name in INPUT_NAMES},
        verbose=False,
    )


def add_metadata(path: Path, meta: dict) -> None:
    """Store meta in metadata_props: strings as they are, everything else as JSON text."""
    proto = onnx.load(str(path))
    onnx.helper.set_model_props(
        proto, {k: v if isinstance(v, str) else json.dumps(v) for k, v in meta.items()}
    )
    onnx.checker.check_model(proto, full_check=True)
    onnx.save(proto, str(path))


def float64_error(model: EpomPolicy, inputs: dict[str, np.ndarray]) -> float:
    """Max abs difference of PyTorch float32 from a float64 copy: the rounding noise floor."""
    want = torch_outputs(model, inputs)
    with torch.no_grad():
        exact = copy.deepcopy(model).double()(*(torch.from_numpy(inputs[n]).double() for n in INPUT_NAMES))
    return max(float(np.max(np.abs(want[n] - e.numpy()))) for n, e in zip(OUTPUT_NAMES, exact))


def finite_or_none(x):
    """A float for the JSON metadata, None for missing or NaN (NaN is not valid JSON)."""
    return None if x is None or not np.isfinite(x) else float(x)


def max_abs_diff(a: np.ndarray, b: np.ndarray) -> float:
    """Max abs difference, with NaN counted as infinitely far so that it always fails."""
    return float(np.nan_to_num(np.max(np.abs(a - b)), nan=np.inf))


def open_session(path: Path, level: ort.GraphOptimizationLevel) -> ort.InferenceSession:
    options = ort.SessionOptions()
    options.graph_optimization_level = level
    return ort.InferenceSession(str(path), options, providers=["CPUExecutionProvider"])


def check_parity(model: EpomPolicy, path: Path, tolerance: float, seed: int) -> float:
    """Max abs difference ORT vs PyTorch over all outputs and PARITY_BATCHES; exits if too big.

    Checked with ONNX Runtime's graph optimisations both fully on (its default, and what the
    Rust side gets unless it says otherwise) and off, since fused kernels round differently.
    """
    worst, worst_inputs = 0.0, None
    for level in (ort.GraphOptimizationLevel.ORT_ENABLE_ALL, ort.GraphOptimizationLevel.ORT_DISABLE_ALL):
        session = open_session(path, level)
        names = ([i.name for i in session.get_inputs()], [o.name for o in session.get_outputs()])
        if names != (INPUT_NAMES, OUTPUT_NAMES):
            raise SystemExit(f"export: ONNX names {names}, want {(INPUT_NAMES, OUTPUT_NAMES)}")
        for batch in PARITY_BATCHES:
            inputs = random_inputs(model.config, batch, seed + batch)
            want = torch_outputs(model, inputs)
            got = dict(zip(OUTPUT_NAMES, session.run(OUTPUT_NAMES, inputs)))
            diffs = []
            for name in OUTPUT_NAMES:
                if got[name].shape != want[name].shape:
                    raise SystemExit(
                        f"export: {name} shape {got[name].shape} at batch {batch}, want {want[name].shape}"
                    )
                diffs.append(max_abs_diff(got[name], want[name]))
            print(
                f"parity: {level.name:15s} batch {batch:2d} max abs diff "
                + " ".join(f"{n}={d:.2e}" for n, d in zip(OUTPUT_NAMES, diffs))
            )
            if max(diffs) > worst:
                worst, worst_inputs = max(diffs), inputs
    if not worst <= tolerance:
        raise SystemExit(
            f"export: PARITY FAILED, ONNX Runtime differs from PyTorch by {worst:.3e} > {tolerance:.0e}; "
            f"for scale, PyTorch float32 is {float64_error(model, worst_inputs):.3e} from float64 on those inputs"
        )
    return worst


def check_rollout(model: EpomPolicy, path: Path, tolerance: float, seed: int, batch=4, steps=12) -> float:
    """Step the ONNX model as the Rust side will (hidden carried, zeroed on resets) and compare
    with `forward_sequence`, the path used in training: proves both agree over time, not only
    for one step. Exits if the max abs difference of the logits exceeds tolerance."""
    rng = np.random.default_rng(seed)
    w, h = model.config.window, model.config.hidden
    obs = random_obs(rng, (batch, steps), w)
    scalars = rng.uniform(-1, 1, (batch, steps, NUM_SCALARS)).astype(np.float32)
    resets = (rng.random((batch, steps)) < 0.2).astype(np.float32)
    resets[:, 0] = 1
    with torch.no_grad():
        want, _, _ = model.forward_sequence(
            torch.from_numpy(obs), torch.from_numpy(scalars), torch.from_numpy(resets), torch.zeros(batch, h)
        )
    session = open_session(path, ort.GraphOptimizationLevel.ORT_ENABLE_ALL)
    hidden = np.zeros((batch, h), np.float32)
    worst = 0.0
    for t in range(steps):
        hidden = hidden * (1.0 - resets[:, t, None])
        logits, _, hidden = session.run(OUTPUT_NAMES, {"obs": obs[:, t], "scalars": scalars[:, t], "hidden": hidden})
        worst = max(worst, max_abs_diff(logits, want[:, t].numpy()))
    print(f"rollout: {steps} steps x batch {batch} with resets, ONNX vs forward_sequence max abs diff {worst:.2e}")
    if not worst <= tolerance:
        raise SystemExit(f"export: ROLLOUT PARITY FAILED, {worst:.3e} > {tolerance:.0e}")
    return worst


def write_fixture(model: EpomPolicy, model_path: Path, fixture: Path, tolerance: float, seed: int) -> None:
    """Inputs (batch 3) and PyTorch's outputs for the Rust replay test."""
    inputs = random_inputs(model.config, 3, seed)
    write_fixture_doc(fixture, model_path, tolerance, model.config.window, model.config.hidden,
                      inputs, torch_outputs(model, inputs))
    print(f"fixture: {fixture}")


def main(argv=None) -> None:
    p = argparse.ArgumentParser(description="Export a checkpoint to ONNX and check it against ONNX Runtime.")
    p.add_argument("--checkpoint", required=True, help="a train.py checkpoint (best.pt / last.pt)")
    p.add_argument("--out", type=Path, default=MODELS_DIR / "epom.onnx",
                   help="ONNX path, <out>.json gets the metadata (default: <repo>/models/epom.onnx)")
    p.add_argument("--fixture", type=Path, default=MODELS_DIR / "epom_fixture.json",
                   help="Rust replay fixture path (default: <repo>/models/epom_fixture.json)")
    p.add_argument("--tolerance", type=float, default=1e-5, help="max abs diff allowed ORT vs PyTorch")
    p.add_argument("--seed", type=int, default=1234, help="seed of the parity and fixture inputs")
    args = p.parse_args(argv)

    torch.set_num_threads(2)
    # Known noise from torch's own nn.GRU export path (deprecated _check_is_size, GRU weights
    # re-flattened during tracing) and its optional torchvision ops; the parity checks below
    # are what guard the result.
    warnings.filterwarnings("ignore", message="_check_is_size will be removed", category=FutureWarning)
    warnings.filterwarnings("ignore", message=r"The tensor attributes self\.gru\._flat_weights", category=UserWarning)
    logging.getLogger("torch.onnx._internal.exporter._registration").setLevel(logging.ERROR)
    model, ckpt = load_policy(args.checkpoint)
    out = args.out
    out.parent.mkdir(parents=True, exist_ok=True)
    export_onnx(model, out)
    cfg = model.config
    meta = {
        "format": "chs-epom-onnx",
        "version": 1,
        "window": cfg.window,
        "hidden": cfg.hidden,
        "channels": cfg.channels,
        "blocks": cfg.blocks,
        "reduce": cfg.reduce,
        "scalar_hidden": cfg.scalar_hidden,
        "obs_channels": OBS_CHANNELS,
        "num_scalars": NUM_SCALARS,
        "num_actions": NUM_ACTIONS,
        "params": model.param_count(),
        "inputs": INPUT_NAMES,
        "outputs": OUTPUT_NAMES,
        "opset": OPSET,
        "epoch": ckpt["epoch"],
        # NaN (no validation split) is not valid JSON for the Rust side: write null.
        "val_acc": finite_or_none(ckpt["val_acc"]),
        # Accuracy on crowded validation steps (where CHS hands over to the policy); null
        # when the data has no `crowded` array or the checkpoint predates it.
        "val_acc_crowded": finite_or_none(ckpt.get("val_acc_crowded")),
        "val_shards": ckpt.get("val_shards"),
        "train_command": ckpt["command"],
        "torch_version": torch.__version__,
    }
    add_metadata(out, meta)
    out.with_suffix(".json").write_text(json.dumps(meta, indent=2) + "\n")
    worst = max(
        check_parity(model, out, args.tolerance, args.seed),
        check_rollout(model, out, args.tolerance, args.seed),
    )
    write_fixture(model, out, args.fixture, args.tolerance, args.seed)
    print(
        f"export: {out} ({out.stat().st_size} bytes, {meta['params']} params), "
        f"parity max abs diff {worst:.3e} <= {args.tolerance:.0e}"
    )


if __name__ == "__main__":
    main()

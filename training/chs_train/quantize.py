"""The fast deployment copy of an exported policy: GRU lowered to matrix products, int8 weights.

Why: on the CPU that runs CHS, ONNX Runtime's `GRU` kernel is the slowest node of the shipped
graph (it runs each gate as its own small product), and the two float32 products (the 1,832 to
256 projection and the GRU's input and state products) are most of the rest. This module
rewrites an `export.py` model in two passes, each checked:

1. **lower**: the one-step `GRU` node becomes two `Gemm`s (input and state, biases included)
   and the gate arithmetic (`Sigmoid`, `Tanh`, `Mul`, `Add`), with PyTorch's gate order and
   `linear_before_reset` semantics. Same function: the lowered float32 model must agree with
   the source to 1e-5 (max abs difference) on every output at batch 1, 3, 17 and 128, or the
   command fails.
2. **quantize**: ONNX Runtime's dynamic quantization gives the projection and the two GRU
   products int8 weights (per output channel, 7-bit) and uint8 activations scaled per call
   (`DynamicQuantizeMatMul`, VNNI where the CPU has it). The convolutions, the small scalar
   MLP and the heads stay float32: static int8 convolutions were slower here and moved the
   argmax on about 7 % of rows. The int8 model is an approximation of the float one: this
   command reports how often the two agree on the action over 12-step rollouts of seeded
   in-distribution inputs, and fails below `--min-agreement`.

It writes `<out>.onnx`, `<out>.json` (the source's metadata plus `quantized`, `source_sha256`
and the agreement) and a Rust replay fixture of the int8 model's own outputs (ONNX Runtime in
Python against ONNX Runtime from Rust, 1e-3: the same library, but another CPU may take
another int8 kernel, and a wiring error shows as 0.1 or more):

    PYTHONPATH=training python3 -m chs_train.quantize --source models/epom.onnx \\
        --out models/epom-int8.onnx --fixture models/epom-int8_fixture.json
"""

from __future__ import annotations

import argparse
import hashlib
import json
import logging
import tempfile
from pathlib import Path

import numpy as np
import onnx
import onnxruntime as ort
from onnx import helper, numpy_helper
from onnxruntime.quantization import QuantType, quantize_dynamic

from .inputs import OUTPUT_NAMES, step_inputs, write_fixture_doc

MODELS_DIR = Path(__file__).resolve().parents[2] / "models"
PARITY_BATCHES = (1, 3, 17, 128)
# The products worth int8: the projection and the GRU's two (nodes of the lowered graph).
QUANTIZED_NODES = ("node_linear_2", "gru_x", "gru_h")
# 7-bit weights: a pair of u8 x s8 products then fits in int16, so CPUs without VNNI (AVX2's
# `vpmaddubsw`, which saturates the pair's sum) do not clip where VNNI CPUs would not (ONNX
# Runtime's advice for such CPUs). Only a VNNI CPU was measured here.
REDUCE_RANGE = True
PER_CHANNEL = True


def lower_gru(src: onnx.ModelProto) -> onnx.ModelProto:
    """`src` with its one-step GRU (and the reshaping around it) replaced by two Gemms and
    the gate arithmetic; everything before the GRU's input and the two heads kept."""
    m = onnx.ModelProto()
    m.CopyFrom(src)
    g = m.graph
    inits = {t.name: t for t in g.initializer}
    gru = [n for n in g.node if n.op_type == "GRU"]
    if len(gru) != 1 or len(gru[0].input) < 4 or not gru[0].input[3]:
        raise SystemExit("quantize: expected one GRU node with a bias (an export.py model)")
    gru = gru[0]
    attrs = {a.name: helper.get_attribute_value(a) for a in gru.attribute}
    if attrs.get("linear_before_reset") != 1 or attrs.get("direction", b"forward") != b"forward":
        raise SystemExit(f"quantize: GRU attributes {attrs} are not PyTorch's (linear_before_reset=1, forward)")
    # The GRU's features: the tensor that the Unsqueeze in front of it reads.
    producers = {o: n for n in g.node for o in n.output}
    features = producers[producers[gru.input[0]].input[0]].input[0]
    hidden = "hidden"  # the graph input the GRU state comes in by
    w_ih = numpy_helper.to_array(inits["gru.weight_ih_l0"])  # [3H, F], PyTorch order r, z, n
    w_hh = numpy_helper.to_array(inits["gru.weight_hh_l0"])  # [3H, H]
    h = w_hh.shape[1]
    bias = numpy_helper.to_array(inits[gru.input[3]]).reshape(6, h)  # ONNX order z, r, n (input, then state)
    b_ih = np.concatenate([bias[1], bias[0], bias[2]]).astype(np.float32)
    b_hh = np.concatenate([bias[4], bias[3], bias[5]]).astype(np.float32)

    heads = [n for n in g.node if n.op_type == "Gemm" and n.output[0] in ("logits", "value")]
    cut = next(i for i, n in enumerate(g.node) if features in n.output)
    kept = list(g.node[: cut + 1])
    mk = helper.make_node
    gate = [
        mk("Gemm", [features, "gru.w_ih_t", "gru.b_ih"], ["gru_gi"], name="gru_x"),
        mk("Gemm", [hidden, "gru.w_hh_t", "gru.b_hh"], ["gru_gh"], name="gru_h"),
        mk("Split", ["gru_gi", "gru.split"], ["gru_ir", "gru_iz", "gru_in"], axis=1, name="gru_split_x"),
        mk("Split", ["gru_gh", "gru.split"], ["gru_hr", "gru_hz", "gru_hn"], axis=1, name="gru_split_h"),
        mk("Add", ["gru_ir", "gru_hr"], ["gru_r_pre"], name="gru_r_add"),
        mk("Sigmoid", ["gru_r_pre"], ["gru_r"], name="gru_r"),
        mk("Add", ["gru_iz", "gru_hz"], ["gru_z_pre"], name="gru_z_add"),
        mk("Sigmoid", ["gru_z_pre"], ["gru_z"], name="gru_z"),
        mk("Mul", ["gru_r", "gru_hn"], ["gru_rhn"], name="gru_rhn"),
        mk("Add", ["gru_in", "gru_rhn"], ["gru_n_pre"], name="gru_n_add"),
        mk("Tanh", ["gru_n_pre"], ["gru_n"], name="gru_n"),
        # h' = (1 - z) n + z h = n + z (h - n)
        mk("Sub", [hidden, "gru_n"], ["gru_h_minus_n"], name="gru_h_minus_n"),
        mk("Mul", ["gru_z", "gru_h_minus_n"], ["gru_z_h_minus_n"], name="gru_mix"),
        mk("Add", ["gru_n", "gru_z_h_minus_n"], ["hidden_out"], name="gru_out"),
    ]
    new_heads = []
    for head in heads:
        n = onnx.NodeProto()
        n.CopyFrom(head)
        n.input[0] = "hidden_out"
        new_heads.append(n)
    del g.node[:]
    g.node.extend(kept + gate + new_heads)
    extra = [
        numpy_helper.from_array(np.ascontiguousarray(w_ih.T), "gru.w_ih_t"),
        numpy_helper.from_array(np.ascontiguousarray(w_hh.T), "gru.w_hh_t"),
        numpy_helper.from_array(b_ih, "gru.b_ih"),
        numpy_helper.from_array(b_hh, "gru.b_hh"),
        numpy_helper.from_array(np.array([h, h, h], np.int64), "gru.split"),
    ]
    used = {i for n in g.node for i in n.input}
    kept_inits = [t for t in g.initializer if t.name in used]
    del g.initializer[:]
    g.initializer.extend(kept_inits + extra)
    del g.value_info[:]
    onnx.checker.check_model(m, full_check=True)
    return m


def session(path: Path) -> ort.InferenceSession:
    so = ort.SessionOptions()
    so.intra_op_num_threads = 1
    so.inter_op_num_threads = 1
    return ort.InferenceSession(str(path), so, providers=["CPUExecutionProvider"])


def max_diff(a: ort.InferenceSession, b: ort.InferenceSession, window: int, hidden: int, seed: int) -> float:
    rng = np.random.default_rng(seed)
    worst = 0.0
    for batch in PARITY_BATCHES:
        feed = step_inputs(rng, batch, window, hidden)
        for x, y in zip(a.run(OUTPUT_NAMES, feed), b.run(OUTPUT_NAMES, feed)):
            worst = max(worst, float(np.abs(x - y).max()))
    return worst


def agreement(a: ort.InferenceSession, b: ort.InferenceSession, window: int, hidden: int, seed: int,
              batch: int = 256, steps: int = 12) -> float:
    """Share of rows where both models' argmax action is the same, each model carrying its
    own GRU state through `steps` steps from zeros (fresh observations at each step)."""
    rng = np.random.default_rng(seed)
    ha = np.zeros((batch, hidden), np.float32)
    hb = ha.copy()
    same = 0
    for _ in range(steps):
        feed = step_inputs(rng, batch, window, hidden)
        la, _, ha = a.run(OUTPUT_NAMES, {**feed, "hidden": ha})
        lb, _, hb = b.run(OUTPUT_NAMES, {**feed, "hidden": hb})
        same += int((la.argmax(1) == lb.argmax(1)).sum())
    return same / (batch * steps)


def main(argv=None) -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--source", type=Path, default=MODELS_DIR / "epom.onnx", help="an export.py model")
    p.add_argument("--out", type=Path, default=MODELS_DIR / "epom-int8.onnx")
    p.add_argument("--fixture", type=Path, default=MODELS_DIR / "epom-int8_fixture.json")
    p.add_argument("--lowered", type=Path, default=None,
                   help="also keep the lowered float32 model here (same function as the source)")
    p.add_argument("--min-agreement", type=float, default=0.95,
                   help="fail when int8 and float32 pick different actions on more rows than this allows")
    p.add_argument("--seed", type=int, default=4321)
    args = p.parse_args(argv)

    # ONNX Runtime's quantizer advises its shape-inference pre-pass on the root logger; the
    # lowered graph needs none (its checks below are what guard the result).
    logging.getLogger().setLevel(logging.ERROR)
    src = onnx.load(str(args.source))
    meta = {e.key: e.value for e in src.metadata_props}
    window, hidden = int(meta["window"]), int(meta["hidden"])
    with tempfile.TemporaryDirectory() as tmp:
        lowered_path = args.lowered or Path(tmp) / "lowered.onnx"
        lowered = lower_gru(src)
        onnx.save(lowered, str(lowered_path))
        source_s, lowered_s = session(args.source), session(lowered_path)
        lowered_diff = max_diff(source_s, lowered_s, window, hidden, args.seed)
        if lowered_diff > 1e-5:
            raise SystemExit(f"quantize: LOWERING CHANGED THE FUNCTION, max abs diff {lowered_diff:.3e} > 1e-5")
        excluded = [n.name for n in lowered.graph.node
                    if n.op_type in ("Gemm", "MatMul") and n.name not in QUANTIZED_NODES]
        quantize_dynamic(str(lowered_path), str(args.out), op_types_to_quantize=["Gemm", "MatMul"],
                         nodes_to_exclude=excluded, weight_type=QuantType.QInt8, per_channel=PER_CHANNEL,
                         reduce_range=REDUCE_RANGE)
    q = onnx.load(str(args.out))
    int8 = session(args.out)
    agree = agreement(source_s, int8, window, hidden, args.seed)
    if agree < args.min_agreement:
        raise SystemExit(f"quantize: int8 agrees with float32 on {agree:.3f} of actions < {args.min_agreement}")
    source_sha = hashlib.sha256(args.source.read_bytes()).hexdigest()
    meta_json = json.loads(args.source.with_suffix(".json").read_text()) if args.source.with_suffix(".json").exists() else {}
    extra = {
        "quantized": "int8-dynamic (projection and GRU products; convolutions, scalar MLP and heads float32)",
        "source": args.source.name,
        "source_sha256": source_sha,
        "lowered_max_abs_diff": lowered_diff,
        "int8_action_agreement": round(agree, 4),
    }
    del q.metadata_props[:]
    for k, v in {**meta, **{k: str(v) for k, v in extra.items()}}.items():
        q.metadata_props.add(key=k, value=v)
    onnx.save(q, str(args.out))
    args.out.with_suffix(".json").write_text(json.dumps({**meta_json, **extra}, indent=2) + "\n")
    # The int8 session's outputs do not depend on the metadata just written.
    feed = step_inputs(np.random.default_rng(args.seed), 3, window, hidden)
    write_fixture_doc(args.fixture, args.out, 1e-3, window, hidden, feed,
                      dict(zip(OUTPUT_NAMES, int8.run(OUTPUT_NAMES, feed))))
    print(f"quantize: {args.out} ({args.out.stat().st_size} bytes): lowering max abs diff {lowered_diff:.2e}, "
          f"int8 picks the float32 action on {agree:.4f} of rollout rows")


if __name__ == "__main__":
    main()

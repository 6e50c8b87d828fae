"""Accuracy of an exported ONNX policy on expert shards, stepped as the Rust side runs it.

Each shard's sequences are run one time step at a time through ONNX Runtime (CPU, one
thread by default), all valid rows of a step in one batch, with the hidden state carried
from step to step and zeroed where `resets` is 1: the float32 deployment numerics, not the
bf16 training path. Reports argmax accuracy overall, on crowded / other steps (when the
shards have `crowded`) and per expert action. The default shards are the validation shards
recorded in the model's metadata (`val_shards`, written by train.py and export.py):

    PYTHONPATH=training python3 -m chs_train.evaluate --onnx models/epom.onnx --data training/runs/data-v1
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np
import onnxruntime as ort

from . import data as data_mod
from .model import NUM_ACTIONS


def evaluate_shard(session: ort.InferenceSession, arrays: dict[str, np.ndarray], hidden_size: int) -> dict:
    n, t = arrays["actions"].shape
    hidden = np.zeros((n, hidden_size), np.float32)
    pred = np.zeros((n, t), np.int64)
    for step in range(t):
        rows = np.flatnonzero(arrays["mask"][:, step])
        if len(rows) == 0:
            continue
        h = hidden[rows] * (1.0 - arrays["resets"][rows, step, None].astype(np.float32))
        logits, _, h = session.run(
            None,
            {
                "obs": arrays["obs"][rows, step].astype(np.float32),
                "scalars": arrays["scalars"][rows, step],
                "hidden": h,
            },
        )
        hidden[rows] = h
        pred[rows, step] = logits.argmax(-1)
    mask = arrays["mask"] == 1
    hit = (pred == arrays["actions"]) & mask
    out = {"steps": int(mask.sum()), "hit": int(hit.sum())}
    if "crowded" in arrays:
        crowded = (arrays["crowded"] == 1) & mask
        out["crowded"], out["hit_crowded"] = int(crowded.sum()), int((hit & crowded).sum())
    for a in range(NUM_ACTIONS):
        sel = mask & (arrays["actions"] == a)
        out[f"n{a}"], out[f"hit{a}"] = int(sel.sum()), int((hit & sel).sum())
        out[f"pred{a}"] = int((mask & (pred == a)).sum())
    return out


def main(argv=None) -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--onnx", type=Path, required=True)
    p.add_argument("--data", type=Path, required=True, help="directory with the .npz shards")
    p.add_argument("--shards", nargs="*", default=None,
                   help="shard file names (default: val_shards from <onnx>.json, else all)")
    p.add_argument("--threads", type=int, default=1, help="ONNX Runtime intra-op threads")
    p.add_argument("--json", type=Path, default=None, help="write the result here")
    args = p.parse_args(argv)

    meta_path = args.onnx.with_suffix(".json")
    meta = json.loads(meta_path.read_text()) if meta_path.exists() else {}
    names = args.shards if args.shards else meta.get("val_shards") or sorted(q.name for q in args.data.glob("*.npz"))
    options = ort.SessionOptions()
    options.intra_op_num_threads = args.threads
    options.inter_op_num_threads = 1
    session = ort.InferenceSession(str(args.onnx), options, providers=["CPUExecutionProvider"])
    hidden_size = session.get_inputs()[2].shape[1]
    total: dict[str, int] = {}
    for name in names:
        path = args.data / name
        with np.load(path) as z:
            arrays = {k: z[k] for k in z.files}
        data_mod._check_shard(path, arrays)
        r = evaluate_shard(session, arrays, hidden_size)
        line = f"evaluate: {name}: acc {r['hit'] / max(r['steps'], 1):.4f} on {r['steps']} steps"
        if "crowded" in r:
            line += f", crowded {r['hit_crowded'] / max(r['crowded'], 1):.4f} on {r['crowded']}"
        print(line)
        for k, v in r.items():
            total[k] = total.get(k, 0) + v
    steps = max(total["steps"], 1)
    result = {"onnx": str(args.onnx), "shards": names, "steps": total["steps"], "acc": total["hit"] / steps}
    if "crowded" in total:
        free = total["steps"] - total["crowded"]
        result.update(
            crowded_steps=total["crowded"],
            acc_crowded=total["hit_crowded"] / max(total["crowded"], 1),
            acc_free=(total["hit"] - total["hit_crowded"]) / max(free, 1),
        )
    result["recall"] = [total[f"hit{a}"] / max(total[f"n{a}"], 1) for a in range(NUM_ACTIONS)]
    result["expert_share"] = [total[f"n{a}"] / steps for a in range(NUM_ACTIONS)]
    result["predicted_share"] = [total[f"pred{a}"] / steps for a in range(NUM_ACTIONS)]
    print(
        f"evaluate: total acc {result['acc']:.4f}"
        + (f", crowded {result['acc_crowded']:.4f}, free {result['acc_free']:.4f}" if "acc_crowded" in result else "")
        + " | recall " + "/".join(f"{x:.3f}" for x in result["recall"])
        + " | expert share " + "/".join(f"{x:.3f}" for x in result["expert_share"])
        + " | predicted share " + "/".join(f"{x:.3f}" for x in result["predicted_share"])
    )
    if args.json is not None:
        args.json.write_text(json.dumps(result, indent=2) + "\n")


if __name__ == "__main__":
    main()

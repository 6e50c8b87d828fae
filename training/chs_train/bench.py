"""ONNX Runtime CPU latency of the exported policy, as the Rust side will run it.

Times one `session.run` of the single-step graph at a fixed batch (default 128 agents) on
one intra-op thread (ORT_SEQUENTIAL, all graph optimisations on), after a warm-up, and
prints p50/p90/mean in milliseconds. Models are either checkpoints (exported to a temp
file first) or freshly initialised architectures given as C,K,R,H (latency does not depend
on the weights):

    PYTHONPATH=training python3 -m chs_train.bench --arch 32,2,4,128 --arch 16,1,4,128
    PYTHONPATH=training python3 -m chs_train.bench --checkpoint training/runs/bc1/best.pt
    PYTHONPATH=training python3 -m chs_train.bench --onnx models/epom.onnx
"""

from __future__ import annotations

import argparse
import json
import logging
import tempfile
import time
import warnings
from pathlib import Path

import numpy as np
import onnxruntime as ort
import torch

from .export import export_onnx, load_policy, random_inputs
from .model import EpomPolicy, PolicyConfig


def session_1thread(path: Path, threads: int = 1) -> ort.InferenceSession:
    options = ort.SessionOptions()
    options.intra_op_num_threads = threads
    options.inter_op_num_threads = 1
    options.execution_mode = ort.ExecutionMode.ORT_SEQUENTIAL
    options.graph_optimization_level = ort.GraphOptimizationLevel.ORT_ENABLE_ALL
    return ort.InferenceSession(str(path), options, providers=["CPUExecutionProvider"])


def time_onnx(path: Path, config: PolicyConfig, batch: int, runs: int, warmup: int, threads: int = 1) -> dict:
    session = session_1thread(path, threads)
    inputs = random_inputs(config, batch, seed=7)
    for _ in range(warmup):
        session.run(None, inputs)
    times = []
    for _ in range(runs):
        t0 = time.perf_counter()
        session.run(None, inputs)
        times.append((time.perf_counter() - t0) * 1e3)
    t = np.array(times)
    return {
        "p50_ms": float(np.percentile(t, 50)),
        "p90_ms": float(np.percentile(t, 90)),
        "mean_ms": float(t.mean()),
        "batch": batch,
        "runs": runs,
        "threads": threads,
        "file_bytes": path.stat().st_size,
    }


def quiet_exporter() -> None:
    warnings.filterwarnings("ignore", message="_check_is_size will be removed", category=FutureWarning)
    warnings.filterwarnings("ignore", message=r"The tensor attributes self\.gru\._flat_weights", category=UserWarning)
    logging.getLogger("torch.onnx._internal.exporter._registration").setLevel(logging.ERROR)


def main(argv=None) -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--arch", action="append", default=[], help="C,K,R,H of a freshly initialised model")
    p.add_argument("--checkpoint", action="append", default=[], help="a train.py checkpoint")
    p.add_argument("--onnx", action="append", default=[], help="an exported model (its <model>.json gives the config)")
    p.add_argument("--batch", type=int, default=128)
    p.add_argument("--runs", type=int, default=200)
    p.add_argument("--warmup", type=int, default=20)
    p.add_argument("--threads", type=int, default=1, help="ORT intra-op threads")
    p.add_argument("--rounds", type=int, default=1,
                   help="timing rounds, interleaved over the models; the median round is reported "
                        "(robust to other processes on a shared machine)")
    p.add_argument("--json", type=Path, default=None, help="append one JSON line per model here")
    args = p.parse_args(argv)
    torch.set_num_threads(1)
    quiet_exporter()

    jobs: list[tuple[str, EpomPolicy | None, PolicyConfig, Path | None]] = []
    for spec in args.arch:
        c, k, r, h = (int(v) for v in spec.split(","))
        cfg = PolicyConfig(channels=c, blocks=k, reduce=r, hidden=h)
        jobs.append((f"arch C={c} K={k} R={r} H={h}", EpomPolicy(cfg).eval(), cfg, None))
    for ckpt in args.checkpoint:
        model, _ = load_policy(ckpt)
        jobs.append((ckpt, model, model.config, None))
    for path in args.onnx:
        meta = json.loads(Path(path).with_suffix(".json").read_text())
        cfg = PolicyConfig(**{k: meta[k] for k in ("window", "channels", "blocks", "reduce", "scalar_hidden", "hidden")})
        jobs.append((path, None, cfg, Path(path)))

    with tempfile.TemporaryDirectory() as tmp:
        paths = []
        for i, (name, model, cfg, path) in enumerate(jobs):
            if path is None:
                path = Path(tmp) / f"m{i}.onnx"
                export_onnx(model, path)
            paths.append(path)
        rounds: list[list[dict]] = [[] for _ in jobs]
        for _ in range(args.rounds):
            for i, (name, model, cfg, path) in enumerate(jobs):
                rounds[i].append(time_onnx(paths[i], cfg, args.batch, args.runs, args.warmup, args.threads))
        for i, (name, model, cfg, path) in enumerate(jobs):
            by_p50 = sorted(rounds[i], key=lambda r: r["p50_ms"])
            r = dict(by_p50[len(by_p50) // 2])
            params = sum(p.numel() for p in EpomPolicy(cfg).parameters())
            r.update(name=name, params=params, config=cfg.to_dict(), rounds=args.rounds,
                     round_p50_ms=[x["p50_ms"] for x in rounds[i]])
            print(
                f"bench: {name}: params {params}, {r['file_bytes']} bytes, batch {args.batch} x "
                f"{args.threads} thread: p50 {r['p50_ms']:.2f} ms, p90 {r['p90_ms']:.2f} ms, mean {r['mean_ms']:.2f} ms"
                + (f" (median of {args.rounds} rounds, p50s " + " ".join(f"{x:.2f}" for x in r["round_p50_ms"]) + ")"
                   if args.rounds > 1 else "")
            )
            if args.json is not None:
                with args.json.open("a") as f:
                    f.write(json.dumps(r) + "\n")

if __name__ == "__main__":
    main()

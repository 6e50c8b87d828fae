"""Replay a fixture written by export.py through ONNX Runtime: the reference for the Rust test.

The Rust replay test does the same thing with the `ort` crate: check the model's hash,
feed the fixture's inputs, compare every output to the stored PyTorch values within the
fixture's tolerance. Running it here proves the fixture is self-contained and correct.

    python3 -m chs_train.replay FIXTURE.json [MODEL.onnx]   (model defaults to the fixture's neighbour)
"""

from __future__ import annotations

import argparse
import hashlib
import json
from pathlib import Path

import numpy as np
import onnxruntime as ort


def replay(fixture: Path, model: Path) -> float:
    """Max abs difference of ONNX Runtime from the fixture's outputs; exits if over tolerance."""
    doc = json.loads(fixture.read_text())
    digest = hashlib.sha256(model.read_bytes()).hexdigest()
    if digest != doc["model_sha256"]:
        raise SystemExit(f"replay: {model} sha256 {digest} does not match the fixture's {doc['model_sha256']}")

    def unpack(entry):
        return np.asarray(entry["data"], dtype=np.float32).reshape(entry["shape"])

    session = ort.InferenceSession(str(model), providers=["CPUExecutionProvider"])
    names = list(doc["outputs"])
    got = session.run(names, {k: unpack(v) for k, v in doc["inputs"].items()})
    worst = max(float(np.max(np.abs(g - unpack(doc["outputs"][n])))) for n, g in zip(names, got))
    if not worst <= doc["tolerance"]:
        raise SystemExit(f"replay: FAILED, max abs diff {worst:.3e} > {doc['tolerance']:.0e}")
    print(f"replay: {fixture.name} through {model.name}: max abs diff {worst:.2e} <= {doc['tolerance']:.0e}")
    return worst


def main() -> None:
    p = argparse.ArgumentParser(description="Replay an export fixture through ONNX Runtime.")
    p.add_argument("fixture", type=Path)
    p.add_argument("model", type=Path, nargs="?", help="ONNX file (default: the fixture's 'model' beside it)")
    a = p.parse_args()
    replay(a.fixture, a.model or a.fixture.parent / json.loads(a.fixture.read_text())["model"])


if __name__ == "__main__":
    main()

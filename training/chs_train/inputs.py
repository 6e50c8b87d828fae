"""The policy's ONNX interface without torch: its tensor names, seeded inputs shaped like
real ones, and the Rust replay fixture's document. Shared by the export (`export.py`, whose
fixture holds PyTorch's outputs) and the int8 copy (`quantize.py`, which runs with ONNX
Runtime alone and whose fixture holds ONNX Runtime's)."""

from __future__ import annotations

import hashlib
import json
from pathlib import Path

import numpy as np

OBS_CHANNELS = 3  # obstacles, agents, goal
NUM_SCALARS = 4  # x, y, tx, ty
INPUT_NAMES = ["obs", "scalars", "hidden"]
OUTPUT_NAMES = ["logits", "value", "hidden_out"]


def random_obs(rng: np.random.Generator, lead: tuple, window: int) -> np.ndarray:
    """Seeded 0/1 observations shaped like real ones: obstacles, sparse agents with the agent
    itself at the centre, and a single goal cell. Parity is tested on in-distribution inputs
    because float32 rounding grows with activation size: on dense all-channel noise both
    PyTorch and ONNX Runtime drift ~1e-5 from the float64 result, and so from each other."""
    r = window // 2
    obs = np.zeros(lead + (OBS_CHANNELS, window, window), np.float32)
    obs[..., 0, :, :] = rng.random(lead + (window, window)) < 0.2
    obs[..., 1, :, :] = rng.random(lead + (window, window)) < 0.05
    obs[..., 1, r, r] = 1
    goal = obs[..., 2, :, :].reshape(-1, window * window)
    goal[np.arange(len(goal)), rng.integers(0, window * window, len(goal))] = 1
    obs[..., 2, :, :] = goal.reshape(lead + (window, window))
    return obs


def step_inputs(rng: np.random.Generator, batch: int, window: int, hidden: int) -> dict[str, np.ndarray]:
    """Single-step inputs from `rng`: realistic obs, scalars and hidden uniform in [-1, 1]."""
    return {
        "obs": random_obs(rng, (batch,), window),
        "scalars": rng.uniform(-1, 1, (batch, NUM_SCALARS)).astype(np.float32),
        "hidden": rng.uniform(-1, 1, (batch, hidden)).astype(np.float32),
    }


def write_fixture_doc(fixture: Path, model_path: Path, tolerance: float, window: int, hidden: int,
                      inputs: dict[str, np.ndarray], outputs: dict[str, np.ndarray]) -> None:
    """The Rust replay fixture: inputs and outputs flattened row-major with their shapes.

    Values are written as the exact decimal of each float32, so parsing them back as f32
    reproduces the bits. model_sha256 ties the fixture to the ONNX file it was made with.
    """

    def pack(arrays):
        return {k: {"shape": list(v.shape), "data": [float(x) for x in v.astype(np.float32).ravel()]}
                for k, v in arrays.items()}

    doc = {
        "format": "chs-epom-fixture",
        "version": 1,
        "model": model_path.name,
        "model_sha256": hashlib.sha256(model_path.read_bytes()).hexdigest(),
        "tolerance": tolerance,
        "window": window,
        "hidden": hidden,
        "inputs": pack(inputs),
        "outputs": pack(outputs),
    }
    fixture.parent.mkdir(parents=True, exist_ok=True)
    fixture.write_text(json.dumps(doc) + "\n")

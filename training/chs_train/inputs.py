"""The policy's ONNX interface names and seeded inputs shaped like real ones, without torch:
shared by the export's parity checks (`export.py`) and the int8 copy's (`quantize.py`, which
runs with ONNX Runtime alone)."""

from __future__ import annotations

import numpy as np

OBS_CHANNELS = 3  # obstacles, agents, goal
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

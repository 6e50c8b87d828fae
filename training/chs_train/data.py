"""Loading of the behaviour-cloning shards (the data contract is in training/README.md).

Shards are validated strictly and loudly: the Rust writer and this reader are developed
separately, and a silent dtype or layout mismatch would train a useless policy.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from .model import NUM_ACTIONS, NUM_SCALARS, OBS_CHANNELS

MANIFEST = "manifest.json"

# name -> (dtype, shape suffix after [N, T]); "W" stands for the window size.
SCHEMA: dict[str, tuple[np.dtype, tuple]] = {
    "obs": (np.dtype(np.uint8), (OBS_CHANNELS, "W", "W")),
    "scalars": (np.dtype(np.float32), (NUM_SCALARS,)),
    "actions": (np.dtype(np.uint8), ()),
    "mask": (np.dtype(np.uint8), ()),
    "resets": (np.dtype(np.uint8), ()),
}


@dataclass
class Dataset:
    """All sequences in memory, as the shards store them (uint8 obs stay uint8 until batched)."""

    obs: np.ndarray
    scalars: np.ndarray
    actions: np.ndarray
    mask: np.ndarray
    resets: np.ndarray

    @property
    def window(self) -> int:
        return self.obs.shape[-1]

    def __len__(self) -> int:
        return self.obs.shape[0]

    def subset(self, index: np.ndarray) -> "Dataset":
        return Dataset(*(getattr(self, name)[index] for name in SCHEMA))

    def valid_steps(self) -> int:
        return int(self.mask.sum())


def _check_shard(path: Path, arrays: dict[str, np.ndarray]) -> None:
    missing = [name for name in SCHEMA if name not in arrays]
    if missing:
        raise ValueError(f"{path}: missing arrays {missing}")
    if arrays["actions"].ndim != 2:
        raise ValueError(f"{path}: actions must be [N, T], got {list(arrays['actions'].shape)}")
    n, t = arrays["actions"].shape
    window = arrays["obs"].shape[-1]
    if window % 2 != 1:
        raise ValueError(f"{path}: window must be odd, got {window}")
    for name, (dtype, suffix) in SCHEMA.items():
        a = arrays[name]
        want = (n, t) + tuple(window if d == "W" else d for d in suffix)
        if a.dtype != dtype or a.shape != want:
            raise ValueError(f"{path}: {name} is {a.dtype}{list(a.shape)}, want {dtype}{list(want)}")
    if arrays["actions"].max(initial=0) >= NUM_ACTIONS:
        raise ValueError(f"{path}: actions outside 0..{NUM_ACTIONS - 1}")
    for name in ("obs", "mask", "resets"):
        if arrays[name].max(initial=0) > 1:
            raise ValueError(f"{path}: {name} must be 0/1")


def read_manifest(directory: Path) -> dict | None:
    """The Rust-written manifest, if any; no field is required by the trainer."""
    path = directory / MANIFEST
    if not path.exists():
        return None
    return json.loads(path.read_text())


def load(directory: str | Path, max_sequences: int | None = None) -> Dataset:
    """Load every `*.npz` shard under `directory` (sorted by name), stopping at max_sequences."""
    directory = Path(directory)
    shards = sorted(directory.glob("*.npz"))
    if not shards:
        raise FileNotFoundError(f"no .npz shards in {directory}")
    manifest = read_manifest(directory)
    if manifest is not None:
        print(f"manifest: {json.dumps(manifest, sort_keys=True)}")
    parts: dict[str, list[np.ndarray]] = {name: [] for name in SCHEMA}
    total = 0
    for path in shards:
        with np.load(path) as z:
            arrays = {name: z[name] for name in z.files}
        _check_shard(path, arrays)
        if parts["obs"] and arrays["obs"].shape[1:] != parts["obs"][0].shape[1:]:
            raise ValueError(f"{path}: T or W differs from the first shard")
        take = len(arrays["obs"]) if max_sequences is None else min(len(arrays["obs"]), max_sequences - total)
        for name in SCHEMA:
            parts[name].append(arrays[name][:take])
        total += take
        if max_sequences is not None and total >= max_sequences:
            break
    data = Dataset(*(np.concatenate(parts[name]) for name in SCHEMA))
    print(
        f"data: {len(shards)} shard(s), {len(data)} sequences of T={data.obs.shape[1]}, "
        f"W={data.window}, {data.valid_steps()} valid steps"
    )
    return data

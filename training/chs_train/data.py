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

# Optional arrays: either every shard of a directory has one or none does.
#   crowded  1 where the agent sees more than 4 other agents (where CHS hands over to the
#            policy); used to report validation accuracy on those steps separately.
#   weights  per-step loss weight (>= 0, finite); the loss is normalised by their sum over
#            the valid steps of a batch.
OPTIONAL: dict[str, tuple[np.dtype, tuple]] = {
    "crowded": (np.dtype(np.uint8), ()),
    "weights": (np.dtype(np.float32), ()),
}


@dataclass
class Dataset:
    """All sequences in memory, as the shards store them (uint8 obs stay uint8 until batched)."""

    obs: np.ndarray
    scalars: np.ndarray
    actions: np.ndarray
    mask: np.ndarray
    resets: np.ndarray
    crowded: np.ndarray | None = None
    weights: np.ndarray | None = None
    # Index into `shard_names` of the shard each sequence came from (for the split by shard).
    shard: np.ndarray | None = None
    shard_names: tuple[str, ...] = ()

    @property
    def window(self) -> int:
        return self.obs.shape[-1]

    def __len__(self) -> int:
        return self.obs.shape[0]

    def subset(self, index: np.ndarray) -> "Dataset":
        def take(a):
            return None if a is None else a[index]

        return Dataset(
            *(getattr(self, name)[index] for name in SCHEMA),
            crowded=take(self.crowded),
            weights=take(self.weights),
            shard=take(self.shard),
            shard_names=self.shard_names,
        )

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
    for name, (dtype, suffix) in OPTIONAL.items():
        if name not in arrays:
            continue
        a = arrays[name]
        if a.dtype != dtype or a.shape != (n, t) + suffix:
            raise ValueError(f"{path}: {name} is {a.dtype}{list(a.shape)}, want {dtype}{[n, t, *suffix]}")
    for name in ("obs", "mask", "resets", "crowded"):
        if name in arrays and arrays[name].max(initial=0) > 1:
            raise ValueError(f"{path}: {name} must be 0/1")
    if "weights" in arrays:
        w = arrays["weights"][arrays["mask"] == 1]
        if not np.all(np.isfinite(w)) or w.min(initial=0.0) < 0:
            raise ValueError(f"{path}: weights must be finite and >= 0 on valid steps")


def read_manifest(directory: Path) -> dict | None:
    """The Rust-written manifest, if any; no field is required by the trainer."""
    path = directory / MANIFEST
    if not path.exists():
        return None
    return json.loads(path.read_text())


def load(directory: str | Path, max_sequences: int | None = None) -> Dataset:
    """Load every `*.npz` shard under `directory` (sorted by name), stopping at max_sequences.

    The optional arrays (OPTIONAL) are kept when every loaded shard has them; a directory
    where only some shards have one is rejected, naming the shards without it.
    """
    directory = Path(directory)
    shards = sorted(directory.glob("*.npz"))
    if not shards:
        raise FileNotFoundError(f"no .npz shards in {directory}")
    manifest = read_manifest(directory)
    if manifest is not None:
        print(f"manifest: {json.dumps(manifest, sort_keys=True)}")
    names = list(SCHEMA) + list(OPTIONAL)
    parts: dict[str, list[np.ndarray]] = {name: [] for name in names}
    shard_index: list[np.ndarray] = []
    has: dict[str, list[bool]] = {name: [] for name in OPTIONAL}
    loaded: list[Path] = []
    total = 0
    for path in shards:
        with np.load(path) as z:
            arrays = {name: z[name] for name in z.files if name in names}
        _check_shard(path, arrays)
        if parts["obs"] and arrays["obs"].shape[1:] != parts["obs"][0].shape[1:]:
            raise ValueError(f"{path}: T or W differs from the first shard")
        take = len(arrays["obs"]) if max_sequences is None else min(len(arrays["obs"]), max_sequences - total)
        for name in names:
            if name in arrays:
                parts[name].append(arrays[name][:take])
        for name in OPTIONAL:
            has[name].append(name in arrays)
        shard_index.append(np.full(take, len(loaded), np.int32))
        loaded.append(path)
        total += take
        if max_sequences is not None and total >= max_sequences:
            break
    optional = {}
    for name in OPTIONAL:
        if any(has[name]) and not all(has[name]):
            lacking = [p.name for p, h in zip(loaded, has[name]) if not h]
            raise ValueError(f"{directory}: some shards have '{name}' but these do not: {lacking}")
        optional[name] = np.concatenate(parts[name]) if all(has[name]) else None
    data = Dataset(
        *(np.concatenate(parts[name]) for name in SCHEMA),
        **optional,
        shard=np.concatenate(shard_index),
        shard_names=tuple(p.name for p in loaded),
    )
    extra = [name for name in OPTIONAL if optional[name] is not None]
    print(
        f"data: {len(loaded)} shard(s), {len(data)} sequences of T={data.obs.shape[1]}, "
        f"W={data.window}, {data.valid_steps()} valid steps, optional arrays {extra or 'none'}"
    )
    return data

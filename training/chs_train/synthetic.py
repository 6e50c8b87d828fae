"""A tiny synthetic data set in exactly the shard format the Rust expert writes.

It exists so the whole pipeline (load -> train -> export -> parity) can be tested without
the Rust simulator. Each sequence is one agent on a random grid with static other agents.
The "expert" is greedy and reads only the current observation: step along the axis on
which the goal marker is farther away, else along the other one, else wait. Because that
is a function of one frame, a working learner must reach high validation accuracy on it,
which makes the data set a check of the learner and not only of the plumbing.

With `--extras` it also writes the optional arrays: `crowded` (1 where the agent sees more
than --crowd-threshold other agents, as the Rust writer does with threshold 4) and `weights`
(--crowd-weight on crowded steps, 1 on the other valid steps, 0 on padding).

Conventions used here (the Rust side defines its own; the learner does not depend on them):
x is the row and y the column, as in POGEMA; action 1 (up) is row - 1, 3 (left) is col - 1.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np

from .data import MANIFEST

ACTION_DELTAS = ((0, 0), (-1, 0), (1, 0), (0, -1), (0, 1))
COORD_SCALE = 64.0


def normalise(c: float) -> float:
    """REFERENCE.md section 3: each coordinate is divided by max(|c|, 64)."""
    return c / max(abs(c), COORD_SCALE)


def observe(grid, others, pos, goal, window):
    """The [3, W, W] observation: obstacles (off-map counts as obstacle), agents, goal."""
    r = window // 2
    padded = np.pad(grid, r, constant_values=1)
    obs = np.zeros((3, window, window), dtype=np.uint8)
    obs[0] = padded[pos[0] : pos[0] + window, pos[1] : pos[1] + window]
    obs[1, r, r] = 1
    for a in others:
        dr, dc = a[0] - pos[0], a[1] - pos[1]
        if abs(dr) <= r and abs(dc) <= r:
            obs[1, r + dr, r + dc] = 1
    gr = int(np.clip(goal[0] - pos[0], -r, r))
    gc = int(np.clip(goal[1] - pos[1], -r, r))
    obs[2, r + gr, r + gc] = 1
    return obs


def greedy_action(obs: np.ndarray) -> int:
    """Expert: move toward the goal marker, larger offset first, never into a blocked cell."""
    r = obs.shape[-1] // 2
    gi, gj = np.argwhere(obs[2])[0]
    dr, dc = int(gi) - r, int(gj) - r
    axes = [(dr, 1, 2), (dc, 3, 4)]
    if abs(dc) > abs(dr):
        axes.reverse()
    for d, neg, pos in axes:
        if d == 0:
            continue
        action = neg if d < 0 else pos
        mr, mc = ACTION_DELTAS[action]
        if obs[0, r + mr, r + mc] == 0 and obs[1, r + mr, r + mc] == 0:
            return action
    return 0


def _new_episode(rng, map_size, density, num_agents):
    grid = (rng.random((map_size, map_size)) < density).astype(np.uint8)
    free = np.argwhere(grid == 0)
    picks = free[rng.choice(len(free), size=num_agents + 2, replace=False)]
    return grid, picks[0].tolist(), picks[1].tolist(), [p.tolist() for p in picks[2:]]


def generate(sequences, steps, window, seed, map_size=32, density=0.2, agents=8, max_episode=24,
             extras=False, crowd_threshold=4, crowd_weight=3.0):
    """Arrays obs/scalars/actions/mask/resets (+ crowded/weights with extras) for
    `sequences` right-padded sequences of `steps`."""
    rng = np.random.default_rng(seed)
    out = {
        "obs": np.zeros((sequences, steps, 3, window, window), np.uint8),
        "scalars": np.zeros((sequences, steps, 4), np.float32),
        "actions": np.zeros((sequences, steps), np.uint8),
        "mask": np.zeros((sequences, steps), np.uint8),
        "resets": np.zeros((sequences, steps), np.uint8),
    }
    for n in range(sequences):
        length = int(rng.integers(steps // 2, steps + 1))
        episode_step = max_episode  # forces a new episode at t = 0
        for t in range(length):
            if episode_step >= max_episode:
                grid, start, goal, others = _new_episode(rng, map_size, density, agents)
                pos, episode_step = list(start), 0
                out["resets"][n, t] = 1
            obs = observe(grid, others, pos, goal, window)
            action = greedy_action(obs)
            out["obs"][n, t] = obs
            out["scalars"][n, t] = [
                normalise(c)
                for c in (pos[0] - start[0], pos[1] - start[1], goal[0] - start[0], goal[1] - start[1])
            ]
            out["actions"][n, t] = action
            out["mask"][n, t] = 1
            pos = [pos[0] + ACTION_DELTAS[action][0], pos[1] + ACTION_DELTAS[action][1]]
            # The world is static, so an expert that waits once is stuck for good: end there.
            episode_step = max_episode if pos == goal or action == 0 else episode_step + 1
    if extras:
        others_seen = out["obs"][:, :, 1].reshape(sequences, steps, -1).sum(-1).astype(np.int64) - 1
        out["crowded"] = ((others_seen > crowd_threshold) & (out["mask"] == 1)).astype(np.uint8)
        out["weights"] = np.where(out["crowded"] == 1, crowd_weight, 1.0).astype(np.float32) * out["mask"]
    return out


def write(out_dir, sequences, steps, window, seed, shards=2, **kwargs):
    """Write `shards` .npz files plus a manifest.json into out_dir, like the Rust side does."""
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    arrays = generate(sequences, steps, window, seed, **kwargs)
    names = []
    for i, index in enumerate(np.array_split(np.arange(sequences), shards)):
        name = f"shard-{i:05d}.npz"
        np.savez_compressed(out_dir / name, **{k: v[index] for k, v in arrays.items()})
        names.append(name)
    manifest = {
        "format": "chs-epom-bc",
        "version": 1,
        "source": "synthetic",
        "seed": seed,
        "window": window,
        "steps": steps,
        "sequences": sequences,
        "valid_steps": int(arrays["mask"].sum()),
        "shards": names,
        "arrays": sorted(arrays),
    }
    (out_dir / MANIFEST).write_text(json.dumps(manifest, indent=2) + "\n")
    print(f"synthetic: wrote {sequences} sequences ({manifest['valid_steps']} steps) to {out_dir}")


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--out", required=True, help="directory for the shards and manifest.json")
    p.add_argument("--sequences", type=int, default=64)
    p.add_argument("--steps", type=int, default=32, help="T, the padded sequence length")
    p.add_argument("--window", type=int, default=15, help="W, odd")
    p.add_argument("--shards", type=int, default=2)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--map-size", type=int, default=32)
    p.add_argument("--density", type=float, default=0.2, help="obstacle probability per cell")
    p.add_argument("--agents", type=int, default=8, help="static other agents per episode")
    p.add_argument("--extras", action="store_true", help="also write the optional crowded and weights arrays")
    p.add_argument("--crowd-threshold", type=int, default=4, help="crowded: more than this many other agents seen")
    p.add_argument("--crowd-weight", type=float, default=3.0, help="weights on crowded steps")
    a = p.parse_args()
    if a.window % 2 != 1:
        p.error("--window must be odd")
    write(a.out, a.sequences, a.steps, a.window, a.seed, a.shards,
          map_size=a.map_size, density=a.density, agents=a.agents,
          extras=a.extras, crowd_threshold=a.crowd_threshold, crowd_weight=a.crowd_weight)


if __name__ == "__main__":
    main()

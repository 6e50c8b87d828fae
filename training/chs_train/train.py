"""Behaviour cloning of the expert's actions with truncated BPTT through the GRU.

Each batch is B whole sequences [B, T]. They are cut into chunks of --chunk steps; one
optimiser update is made per chunk, and the hidden state is carried into the next chunk
detached (truncated BPTT), so memory is bounded by the chunk while the state still sees the
whole sequence, as it will at inference. The hidden state is zeroed wherever `resets` is 1
and the loss counts only steps where `mask` is 1, weighted by the shards' optional `weights`
(normalised by their sum over the valid steps of the chunk; `--no-weights` ignores them).

Validation holds out whole shards (`--split shard`, the default), i.e. whole episodes on
maps never seen in training, and reports accuracy overall and, when the shards carry
`crowded`, on crowded steps (where CHS hands control to the policy) and the others.

Defaults are chosen for the 2-core development machine: bf16 autocast (this CPU has AMX,
so conv and matmul are faster in bf16), channels-last convolutions, two threads. CUDA is used
automatically when present, with bf16 autocast there too.
"""

from __future__ import annotations

import argparse
import json
import math
import random
import shlex
import sys
import time
from pathlib import Path

import numpy as np
import torch
import torch.nn.functional as F

from . import data as data_mod
from .model import NUM_ACTIONS, EpomPolicy, PolicyConfig


def parse_args(argv=None) -> argparse.Namespace:
    p = argparse.ArgumentParser(description="Behaviour cloning for the CHS EPOM-style policy.")
    p.add_argument("--data", required=True, help="directory with the .npz shards")
    p.add_argument("--out", required=True, help="directory for checkpoints and train_log.jsonl")
    p.add_argument("--epochs", type=int, default=10)
    p.add_argument("--batch", type=int, default=64, help="sequences per batch")
    p.add_argument("--chunk", type=int, default=16, help="truncated-BPTT length in steps")
    p.add_argument("--lr", type=float, default=1e-3, help="peak learning rate (cosine decay)")
    p.add_argument("--warmup", type=float, default=0.03, help="fraction of updates spent warming up")
    p.add_argument("--weight-decay", type=float, default=1e-4)
    p.add_argument("--label-smoothing", type=float, default=0.0)
    p.add_argument("--grad-clip", type=float, default=1.0, help="max gradient norm")
    p.add_argument("--channels", type=int, default=PolicyConfig.channels)
    p.add_argument("--blocks", type=int, default=PolicyConfig.blocks)
    p.add_argument("--reduce", type=int, default=PolicyConfig.reduce, help="channels before flatten")
    p.add_argument("--hidden", type=int, default=PolicyConfig.hidden)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--max-samples", type=int, default=None,
                   help="train on at most this many sequences (seeded subset of the training split)")
    p.add_argument("--split", choices=("shard", "sequence"), default="shard",
                   help="hold out whole shards (episodes/maps, default) or single sequences")
    p.add_argument("--val-frac", type=float, default=0.1,
                   help="fraction of shards (or sequences with --split sequence) held out")
    p.add_argument("--no-weights", action="store_true", help="ignore the shards' per-step `weights`")
    p.add_argument("--select", choices=("acc", "crowded"), default="acc",
                   help="metric that picks best.pt: val accuracy overall or on crowded steps")
    p.add_argument("--threads", type=int, default=2, help="CPU threads (ignored on CUDA)")
    p.add_argument("--no-amp", action="store_true", help="train in float32 instead of bf16 autocast")
    p.add_argument("--init", default=None,
                   help="start from this checkpoint's weights (a DAgger round); its architecture "
                        "overrides --channels/--blocks/--reduce/--hidden")
    return p.parse_args(argv)


def seed_everything(seed: int) -> None:
    random.seed(seed)
    np.random.seed(seed)
    torch.manual_seed(seed)


def split(ds: data_mod.Dataset, val_frac: float, seed: int, by: str = "shard"):
    """Seeded train/val split; returns (train, val, val shard names or None).

    by="shard": round(n_shards * val_frac) whole shards are held out (at least one when
    val_frac > 0, never all), so validation is on episodes and maps the training never saw.
    With a single shard it falls back to the split by sequence, saying so.
    by="sequence": round(N * val_frac) single sequences (at least one each way when N >= 2).
    """
    rng = np.random.default_rng(seed)
    n_shards = len(ds.shard_names)
    if by == "shard" and n_shards < 2 and val_frac > 0:
        print("split: only one shard, falling back to a split by sequence")
        by = "sequence"
    if by == "shard":
        n_val = 0 if val_frac <= 0 else min(max(1, round(n_shards * val_frac)), n_shards - 1)
        val_shards = np.sort(rng.permutation(n_shards)[:n_val])
        is_val = np.isin(ds.shard, val_shards)
        names = [ds.shard_names[i] for i in val_shards]
        return ds.subset(np.flatnonzero(~is_val)), ds.subset(np.flatnonzero(is_val)), names
    order = rng.permutation(len(ds))
    n_val = 0 if val_frac <= 0 or len(ds) < 2 else min(max(1, round(len(ds) * val_frac)), len(ds) - 1)
    return ds.subset(np.sort(order[n_val:])), ds.subset(np.sort(order[:n_val])), None


def to_device(ds: data_mod.Dataset, device: torch.device, use_weights: bool = True) -> dict[str, torch.Tensor]:
    """A batch as tensors: obs stays uint8 (the model converts only the valid steps), scalars
    float32, actions int64, mask/resets/weights/crowded float32. `weights` is the mask itself
    when the shards have none or use_weights is False; `crowded` is absent without the array."""
    mask = torch.from_numpy(ds.mask).to(device).float()
    b = {
        "obs": torch.from_numpy(ds.obs).to(device),
        "scalars": torch.from_numpy(ds.scalars).to(device),
        "actions": torch.from_numpy(ds.actions).to(device).long(),
        "mask": mask,
        "resets": torch.from_numpy(ds.resets).to(device).float(),
    }
    b["weights"] = (
        torch.from_numpy(ds.weights).to(device) * mask if use_weights and ds.weights is not None else mask
    )
    if ds.crowded is not None:
        b["crowded"] = torch.from_numpy(ds.crowded).to(device).float() * mask
    return b


def masked_loss(logits, actions, weights, label_smoothing):
    """Cross-entropy weighted per step (weights are 0 on padding), normalised by the sum of
    the weights, plus the per-step correctness of the argmax prediction [B,T] (0/1 floats)."""
    ce = F.cross_entropy(
        logits.float().flatten(0, 1), actions.flatten(), reduction="none", label_smoothing=label_smoothing
    )
    w = weights.flatten()
    hit = (logits.argmax(-1) == actions).float()
    return (ce * w).sum() / w.sum().clamp(min=1e-12), hit


def lr_at(update: int, total: int, peak: float, warmup_frac: float) -> float:
    """Linear warm-up then cosine decay to zero over `total` updates."""
    warm = max(1, int(total * warmup_frac))
    if update < warm:
        return peak * (update + 1) / warm
    progress = (update - warm) / max(1, total - warm)
    return peak * 0.5 * (1.0 + math.cos(math.pi * min(progress, 1.0)))


@torch.no_grad()
def evaluate(model, ds, batch, device, autocast, label_smoothing, use_weights=True) -> dict:
    """Metrics over whole sequences (hidden carried through, no truncation).

    val_loss is the unweighted mean cross-entropy over valid steps, val_wloss the weighted
    one (the training objective); val_acc is over all valid steps; with `crowded` in the
    data also val_acc_crowded / val_acc_free (crowded / other steps) and their step counts;
    val_recall[a] is the accuracy on steps where the expert chose action a.
    """
    model.eval()
    sums: dict[str, float] = {}

    def add(key, value):
        sums[key] = sums.get(key, 0.0) + float(value)

    for start in range(0, len(ds), batch):
        b = to_device(ds.subset(np.arange(start, min(start + batch, len(ds)))), device, use_weights)
        hidden = torch.zeros(b["obs"].shape[0], model.config.hidden, device=device)
        with autocast():
            logits, _, _ = model.forward_sequence(
                b["obs"], b["scalars"], b["resets"], hidden, channels_last=True, mask=b["mask"]
            )
        m = b["mask"]
        loss, hit = masked_loss(logits, b["actions"], m, label_smoothing)
        wloss, _ = masked_loss(logits, b["actions"], b["weights"], label_smoothing)
        add("steps", m.sum())
        add("loss", loss * m.sum())
        add("wsum", b["weights"].sum())
        add("wloss", wloss * b["weights"].sum())
        add("hit", (hit * m).sum())
        if "crowded" in b:
            add("crowded", b["crowded"].sum())
            add("hit_crowded", (hit * b["crowded"]).sum())
        for a in range(logits.shape[-1]):
            ma = m * (b["actions"] == a).float()
            add(f"n{a}", ma.sum())
            add(f"hit{a}", (hit * ma).sum())
    model.train()
    steps = max(sums.get("steps", 0.0), 1.0)
    out = {
        "val_loss": sums.get("loss", 0.0) / steps,
        "val_wloss": sums.get("wloss", 0.0) / max(sums.get("wsum", 0.0), 1e-12),
        "val_acc": sums.get("hit", 0.0) / steps,
        "val_steps": int(sums.get("steps", 0.0)),
    }
    if "crowded" in sums:
        crowded, free = sums["crowded"], sums["steps"] - sums["crowded"]
        out["val_acc_crowded"] = sums["hit_crowded"] / crowded if crowded else float("nan")
        out["val_acc_free"] = (sums["hit"] - sums["hit_crowded"]) / free if free else float("nan")
        out["val_crowded_steps"] = int(crowded)
    out["val_recall"] = [
        sums[f"hit{a}"] / sums[f"n{a}"] if sums.get(f"n{a}") else float("nan") for a in range(NUM_ACTIONS)
    ]
    return out


def format_metrics(m: dict) -> str:
    text = f"val loss {m['val_loss']:.4f} acc {m['val_acc']:.4f}"
    if "val_acc_crowded" in m:
        text += f" crowded {m['val_acc_crowded']:.4f} free {m['val_acc_free']:.4f}"
    return text + " recall " + "/".join(f"{r:.2f}" for r in m["val_recall"])


def main(argv=None) -> None:
    args = parse_args(argv)
    command = "python3 -m chs_train.train " + " ".join(shlex.quote(a) for a in (argv or sys.argv[1:]))
    seed_everything(args.seed)
    device = torch.device("cuda" if torch.cuda.is_available() else "cpu")
    if device.type == "cpu":
        torch.set_num_threads(args.threads)

    def autocast():
        return torch.autocast(device_type=device.type, dtype=torch.bfloat16, enabled=not args.no_amp)

    t_start = time.perf_counter()
    ds = data_mod.load(args.data)
    train_ds, val_ds, val_shards = split(ds, args.val_frac, args.seed, args.split)
    del ds
    if args.max_samples is not None and args.max_samples < len(train_ds):
        keep = np.random.default_rng(args.seed + 1).permutation(len(train_ds))[: args.max_samples]
        train_ds = train_ds.subset(np.sort(keep))
    use_weights = not args.no_weights and train_ds.weights is not None
    init = torch.load(args.init, map_location="cpu", weights_only=True) if args.init else None
    if init is not None:
        config = PolicyConfig(**init["config"])
        if config.window != train_ds.window:
            raise SystemExit(f"--init {args.init}: window {config.window}, the data has {train_ds.window}")
    else:
        config = PolicyConfig(
            window=train_ds.window, channels=args.channels, blocks=args.blocks, reduce=args.reduce,
            hidden=args.hidden,
        )
    model = EpomPolicy(config)
    if init is not None:
        model.load_state_dict(init["model"])
        print(f"init: weights of {args.init} (epoch {init.get('epoch')}, val acc {init.get('val_acc')})")
    model = model.to(device).to(memory_format=torch.channels_last)
    print(f"model: {config.to_dict()} params={model.param_count()} device={device} amp={not args.no_amp} "
          f"threads={torch.get_num_threads()}")
    print(
        f"split ({args.split}): {len(train_ds)} train sequences ({train_ds.valid_steps()} steps) / "
        f"{len(val_ds)} val sequences ({val_ds.valid_steps()} steps)"
        + (f", val shards {val_shards}" if val_shards is not None else "")
    )
    print(f"loss weights: {'from the shards' if use_weights else 'none (all valid steps weigh 1)'}")

    opt = torch.optim.AdamW(model.parameters(), lr=args.lr, weight_decay=args.weight_decay)
    steps_t = train_ds.obs.shape[1]
    chunks_per_batch = math.ceil(steps_t / args.chunk)
    batches_per_epoch = math.ceil(len(train_ds) / args.batch)
    total_updates = args.epochs * batches_per_epoch * chunks_per_batch
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    run_info = {
        "command": command,
        "args": vars(args),
        "config": config.to_dict(),
        "params": model.param_count(),
        "device": str(device),
        "threads": torch.get_num_threads(),
        "split": args.split,
        "val_shards": val_shards,
        "train_sequences": len(train_ds),
        "train_steps": train_ds.valid_steps(),
        "val_sequences": len(val_ds),
        "val_steps": val_ds.valid_steps(),
        "loss_weights": use_weights,
        "torch_version": torch.__version__,
    }
    (out / "run.json").write_text(json.dumps(run_info, indent=2) + "\n")
    log = (out / "train_log.jsonl").open("a")
    rng = np.random.default_rng(args.seed)
    update, best, best_record = 0, -1.0, None
    select_key = "val_acc_crowded" if args.select == "crowded" else "val_acc"

    for epoch in range(1, args.epochs + 1):
        t0 = time.perf_counter()
        loss_sum, correct, steps, wsum = 0.0, 0.0, 0.0, 0.0
        order = rng.permutation(len(train_ds))
        for start in range(0, len(train_ds), args.batch):
            b = to_device(train_ds.subset(np.sort(order[start : start + args.batch])), device, use_weights)
            hidden = torch.zeros(b["obs"].shape[0], config.hidden, device=device)
            for c0 in range(0, steps_t, args.chunk):
                # The schedule advances per chunk slot even when the chunk is all padding,
                # so the cosine reaches zero at the last update whatever the lengths are.
                lr = lr_at(update, total_updates, args.lr, args.warmup)
                update += 1
                c = slice(c0, c0 + args.chunk)
                n = b["mask"][:, c].sum().item()
                if n == 0:
                    continue
                for group in opt.param_groups:
                    group["lr"] = lr
                with autocast():
                    logits, _, hidden = model.forward_sequence(
                        b["obs"][:, c], b["scalars"][:, c], b["resets"][:, c], hidden,
                        channels_last=True, mask=b["mask"][:, c],
                    )
                loss, hit = masked_loss(logits, b["actions"][:, c], b["weights"][:, c], args.label_smoothing)
                opt.zero_grad(set_to_none=True)
                loss.backward()
                torch.nn.utils.clip_grad_norm_(model.parameters(), args.grad_clip)
                opt.step()
                hidden = hidden.detach()
                w = b["weights"][:, c].sum().item()
                loss_sum, wsum = loss_sum + loss.item() * w, wsum + w
                correct, steps = correct + (hit * b["mask"][:, c]).sum().item(), steps + n
        elapsed = time.perf_counter() - t0
        metrics = (
            evaluate(model, val_ds, args.batch, device, autocast, args.label_smoothing, use_weights)
            if len(val_ds)
            else {"val_loss": float("nan"), "val_acc": float("nan")}
        )
        record = {
            "epoch": epoch,
            "updates": update,
            "train_loss": loss_sum / max(wsum, 1e-12),
            "train_acc": correct / max(steps, 1.0),
            **metrics,
            "lr": lr,
            "steps_per_s": steps / elapsed,
            "train_s": elapsed,
            "epoch_s": time.perf_counter() - t0,
            "wall_s": time.perf_counter() - t_start,
        }
        print(
            f"epoch {epoch}/{args.epochs}: train loss {record['train_loss']:.4f} acc {record['train_acc']:.4f} | "
            + (format_metrics(metrics) if len(val_ds) else "no val")
            + f" | lr {lr:.2e} | {record['steps_per_s']:.0f} steps/s | {record['epoch_s']:.0f} s"
            + f" (wall {record['wall_s']:.0f} s)"
        )
        log.write(json.dumps(record) + "\n")
        log.flush()
        val_acc = metrics["val_acc"]
        score = metrics.get(select_key, val_acc)
        checkpoint = {
            "config": config.to_dict(),
            "model": model.state_dict(),
            "epoch": epoch,
            "val_acc": val_acc,
            "val_acc_crowded": metrics.get("val_acc_crowded"),
            "val_shards": val_shards,
            "params": model.param_count(),
            "command": command,
        }
        torch.save(checkpoint, out / "last.pt")
        # NaN (no validation set) never compares greater, so fall back to "latest is best".
        if not score <= best:
            best, best_record = score, record
            torch.save(checkpoint, out / "best.pt")
    log.close()
    print(
        f"checkpoints: {out / 'last.pt'}, {out / 'best.pt'} (best {select_key} {best:.4f} at epoch "
        f"{best_record['epoch'] if best_record else '?'}); wall {time.perf_counter() - t_start:.0f} s"
    )


if __name__ == "__main__":
    main()

"""Behaviour cloning of the expert's actions with truncated BPTT through the GRU.

Each batch is B whole sequences [B, T]. They are cut into chunks of --chunk steps; one
optimiser update is made per chunk, and the hidden state is carried into the next chunk
detached (truncated BPTT), so memory is bounded by the chunk while the state still sees the
whole sequence, as it will at inference. The hidden state is zeroed wherever `resets` is 1
and the loss counts only steps where `mask` is 1.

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
from .model import EpomPolicy, PolicyConfig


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
    p.add_argument("--max-samples", type=int, default=None, help="use at most this many sequences")
    p.add_argument("--val-frac", type=float, default=0.1, help="fraction of sequences held out")
    p.add_argument("--threads", type=int, default=2, help="CPU threads (ignored on CUDA)")
    p.add_argument("--no-amp", action="store_true", help="train in float32 instead of bf16 autocast")
    return p.parse_args(argv)


def seed_everything(seed: int) -> None:
    random.seed(seed)
    np.random.seed(seed)
    torch.manual_seed(seed)


def split(ds: data_mod.Dataset, val_frac: float, seed: int):
    """Seeded split by whole sequence (at least one each way when val_frac > 0 and N >= 2)."""
    order = np.random.default_rng(seed).permutation(len(ds))
    n_val = 0 if val_frac <= 0 or len(ds) < 2 else min(max(1, round(len(ds) * val_frac)), len(ds) - 1)
    return ds.subset(np.sort(order[n_val:])), ds.subset(np.sort(order[:n_val]))


def to_device(ds: data_mod.Dataset, device: torch.device) -> dict[str, torch.Tensor]:
    """A batch as tensors; obs and scalars float32, actions int64, mask/resets float32."""
    return {
        "obs": torch.from_numpy(ds.obs).to(device).float(),
        "scalars": torch.from_numpy(ds.scalars).to(device),
        "actions": torch.from_numpy(ds.actions).to(device).long(),
        "mask": torch.from_numpy(ds.mask).to(device).float(),
        "resets": torch.from_numpy(ds.resets).to(device).float(),
    }


def masked_loss(logits, actions, mask, label_smoothing):
    """Mean cross-entropy over valid steps, plus the number of correct argmax predictions."""
    ce = F.cross_entropy(
        logits.float().flatten(0, 1), actions.flatten(), reduction="none", label_smoothing=label_smoothing
    )
    m = mask.flatten()
    correct = ((logits.argmax(-1).flatten() == actions.flatten()).float() * m).sum()
    return (ce * m).sum() / m.sum().clamp(min=1.0), correct


def lr_at(update: int, total: int, peak: float, warmup_frac: float) -> float:
    """Linear warm-up then cosine decay to zero over `total` updates."""
    warm = max(1, int(total * warmup_frac))
    if update < warm:
        return peak * (update + 1) / warm
    progress = (update - warm) / max(1, total - warm)
    return peak * 0.5 * (1.0 + math.cos(math.pi * min(progress, 1.0)))


@torch.no_grad()
def evaluate(model, ds, batch, device, autocast, label_smoothing):
    """Loss and accuracy over whole sequences (hidden carried through, no truncation)."""
    model.eval()
    loss_sum, correct, steps = 0.0, 0.0, 0.0
    for start in range(0, len(ds), batch):
        b = to_device(ds.subset(np.arange(start, min(start + batch, len(ds)))), device)
        hidden = torch.zeros(b["obs"].shape[0], model.config.hidden, device=device)
        with autocast():
            logits, _, _ = model.forward_sequence(
                b["obs"], b["scalars"], b["resets"], hidden, channels_last=True
            )
        loss, c = masked_loss(logits, b["actions"], b["mask"], label_smoothing)
        n = b["mask"].sum().item()
        loss_sum, correct, steps = loss_sum + loss.item() * n, correct + c.item(), steps + n
    model.train()
    return loss_sum / max(steps, 1.0), correct / max(steps, 1.0)


def main(argv=None) -> None:
    args = parse_args(argv)
    command = "python3 -m chs_train.train " + " ".join(shlex.quote(a) for a in (argv or sys.argv[1:]))
    seed_everything(args.seed)
    device = torch.device("cuda" if torch.cuda.is_available() else "cpu")
    if device.type == "cpu":
        torch.set_num_threads(args.threads)

    def autocast():
        return torch.autocast(device_type=device.type, dtype=torch.bfloat16, enabled=not args.no_amp)

    ds = data_mod.load(args.data, args.max_samples)
    train_ds, val_ds = split(ds, args.val_frac, args.seed)
    config = PolicyConfig(
        window=ds.window, channels=args.channels, blocks=args.blocks, reduce=args.reduce, hidden=args.hidden
    )
    model = EpomPolicy(config).to(device).to(memory_format=torch.channels_last)
    print(f"model: {config.to_dict()} params={model.param_count()} device={device} amp={not args.no_amp}")
    print(f"split: {len(train_ds)} train / {len(val_ds)} val sequences")

    opt = torch.optim.AdamW(model.parameters(), lr=args.lr, weight_decay=args.weight_decay)
    steps_t = ds.obs.shape[1]
    chunks_per_batch = math.ceil(steps_t / args.chunk)
    batches_per_epoch = math.ceil(len(train_ds) / args.batch)
    total_updates = args.epochs * batches_per_epoch * chunks_per_batch
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    log = (out / "train_log.jsonl").open("a")
    rng = np.random.default_rng(args.seed)
    update, best_acc = 0, -1.0

    for epoch in range(1, args.epochs + 1):
        t0 = time.perf_counter()
        loss_sum, correct, steps = 0.0, 0.0, 0.0
        order = rng.permutation(len(train_ds))
        for start in range(0, len(train_ds), args.batch):
            b = to_device(train_ds.subset(np.sort(order[start : start + args.batch])), device)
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
                        b["obs"][:, c], b["scalars"][:, c], b["resets"][:, c], hidden, channels_last=True
                    )
                loss, cor = masked_loss(logits, b["actions"][:, c], b["mask"][:, c], args.label_smoothing)
                opt.zero_grad(set_to_none=True)
                loss.backward()
                torch.nn.utils.clip_grad_norm_(model.parameters(), args.grad_clip)
                opt.step()
                hidden = hidden.detach()
                loss_sum, correct, steps = loss_sum + loss.item() * n, correct + cor.item(), steps + n
        elapsed = time.perf_counter() - t0
        val_loss, val_acc = (
            evaluate(model, val_ds, args.batch, device, autocast, args.label_smoothing)
            if len(val_ds)
            else (float("nan"), float("nan"))
        )
        record = {
            "epoch": epoch,
            "updates": update,
            "train_loss": loss_sum / max(steps, 1.0),
            "train_acc": correct / max(steps, 1.0),
            "val_loss": val_loss,
            "val_acc": val_acc,
            "lr": lr,
            "steps_per_s": steps / elapsed,
        }
        print(
            f"epoch {epoch}/{args.epochs}: train loss {record['train_loss']:.4f} acc {record['train_acc']:.3f} | "
            f"val loss {val_loss:.4f} acc {val_acc:.3f} | lr {lr:.2e} | {record['steps_per_s']:.0f} steps/s"
        )
        log.write(json.dumps(record) + "\n")
        log.flush()
        checkpoint = {
            "config": config.to_dict(),
            "model": model.state_dict(),
            "epoch": epoch,
            "val_acc": val_acc,
            "params": model.param_count(),
            "command": command,
        }
        torch.save(checkpoint, out / "last.pt")
        # NaN (no validation set) never compares greater, so fall back to "latest is best".
        if not val_acc <= best_acc:
            best_acc = val_acc
            torch.save(checkpoint, out / "best.pt")
    log.close()
    print(f"checkpoints: {out / 'last.pt'}, {out / 'best.pt'} (best val acc {best_acc:.3f})")


if __name__ == "__main__":
    main()

#!/usr/bin/env bash
# End-to-end smoke test of the training pipeline, no Rust needed, well under a minute on 2 cores:
#   1. synthetic shards without the optional arrays (24 sequences in 4 shards, ~290 steps)
#      -> 2 BC updates, validation on 1 held-out shard;
#   2. the same with the optional `crowded` and `weights` arrays -> 2 weighted BC updates,
#      validation reporting crowded accuracy (checked in train_log.jsonl);
#   3. a directory mixing shards with and without `weights` must be rejected;
#   4. ONNX export of run 2 with the ONNX Runtime parity checks (batches 1, 3, 17 and a
#      12-step rollout) -> fixture replay -> latency bench at batch 128 on one thread.
# Everything is written to a fresh temp dir (never to models/), removed at the end unless
# SMOKE_KEEP=1. Any failed check makes the script exit non-zero.
#
#   bash training/smoke.sh
set -euo pipefail
cd "$(dirname "$0")"
start=$(date +%s.%N)
work=$(mktemp -d "${TMPDIR:-/tmp}/chs-smoke.XXXXXX")
if [[ "${SMOKE_KEEP:-0}" == 1 ]]; then echo "smoke: keeping $work"; else trap 'rm -rf "$work"' EXIT; fi

# 4 shards of 6, --val-frac 0.25 holds out 1 shard: 18 train sequences / batch 12 = 2
# batches, chunk 16 = T: exactly 2 optimiser updates per run.
common=(--epochs 1 --batch 12 --chunk 16 --val-frac 0.25 --seed 0 --threads 1)
python3 -m chs_train.synthetic --out "$work/plain" --sequences 24 --steps 16 --shards 4 --seed 0
python3 -m chs_train.train --data "$work/plain" --out "$work/run-plain" "${common[@]}"

# Threshold 0: any other agent in view makes a step crowded, so the synthetic set has some.
python3 -m chs_train.synthetic --out "$work/extras" --sequences 24 --steps 16 --shards 4 --seed 0 \
    --extras --crowd-threshold 0
python3 -m chs_train.train --data "$work/extras" --out "$work/run-extras" "${common[@]}"
python3 - "$work" <<'PY'
import json, math, sys
work = sys.argv[1]
plain = json.loads(open(f"{work}/run-plain/train_log.jsonl").readline())
extras = json.loads(open(f"{work}/run-extras/train_log.jsonl").readline())
assert "val_acc_crowded" not in plain, plain
assert extras["val_crowded_steps"] > 0 and 0 <= extras["val_acc_crowded"] <= 1, extras
assert math.isfinite(extras["val_acc_free"]), extras
run = json.load(open(f"{work}/run-extras/run.json"))
assert run["loss_weights"] and run["split"] == "shard" and len(run["val_shards"]) == 1, run
print(f"smoke: crowded path OK (val acc {extras['val_acc']:.3f}, crowded {extras['val_acc_crowded']:.3f} "
      f"on {extras['val_crowded_steps']} steps, val shard {run['val_shards']})")
PY

# A DAgger-style continuation: training resumes from a checkpoint's weights (its
# architecture wins over the flags), and the first validation of the resumed run equals
# the checkpoint's last one when the data and split are the same and the lr is zero.
python3 -m chs_train.train --data "$work/extras" --out "$work/run-init" "${common[@]}" \
    --channels 8 --lr 0 --init "$work/run-extras/last.pt"
python3 - "$work" <<'PY'
import json, sys
work = sys.argv[1]
a = json.loads(open(f"{work}/run-extras/train_log.jsonl").readline())
b = json.loads(open(f"{work}/run-init/train_log.jsonl").readline())
run = json.load(open(f"{work}/run-init/run.json"))
assert run["config"]["channels"] == 32, run["config"]
assert abs(a["val_loss"] - b["val_loss"]) < 1e-6, (a["val_loss"], b["val_loss"])
print(f"smoke: --init resumes the checkpoint (val loss {b['val_loss']:.5f} both)")
PY

mkdir "$work/mixed"
cp "$work/plain/shard-00000.npz" "$work/extras/shard-00001.npz" "$work/mixed/"
if python3 -m chs_train.train --data "$work/mixed" --out "$work/run-mixed" "${common[@]}" 2> "$work/mixed.err"; then
    echo "smoke: FAILED, a mix of shards with and without weights was accepted" >&2; exit 1
fi
grep -q "do not" "$work/mixed.err" && echo "smoke: mixed shards rejected: $(tail -1 "$work/mixed.err")"

python3 -m chs_train.export --checkpoint "$work/run-extras/last.pt" \
    --out "$work/epom.onnx" --fixture "$work/epom_fixture.json"
python3 -m chs_train.replay "$work/epom_fixture.json" "$work/epom.onnx"
python3 -m chs_train.bench --onnx "$work/epom.onnx" --runs 20 --warmup 3
# The int8 copy; a few synthetic steps leave the logits nearly flat, so its action agreement
# with float32 is not judged here (the shipped model's is, by the quantize step itself).
python3 -m chs_train.quantize --source "$work/epom.onnx" --out "$work/epom-int8.onnx" \
    --fixture "$work/epom-int8_fixture.json" --min-agreement 0
python3 -m chs_train.replay "$work/epom-int8_fixture.json" "$work/epom-int8.onnx"

echo "smoke: OK in $(python3 -c "print(f'{$(date +%s.%N) - $start:.1f}')") s"

#!/usr/bin/env bash
# Regenerates the shipped policy models/epom.onnx (+ models/epom.json, models/epom_fixture.json)
# from scratch, with exactly the commands that made it (behaviour cloning, then one DAgger
# round):
#
#   1. build chs                      cargo build --release
#   2. expert data (LaCAM, ~1.6 M steps)
#        ./target/release/chs dataset --out training/runs/data-v1 --episodes 400 --episodes-per-shard 25
#   3. behaviour cloning, 1 CPU thread, seed 0 (about 25 min on the 2-core dev VM)
#        cd training && python3 -m chs_train.train --data runs/data-v1 --out runs/epom-v1 --epochs 6 \
#            --seed 0 --threads 1 --channels 32 --blocks 0 --reduce 8 --hidden 256
#   4. ONNX export of the BC model with the parity checks (the student of the DAgger round)
#        python3 -m chs_train.export --checkpoint runs/epom-v1/best.pt --out runs/epom-v1/epom.onnx ...
#   5. one DAgger round (training/dagger.sh, about 11 min): the BC policy drives 100 episodes
#      (the expert with probability 0.3 per step), LaCAM labels the states, the shards join
#      data-v1, and 2 epochs continue from the BC weights at lr 3e-4 (2 threads)
#        bash training/dagger.sh    (ROUND=1 STUDENT=runs/epom-v1/epom.onnx INIT=runs/epom-v1/best.pt)
#   6. the round's model becomes models/epom.onnx (+ its metadata and fixture), then checks:
#      the fixture replayed, ONNX Runtime latency at batch 128 on one thread
#
# Usage (from anywhere):
#   bash training/reproduce.sh
# Environment knobs (all default off): SKIP_BUILD=1 reuses target/release/chs; SKIP_DATA=1
# reuses an existing training/runs/data-v1 instead of regenerating it.
#
# Needs: cargo, and the Python packages of training/requirements.txt. Step 2 overwrites
# training/runs/data-v1 (its shards and manifest are deleted first so that no stale shard of
# an earlier, larger run is mixed in); step 3 deletes training/runs/epom-v1 first (train.py
# appends to its log). The numbers in models/README.md came from this script's commands.
# Training is bit-reproducible on the dev VM (two short runs with the same seed and --threads 1
# gave identical weights; the full 25-minute run was not repeated); bf16 training on another
# CPU (without AMX, or with another oneDNN) may round differently and end with slightly
# different weights. That `chs dataset` regenerates bit-identical shards (it is seeded from
# first_seed 0) was not re-checked here.
set -euo pipefail
repo="$(cd "$(dirname "$0")/.." && pwd)"
cd "$repo"
start=$(date +%s)

if [[ "${SKIP_BUILD:-0}" != 1 ]]; then
    cargo build --release
fi

if [[ "${SKIP_DATA:-0}" != 1 ]]; then
    rm -f training/runs/data-v1/shard-*.npz training/runs/data-v1/manifest.json
    ./target/release/chs dataset --out training/runs/data-v1 --episodes 400 --episodes-per-shard 25
fi

cd "$repo/training"
rm -rf runs/epom-v1
python3 -m chs_train.train --data runs/data-v1 --out runs/epom-v1 --epochs 6 \
    --seed 0 --threads 1 --channels 32 --blocks 0 --reduce 8 --hidden 256
python3 -m chs_train.export --checkpoint runs/epom-v1/best.pt \
    --out runs/epom-v1/epom.onnx --fixture runs/epom-v1/epom_fixture.json
python3 -m chs_train.evaluate --onnx runs/epom-v1/epom.onnx --data runs/data-v1 --json runs/epom-v1/onnx_eval.json

cd "$repo"
ROUND=1 STUDENT=training/runs/epom-v1/epom.onnx INIT=training/runs/epom-v1/best.pt \
    PREV=training/runs/data-v1 bash training/dagger.sh
cp training/runs/epom-r1/epom.onnx training/runs/epom-r1/epom.json \
    training/runs/epom-r1/epom_fixture.json models/
cd "$repo/training"
python3 -m chs_train.replay "$repo/models/epom_fixture.json"
python3 -m chs_train.bench --onnx "$repo/models/epom.onnx" --rounds 5 --json runs/epom-r1/latency.jsonl
# The shipped default: the int8 copy (GRU lowered to matrix products, int8 weights), checked
# against the float32 model (chs_train/quantize.py); it needs ONNX Runtime only.
python3 -m chs_train.quantize --source "$repo/models/epom.onnx" --out "$repo/models/epom-int8.onnx" \
    --fixture "$repo/models/epom-int8_fixture.json"

echo "reproduce: models/epom.onnx and models/epom-int8.onnx rebuilt in $(( $(date +%s) - start )) s"

#!/usr/bin/env bash
# Regenerates the shipped policy models/epom.onnx (+ models/epom.json, models/epom_fixture.json)
# from scratch, with exactly the commands that made it:
#
#   1. build chs                      cargo build --release
#   2. expert data (LaCAM, ~1.6 M steps)
#        ./target/release/chs dataset --out training/runs/data-v1 --episodes 400 --episodes-per-shard 25
#   3. behaviour cloning, 1 CPU thread, seed 0 (about 25 min on the 2-core dev VM)
#        cd training && python3 -m chs_train.train --data runs/data-v1 --out runs/epom-v1 --epochs 6 \
#            --seed 0 --threads 1 --channels 32 --blocks 0 --reduce 8 --hidden 256
#   4. ONNX export with the ONNX Runtime parity checks (fails unless within 1e-5)
#        python3 -m chs_train.export --checkpoint runs/epom-v1/best.pt      (writes <repo>/models/)
#   5. checks of the result: float32 ONNX accuracy on the held-out shards, and ONNX Runtime
#      latency at batch 128 on one thread (written to training/runs/epom-v1/)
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
python3 -m chs_train.export --checkpoint runs/epom-v1/best.pt
python3 -m chs_train.replay "$repo/models/epom_fixture.json"
python3 -m chs_train.evaluate --onnx "$repo/models/epom.onnx" --data runs/data-v1 --json runs/epom-v1/onnx_eval.json
python3 -m chs_train.bench --onnx "$repo/models/epom.onnx" --rounds 5 --json runs/epom-v1/latency.jsonl

echo "reproduce: models/epom.onnx rebuilt in $(( $(date +%s) - start )) s"

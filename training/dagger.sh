#!/usr/bin/env bash
# One DAgger round on top of the behaviour-cloned policy: the current policy drives in the
# simulator (the expert, full-information LaCAM, drives instead with probability BETA per
# step), the expert labels every state the policy visited, those shards are added to the
# behaviour-cloning data, and training continues from the current weights. The candidate is
# exported next to the shipped model (not over it): compare it with `chs bench` before
# copying it to models/.
#
#   bash training/dagger.sh                 # round 1 from runs/epom-v1 and models/epom.onnx
#   ROUND=2 STUDENT=training/runs/epom-r1/epom.onnx INIT=training/runs/epom-r1/best.pt \
#     PREV=training/runs/agg-r1 bash training/dagger.sh
#
# Knobs: EPISODES (student episodes, default 100), BETA (0.3), EPOCHS (2), LR (3e-4),
# THREADS (2). Needs target/release/chs (cargo build --release) and training/requirements.txt.
set -euo pipefail
repo="$(cd "$(dirname "$0")/.." && pwd)"
cd "$repo"
ROUND=${ROUND:-1}
STUDENT=${STUDENT:-models/epom.onnx}
INIT=${INIT:-training/runs/epom-v1/best.pt}
PREV=${PREV:-training/runs/data-v1}
EPISODES=${EPISODES:-100}
BETA=${BETA:-0.3}
EPOCHS=${EPOCHS:-2}
LR=${LR:-3e-4}
THREADS=${THREADS:-2}
runs=training/runs
start=$(date +%s)

# 1. The student's states, labelled by the expert (seeds far from data-v1's 0..399).
rm -rf "$runs/dagger-r$ROUND"
./target/release/chs dataset --out "$runs/dagger-r$ROUND" --episodes "$EPISODES" \
    --first-seed $((100000 * ROUND)) --episodes-per-shard 25 --student "$STUDENT" --beta "$BETA"

# 2. The aggregate: every earlier shard plus this round's (links, prefixed so names differ).
agg="$runs/agg-r$ROUND"
rm -rf "$agg" && mkdir -p "$agg"
for f in "$PREV"/*.npz; do ln -s "$(realpath "$f")" "$agg/prev-$(basename "$f")"; done
for f in "$runs/dagger-r$ROUND"/*.npz; do ln -s "$(realpath "$f")" "$agg/r$ROUND-$(basename "$f")"; done

# 3. Training continues from the current weights, at a lower learning rate.
cd training
rm -rf "runs/epom-r$ROUND"
python3 -m chs_train.train --data "runs/agg-r$ROUND" --out "runs/epom-r$ROUND" --epochs "$EPOCHS" \
    --lr "$LR" --seed "$ROUND" --threads "$THREADS" --init "../$INIT"

# 4. Export with the parity checks, next to the checkpoint.
python3 -m chs_train.export --checkpoint "runs/epom-r$ROUND/best.pt" \
    --out "runs/epom-r$ROUND/epom.onnx" --fixture "runs/epom-r$ROUND/epom_fixture.json"
echo "dagger: round $ROUND candidate training/runs/epom-r$ROUND/epom.onnx in $(( $(date +%s) - start )) s"

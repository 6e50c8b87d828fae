#!/usr/bin/env bash
# End-to-end smoke test of the training pipeline, no Rust needed, well under a minute on 2 cores:
#   synthetic shards (24 sequences, ~290 steps) -> 2 BC updates -> ONNX export with the
#   ONNX Runtime parity checks (batches 1, 3, 17 and a 12-step rollout) -> fixture replay.
# Everything is written to a fresh temp dir (never to models/), removed at the end unless
# SMOKE_KEEP=1. Any failed check makes the script exit non-zero.
#
#   bash training/smoke.sh
set -euo pipefail
cd "$(dirname "$0")"
start=$(date +%s.%N)
work=$(mktemp -d "${TMPDIR:-/tmp}/chs-smoke.XXXXXX")
if [[ "${SMOKE_KEEP:-0}" == 1 ]]; then echo "smoke: keeping $work"; else trap 'rm -rf "$work"' EXIT; fi

python3 -m chs_train.synthetic --out "$work/data" --sequences 24 --steps 16 --seed 0
# 18 train sequences / batch 12 = 2 batches, chunk 16 = T: exactly 2 optimiser updates.
python3 -m chs_train.train --data "$work/data" --out "$work/run" \
    --epochs 1 --batch 12 --chunk 16 --val-frac 0.25 --seed 0
python3 -m chs_train.export --checkpoint "$work/run/last.pt" \
    --out "$work/epom.onnx" --fixture "$work/epom_fixture.json"
python3 -m chs_train.replay "$work/epom_fixture.json" "$work/epom.onnx"

echo "smoke: OK in $(python3 -c "print(f'{$(date +%s.%N) - $start:.1f}')") s"

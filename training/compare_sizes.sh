#!/usr/bin/env bash
# The size comparison behind models/README.md ("Latency and why this size"): each size
# trained the same short way (2 epochs on the same seeded 10,000 training sequences of
# runs/data-v1, the same 2 held-out shards, seed 0, 1 thread, one run at a time; 2-7 min
# each on the dev VM), then ONNX Runtime latency at batch 128 on one thread for all of them
# (median of 5 interleaved rounds of 200 runs). Writes training/runs/sizes/.
#
#   bash training/compare_sizes.sh                      # the sizes of the table
#   SPECS="32,0,8,256 16,1,4,128" bash training/compare_sizes.sh
#   EXTRA="--no-weights" SUFFIX=-noweights SPECS=32,0,8,256 bash training/compare_sizes.sh
set -euo pipefail
cd "$(dirname "$0")"
out=runs/sizes
mkdir -p "$out"
ckpts=()
for spec in ${SPECS:-32,2,4,128 16,1,4,128 32,0,8,128 16,0,8,128 8,1,4,128 32,0,8,256}; do
    IFS=, read -r C K R H <<< "$spec"
    name="c${C}k${K}r${R}h${H}${SUFFIX:-}"
    rm -rf "$out/$name"
    # shellcheck disable=SC2086
    python3 -m chs_train.train --data runs/data-v1 --out "$out/$name" \
        --epochs 2 --max-samples 10000 --seed 0 --threads 1 \
        --channels "$C" --blocks "$K" --reduce "$R" --hidden "$H" ${EXTRA:-} > "$out/$name.log" 2>&1
    grep "epoch 2/2" "$out/$name.log"
    ckpts+=(--checkpoint "$out/$name/best.pt")
done
python3 -m chs_train.bench "${ckpts[@]}" --rounds 5 --json "$out/latency.jsonl"

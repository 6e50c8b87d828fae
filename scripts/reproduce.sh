#!/usr/bin/env bash
# Regenerates docs/results.md (and the charts in docs/charts/) from scratch: the paper's
# 40x40 grid for every engine policy, under POGEMA's `priority` and `soft` collisions.
# About 3 minutes on 2 cores.
set -euo pipefail
cd "$(dirname "$0")/.."
cargo build --release --quiet
out=$(mktemp -d)
for c in priority soft; do
  ./target/release/chs bench --size 40 --density 0,0.15,0.3 --agents 8,16,32,64,128 --seeds 100 \
    --policy dstar,astar-replan,pibt,lacam --collision "$c" --json "$out/grid40-$c.json" \
    --plot docs/charts/$c >/dev/null
done
python3 scripts/results.py docs/results.md "$out/grid40-priority.json" "$out/grid40-soft.json"
echo "wrote docs/results.md"

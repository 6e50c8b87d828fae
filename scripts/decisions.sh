#!/usr/bin/env bash
# Records the decisions of a fixed set of `chs bench` runs, timings left out, so that a
# refactoring can show that it changed no decision: run it before and after, then compare.
#   bash scripts/decisions.sh OUT_DIR          # writes OUT_DIR/<run>.json
#   bash scripts/decisions.sh --compare A B    # exit 1 and the differing runs if any
# The set covers every collision system, both arrival rules that stay or leave, lifelong
# fleets, delays, partial knowledge, the network in the loop, the never-stuck fallback, and
# 1,000 robots on a MovingAI warehouse (about a minute on 2 cores). A run under a step
# budget depends on the clock and is not part of it.
set -euo pipefail
cd "$(dirname "$0")/.."
normalise() { # drops what depends on the clock or the machine: timings, memory peaks
  python3 - "$1" "$2" <<'EOF'
import json, re, sys
d = json.load(open(sys.argv[1]))
def keep(k):
    return not re.search(r"(_ms|ms_|rss|seconds|_s$|elapsed|wall)", k)
def clean(x):
    if isinstance(x, dict):
        return {k: clean(v) for k, v in sorted(x.items()) if keep(k)}
    if isinstance(x, list):
        return [clean(v) for v in x]
    return x
json.dump(clean(d["episodes"]), open(sys.argv[2], "w"), indent=0, sort_keys=True)
EOF
}
if [ "${1:-}" = --compare ]; then
  a=$2 b=$3 bad=0
  for f in "$a"/*.json; do
    n=$(basename "$f")
    if ! cmp -s "$f" "$b/$n"; then
      echo "differs: $n"
      bad=1
    fi
  done
  [ "$bad" = 0 ] && echo "decisions identical: $(ls "$a" | wc -l) runs"
  exit $bad
fi
out=${1:?usage: scripts/decisions.sh OUT_DIR | --compare A B}
mkdir -p "$out"
. scripts/target-dir.sh
cargo build --release --quiet --bin chs
chs=$(chs_bin release)
export ORT_DYLIB_PATH=${ORT_DYLIB_PATH:-$PWD/.ort/lib/libonnxruntime.so.1.32.0}
MAPS=${MAPS:-../shared/maps}
tmp=$(mktemp -d)
trap 'rm -rf "$tmp"' EXIT
run() { # name, then chs bench arguments
  local name=$1; shift
  echo "== $name" >&2
  $chs bench --threads 1 --json "$tmp/$name.json" "$@" >/dev/null
  normalise "$tmp/$name.json" "$out/$name.json"
}
t40=(--size 40 --density 0,0.15,0.3 --agents 8,16,32,64,128)
run t40 "${t40[@]}" --seeds 10 --policy chs,pibt,lacam
run t40soft "${t40[@]}" --seeds 5 --policy chs,pibt,lacam --collision soft
run t40sim --size 40 --density 0.3 --agents 64,128 --seeds 10 --policy chs --collision simultaneous
run t40bb --size 40 --density 0.3 --agents 32,64 --seeds 10 --policy chs,pibt,lacam --collision block-both
run t20 --size 20 --density 0,0.3 --agents 8,16,32,64 --seeds 10 --policy chs,pibt,lacam
run stay --size 40 --density 0.3 --agents 64,128 --seeds 10 --policy chs,pibt --on-target nothing
run staysim --size 40 --density 0.3 --agents 64,128 --seeds 10 --policy chs --on-target nothing --collision simultaneous
run delay --size 40 --density 0.3 --agents 64,128 --seeds 10 --policy chs --collision simultaneous --delay 0.3
run local --size 40 --density 0.3 --agents 32,64 --seeds 5 --policy chs --knowledge local
run learned --size 40 --density 0.3 --agents 64 --seeds 5 --policy chs,chs-pibt,chs-expert --crowd-policy learned
run choice --size 40 --density 0.3 --agents 64 --seeds 5 --policy chs --ranking choice --no-swap
run inherit-off --size 40 --density 0.3 --agents 64 --seeds 5 --policy chs --no-inherit
life=(--on-target restart --obs-radius 5 --max-steps 256 --map "$MAPS/wfi_warehouse.pogema.txt" --agents 128,192 --seeds 4)
run life-soft "${life[@]}" --collision soft --policy chs,pibt,lacam
run life-priority "${life[@]}" --collision priority --policy chs
run wh1000 --map "$MAPS/warehouse-20-40-10-2-2.map" --scen "$MAPS/warehouse-20-40-10-2-2-even-2.scen" \
  --agents 1000 --seeds 1 --policy chs
echo "decisions of $(ls "$out" | wc -l) runs in $out" >&2

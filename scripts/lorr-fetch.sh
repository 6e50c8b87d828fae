#!/usr/bin/env bash
# Puts the League of Robot Runners 2023 instances where `chs bench --lorr-instance` and
# scripts/reproduce.sh look for them, and checks them. The data is never part of this
# project (docs/lorr.md).
#
#   bash scripts/lorr-fetch.sh ARCHIVE [DEST]
#
# ARCHIVE: a copy of https://github.com/MAPF-Competition/Benchmark-Archive, either a
#   checkout (a folder holding "2023 Competition") or its git directory (a bare or partial
#   clone: files are exported with `git show`, and blobs the copy lacks are listed and
#   skipped). Default: $LORR_ARCHIVE.
# DEST: where the "2023 Competition" folder goes. Default: $LORR_DATA, else ../lorr-data
#   beside the checkout (outside the project, like ../shared/maps).
#
# Then: chs bench --policy chs --lorr-instance \
#   "$DEST/2023 Competition/Main Round Evaluation Instances/random.domain/MR23-I-03.json"
set -euo pipefail
cd "$(dirname "$0")/.."
ARCHIVE=${1:-${LORR_ARCHIVE:-}}
DEST=${2:-${LORR_DATA:-../lorr-data}}
ROUND="2023 Competition"
if [ -z "$ARCHIVE" ]; then
  echo "usage: bash scripts/lorr-fetch.sh ARCHIVE [DEST]" >&2
  echo "  ARCHIVE: a clone of https://github.com/MAPF-Competition/Benchmark-Archive" >&2
  echo "  (git clone --depth 1 https://github.com/MAPF-Competition/Benchmark-Archive), or set LORR_ARCHIVE" >&2
  exit 2
fi
mkdir -p "$DEST"
missing=()
if [ -d "$ARCHIVE/$ROUND" ]; then
  echo "copying $ARCHIVE/$ROUND to $DEST" >&2
  cp -r "$ARCHIVE/$ROUND" "$DEST/"
elif git -C "$ARCHIVE" rev-parse --git-dir >/dev/null 2>&1; then
  echo "exporting $ROUND from the git directory $ARCHIVE to $DEST" >&2
  while IFS= read -r -d '' f; do
    mkdir -p "$DEST/$(dirname "$f")"
    if ! git -C "$ARCHIVE" show "HEAD:$f" > "$DEST/$f.part" 2>/dev/null; then
      rm -f "$DEST/$f.part"
      missing+=("$f")
      continue
    fi
    mv "$DEST/$f.part" "$DEST/$f"
  done < <(git -C "$ARCHIVE" ls-tree -r -z --name-only HEAD -- "$ROUND")
else
  echo "$ARCHIVE is neither a checkout holding \"$ROUND\" nor a git directory of the archive" >&2
  exit 1
fi
for f in "${missing[@]}"; do echo "not in this copy of the archive: $f" >&2; done
# The check: every instance JSON with the three files it names, and the best-known zips.
python3 - "$DEST/$ROUND" <<'EOF'
import json, os, sys
root = sys.argv[1]
complete, incomplete = [], []
for dirpath, _, files in sorted(os.walk(root)):
    for name in sorted(files):
        if not name.endswith(".json") or name == "simulation_time.json":
            continue
        try:
            inst = json.load(open(os.path.join(dirpath, name)))
            need = [inst["mapFile"], inst["agentFile"], inst["taskFile"]]
        except (ValueError, KeyError):
            continue
        lacking = [n for n in need if not os.path.isfile(os.path.join(dirpath, n))]
        (incomplete if lacking else complete).append((name, lacking))
print(f"{len(complete)} instances complete under {root}", file=sys.stderr)
for name, lacking in incomplete:
    print(f"incomplete: {name} lacks {', '.join(lacking)}", file=sys.stderr)
best = os.path.join(root, "Main Round Evaluation Instances", "best_solutions")
if os.path.isdir(best):
    have = sorted(f for f in os.listdir(best) if f.endswith(".json.zip"))
    print(f"best-known solutions: {', '.join(have) or 'none'}", file=sys.stderr)
if not complete:
    sys.exit("no complete instance: is this the Benchmark-Archive?")
EOF

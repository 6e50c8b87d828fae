#!/usr/bin/env bash
# The League of Robot Runners 2023 section of docs/results.md (issue 33, docs/lorr.md):
# the Main Round's random-32-32-20 instances (MR23-I-03 .. I-08 without I-06, which is a
# warehouse) at the competition's 1 s limit and at a 100 ms tick, PIBT beside them, every
# 1 s output replayed by scripts/lorr_check.py; the Example Instances of the same map for
# the variants tried (tuned there, reported on the Main Round). Prints the section's
# markdown; scripts/reproduce.sh appends it. LARGE=1 adds the Main Round's Paris instances
# (MR23-I-01, I-02) at 1 s.
#
# Exits 3, saying where the data should be, when the archive is not at $LORR_DATA
# (default ../lorr-data; bash scripts/lorr-fetch.sh ARCHIVE puts it there).
set -euo pipefail
cd "$(dirname "$0")/.."
. scripts/target-dir.sh
chs=${CHS:-$(chs_bin release)}
MODEL=${MODEL:-models/epom-int8.onnx}
LORR_DATA=${LORR_DATA:-../lorr-data}
root="$LORR_DATA/2023 Competition"
mr="$root/Main Round Evaluation Instances"
ei="$root/Example Instances/random.domain"
if ! [ -f "$mr/random.domain/MR23-I-03.json" ] || ! [ -f "$ei/EI23-random_100.json" ]; then
  echo "no LoRR 2023 instances under $root: bash scripts/lorr-fetch.sh ARCHIVE puts them there (docs/lorr.md)" >&2
  exit 3
fi
out=${OUT:-$(mktemp -d)}
mkdir -p "$out/outputs"
list() { # folder, then files: a comma-separated list for --lorr-instance
  local d=$1 s="" f; shift
  for f in "$@"; do s+="${s:+,}$d/$f"; done
  echo "$s"
}
random=(MR23-I-04 MR23-I-03 MR23-I-05 MR23-I-07 MR23-I-08)
main=$(list "$mr/random.domain" "${random[@]/%/.json}")
ex=$(list "$ei" EI23-random_{20,50,100,200,400,600,800}.json)
run() { # name, then chs bench arguments
  local name=$1; shift
  echo "== lorr $name" >&2
  "$chs" bench --model "$MODEL" --json "$out/$name.json" "$@" >/dev/null
}
run mr-1s --policy chs --lorr-instance "$main" --lorr-output "$out/outputs"
run mr-100ms --policy chs --lorr-instance "$main" --lorr-tick-ms 100
run mr-pibt --policy pibt --lorr-instance "$main"
# Robots that turn (--motion rotate, LoRR's own model: the comparison the best-known
# counts are for), at 1 s and 100 ms, PIBT under the same rule beside them.
mkdir -p "$out/outputs-rot"
run mr-rot-1s --policy chs --motion rotate --lorr-instance "$main" --lorr-output "$out/outputs-rot"
run mr-rot-100ms --policy chs --motion rotate --lorr-instance "$main" --lorr-tick-ms 100
run mr-rot-pibt --policy pibt --motion rotate --lorr-instance "$main"
# The variants tried on the Example Instances (1,000 steps each, seeds 0-2 for chs).
tune=()
for v in "chs" "chs --first-seed 1" "chs --first-seed 2" "chs --flow 0.5" \
  "chs --flow 0.5 --first-seed 1" "chs --flow 0.5 --first-seed 2" "chs --flow 2" "chs --flow 0" \
  "chs --flow-refresh 1" "chs --flow-refresh 1 --first-seed 1" "chs --flow-refresh 1 --first-seed 2" \
  "chs --no-swap" "pibt"; do
  name="ei-$(echo "$v" | tr ' ' '_' | tr -d '-')"
  read -r -a args <<< "$v"
  run "$name" --policy "${args[@]}" --lorr-instance "$ex" --max-steps 1000
  tune+=("$out/$name.json")
done
# A variant whose every seed beat the defaults' best run on the Example Instances is run on
# the Main Round beside them (the tuning's choice; the defaults stay the defaults).
tuning=$(python3 scripts/lorr_results.py --sums "${tune[@]}")
chosen=$(echo "$tuning" | sed -n 's/^chosen: //p')
tuned=()
if [ "$chosen" != none ]; then
  IFS=';' read -r -a picks <<< "$chosen"
  for k in "${!picks[@]}"; do
    read -r -a args <<< "${picks[$k]}"
    run "mr-tuned-$k" "${args[@]}" --lorr-instance "$main"
    tuned+=("$out/mr-tuned-$k.json")
  done
fi
large=()
if [ "${LARGE:-0}" = 1 ]; then
  run mr-paris-1s --policy chs --lorr-instance "$(list "$mr/city.domain" MR23-I-01.json MR23-I-02.json)"
  large+=("$out/mr-paris-1s.json")
fi
checks="" rotchecks=""
for f in "${random[@]}"; do
  checks+="- $f: $(python3 scripts/lorr_check.py "$mr/random.domain/$f.json" "$out/outputs/$f-output.json")"$'\n'
  rotchecks+="- $f: $(python3 scripts/lorr_check.py "$mr/random.domain/$f.json" "$out/outputs-rot/$f-output.json")"$'\n'
done
cat <<EOF

## League of Robot Runners 2023: the Main Round's random instances (grid moves)

The 2023 Main Round's random-32-32-20 instances (100 to 800 robots on 819 free cells),
played by the competition's rules (\`chs bench --lorr-instance\`, docs/lorr.md): the
\`roundrobin\` task rule, the Start-Kit's validity check (an invalid joint action is an
all-wait step: \`refused steps\`), a plan later than the tick costing a timestep without
moves per tick missed (\`late steps\`), steps from the archive's \`simulation_time.json\`,
and the best-known errands read from the archive's \`best_solutions\` at run time. **Without
rotations**: our robots move in four directions, the best-known runs had to turn in place
(LoRR 2023's action model), so the ratios are not a fair comparison; they are the
reference for the rotating model. Tuned on the Example Instances of the same map (below),
reported here. One run per instance (seed 0); with a budget, decisions depend on the
machine's speed. Machine: $(nproc) cores.

At the competition's limit, 1 s a step (the step budget is the tick):
$(python3 scripts/lorr_results.py "$out/mr-1s.json")

At a 100 ms tick (the step budget 100 ms):
$(python3 scripts/lorr_results.py "$out/mr-100ms.json")

$(if [ ${#tuned[@]} -gt 0 ]; then echo "The variants chosen on the Example Instances (below), 1 s:"; python3 scripts/lorr_results.py "${tuned[@]}"; echo; fi)
The full-information PIBT, for reference:
$(python3 scripts/lorr_results.py "$out/mr-pibt.json")

Each 1 s run's output JSON (the Start-Kit's format, action model \`MAPF\`), replayed by
\`scripts/lorr_check.py\` (the Start-Kit's rules written again: every executed joint action
valid, the tasks recounted):

$checks
### With rotations (\`--motion rotate\`, the model the best-known runs had)

Every robot starts facing east (the Start-Kit's orientation 0) and turns a quarter a step;
chs plans cells, ranking moves by progress plus the turns they cost, and
\`motion::realize\` makes them \`forward\` / turn commands (docs/results.md, "Robots that
turn"). Nothing was tuned for rotation on these instances.

At 1 s:
$(python3 scripts/lorr_results.py "$out/mr-rot-1s.json")

At a 100 ms tick:
$(python3 scripts/lorr_results.py "$out/mr-rot-100ms.json")

The full-information PIBT under the same rule (no turn costs in its ranking), for reference:
$(python3 scripts/lorr_results.py "$out/mr-rot-pibt.json")

Each 1 s output (action model \`MAPF_T\`, the letters \`F\`, \`R\`, \`C\`, \`W\`), replayed by
\`scripts/lorr_check.py\`:

$rotchecks
EOF
if [ ${#large[@]} -gt 0 ]; then
  echo "The Main Round's Paris instances (city.domain), 1 s:"
  python3 scripts/lorr_results.py "${large[@]}"
  echo
fi
cat <<EOF
Not run here: the 10,000-robot warehouse and sortation instances (MR23-I-06, I-10: 5,000
steps each; their best-known solutions are missing from the copy this was measured on),
brc202d with 6,500 robots (MR23-I-09: its task file is missing from that copy)$([ ${#large[@]} -gt 0 ] || echo ", and
Paris (MR23-I-01, I-02; \`LARGE=1\` runs them)").

The variants tried on the Example Instances (random-32-32-20, 1,000 steps, 1 s; the Main
Round above runs the defaults):
$(echo "$tuning" | grep -v '^chosen: ')

Chosen for the Main Round: ${chosen}.
EOF

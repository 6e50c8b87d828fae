#!/usr/bin/env bash
# Regenerates docs/results.md and docs/charts/ from scratch with the shipped model.
# QUICK=1 runs 10 seeds per cell instead of 100 (a smoke run, not for the document).
set -euo pipefail
cd "$(dirname "$0")/.."
. scripts/target-dir.sh
SEEDS=${SEEDS:-100}
# Ablations and the 80x80 maps use fewer instances per cell to keep the run near 30 minutes.
ABL_SEEDS=${ABL_SEEDS:-50}
MODEL=${MODEL:-models/epom-int8.onnx}
[ "${QUICK:-0}" = 1 ] && SEEDS=10 && ABL_SEEDS=5
cargo build --release --quiet
chs=$(chs_bin release)
out=$(mktemp -d)
trap 'rm -rf "$out"' EXIT
rm -rf docs/charts && mkdir -p docs/charts
bench() { # seeds, name, then chs bench arguments
  local seeds=$1 name=$2; shift 2
  echo "== $name ($seeds seeds)" >&2
  $chs bench --model "$MODEL" --seeds "$seeds" --json "$out/$name.json" --plot "docs/charts/$name" "$@" >/dev/null
}
run() { bench "$SEEDS" "$@"; }
abl() { bench "$ABL_SEEDS" "$@"; }
# The paper's 40x40 table: the hybrid, the policy alone and D* Lite alone, POGEMA's
# default collision system; then the full-information references.
run chs40 --size 40 --density 0,0.15,0.3 --agents 8,16,32,64,128 --policy chs,epom,dstar --compare-paper
run ref40 --size 40 --density 0,0.15,0.3 --agents 8,16,32,64,128 --policy pibt,lacam,astar-replan --compare-paper
run ref40soft --size 40 --density 0,0.15,0.3 --agents 8,16,32,64,128 --policy pibt,lacam --collision soft --compare-paper
# The same cells on other instances (seeds 100-199): the defaults were tuned on seeds
# from 1000 on (1000-1299, checked on 2000-2299), and this shows how far the table's
# numbers carry.
bench "$SEEDS" heldout40 --first-seed 100 --size 40 --density 0.3 --agents 64,128 --policy chs,pibt,lacam
# What the network costs and buys (issues 15 and 20), on 400 instances of each of the two
# hardest cells that no tuning and no choice of default used (seeds 3000-3399; the network's
# variants were chosen on seeds 100-499, the experts were tried on 1000-1099): the default
# (no network, ties drawn uniformly), the network breaking the ties (the default until
# 2026-12-22; int8, only tied agents), for every crowded agent, the float32 model, and what
# a network could buy at best: full-information LaCAM or PIBT deciding where the network
# would (chs-expert, chs-pibt), breaking the ties or proposing a move the inheritance
# verifies (--ranking proposal), beside the network proposing.
NET_SEEDS=${NET_SEEDS:-400}
[ "${QUICK:-0}" = 1 ] && NET_SEEDS=10
netrows=()
for cell in "40 128" "20 64"; do
  read -r size agents <<< "$cell"
  net=(--first-seed 3000 --size "$size" --density 0.3 --agents "$agents")
  bench "$NET_SEEDS" "net$size" "${net[@]}" --policy chs
  bench "$NET_SEEDS" "net$size-ties" "${net[@]}" --policy chs --crowd-policy learned --label "network breaks ties"
  bench "$NET_SEEDS" "net$size-every" "${net[@]}" --policy chs --crowd-policy learned --network-ties-only false --label "network for every crowded agent"
  MODEL=models/epom.onnx bench "$NET_SEEDS" "net$size-f32" "${net[@]}" --policy chs --crowd-policy learned --label "float32 network breaks ties"
  bench "$NET_SEEDS" "net$size-lacam" "${net[@]}" --policy chs-expert --label "LaCAM (full information) breaks ties"
  bench "$NET_SEEDS" "net$size-pibt" "${net[@]}" --policy chs-pibt --label "PIBT (full information) breaks ties"
  bench "$NET_SEEDS" "net$size-propose" "${net[@]}" --policy chs --crowd-policy learned --ranking proposal --label "network proposes"
  bench "$NET_SEEDS" "net$size-lacam-propose" "${net[@]}" --policy chs-expert --ranking proposal --label "LaCAM proposes"
  bench "$NET_SEEDS" "net$size-pibt-propose" "${net[@]}" --policy chs-pibt --ranking proposal --label "PIBT proposes"
  rows=""
  for v in "" -ties -every -f32 -lacam -pibt -propose -lacam-propose -pibt-propose; do
    rows+="${rows:++}$out/net$size$v.json"
  done
  netrows+=("$rows")
done
# The hardest cell again with a longer step limit (not the paper's protocol): do the
# failures there clear slowly or lock for good?
run long40 --size 40 --density 0.3 --agents 128 --policy chs,pibt --max-steps 1000 --label "1000-step limit"
# The hybrid without the crowd switch (loops and missing paths still hand over to the
# policy).
run chs40-loops --size 40 --density 0,0.15,0.3 --agents 8,16,32,64,128 --policy chs --crowd-threshold 100000 --label "no crowd switch" --compare-paper
# The paper's 20x20 figure.
run chs20 --size 20 --density 0,0.15,0.3 --agents 4,8,16,32,64 --policy chs,epom,dstar
# Shared-map ablation on 80x80 at 30 %.
for k in full shared local; do
  abl "map80-$k" --size 80 --density 0.3 --agents 8,32,128 --policy chs --knowledge "$k" --label "knowledge $k"
done
# Loop-detection ablation, hidden-state upkeep and shield on 40x40 at 30 %.
abl loop40-off --size 40 --density 0.3 --agents 8,16,32,64,128 --policy chs --no-loop-detection --label "no loop detection"
abl upkeep40-all --size 40 --density 0.3 --agents 8,16,32,64,128 --policy chs --crowd-policy learned --upkeep all --label "upkeep all"
abl inherit40-off --size 40 --density 0.3 --agents 8,16,32,64,128 --policy chs --no-inherit --label "waits, no inheritance"
abl shield40-off --size 40 --density 0.3 --agents 8,16,32,64,128 --policy chs --no-inherit --no-shield --label "no shield, no inheritance"
abl learned40 --size 40 --density 0.3 --agents 8,16,32,64,128 --policy chs --crowd-policy learned --label "network breaks ties"
abl choice40 --size 40 --density 0.3 --agents 8,16,32,64,128 --policy chs --ranking choice --label "own choice first"
abl guide40-off --size 40 --density 0.3 --agents 8,16,32,64,128 --policy chs --crowd-policy learned --ranking choice --guidance 1 --label "own choice first, unguided policy (the paper's EPOM)"
abl retry40-off --size 40 --density 0.3 --agents 8,16,32,64,128 --policy chs --no-retry --label "no retry of refused moves"
abl reshuffle40-off --size 40 --density 0.3 --agents 8,16,32,64,128 --policy chs --no-reshuffle --label "no reshuffle"
abl swap40-off --size 40 --density 0.3 --agents 8,16,32,64,128 --policy chs --no-swap --label "no swap"
abl flow40-off --size 40 --density 0.3 --agents 8,16,32,64,128 --policy chs --flow 0 --label "no contraflow"
abl nearer40-off --size 40 --density 0.3 --agents 8,16,32,64,128 --policy chs --no-nearer-first --label "no nearer-first"
abl argmax40 --size 40 --density 0.3 --agents 8,16,32,64,128 --policy chs,epom --crowd-policy learned --sampling argmax --label "argmax"
abl chs40soft --size 40 --density 0,0.15,0.3 --agents 8,16,32,64,128 --policy chs,epom,dstar --collision soft --label "soft"
# Real robots (simultaneous execution): the paper's table planned for robots that move at
# once, and the 30 %, 64-agent cell with robots failing to move at random or frozen.
run trains40 --size 40 --density 0,0.15,0.3 --agents 8,16,32,64,128 --policy chs --collision simultaneous --label simultaneous
run delay40-0 --size 40 --density 0.3 --agents 64 --policy chs,pibt --collision simultaneous --label "no delay"
run delay40-1 --size 40 --density 0.3 --agents 64 --policy chs,pibt --collision simultaneous --delay 0.1 --label "delay 0.1"
run delay40-3 --size 40 --density 0.3 --agents 64 --policy chs,pibt --collision simultaneous --delay 0.3 --label "delay 0.3"
run freeze40-4 --size 40 --density 0.3 --agents 64 --policy chs,pibt --collision simultaneous --freeze 4 --label "freeze 4"
# Arrived robots stay on their goals (on_target nothing, as on a real floor) and the robots
# move at once: success is every robot on its goal at the same time.
run stay40 --size 40 --density 0,0.15,0.3 --agents 8,16,32,64,128 --policy chs,pibt --on-target nothing --collision simultaneous --label "arrived robots stay"
# The same under sequential execution (POGEMA's priority rule), and without the
# never-stuck fallback (#30), which only fleets whose arrived robots stay use.
run stay40seq --size 40 --density 0,0.15,0.3 --agents 8,16,32,64,128 --policy chs --on-target nothing --collision priority --label "arrived robots stay, sequential"
# Robots that turn (#33, --motion rotate: a heading, forward and quarter turns, each a
# step): the paper's 40x40 table under both executions, delays, and the 30 % / 128 cell
# with a longer step limit.
run rot40seq --size 40 --density 0,0.15,0.3 --agents 8,16,32,64,128 --policy chs --motion rotate --collision priority
run rot40sim --size 40 --density 0,0.15,0.3 --agents 8,16,32,64,128 --policy chs --motion rotate --collision simultaneous
run rot40-d1 --size 40 --density 0.3 --agents 64,128 --policy chs --motion rotate --collision simultaneous --delay 0.1 --label "rotate, delay 0.1"
run rot40-d3 --size 40 --density 0.3 --agents 64,128 --policy chs --motion rotate --collision simultaneous --delay 0.3 --label "rotate, delay 0.3"
run rot40-long --size 40 --density 0.3 --agents 128 --policy chs --motion rotate --collision priority --max-steps 1000 --label "rotate, 1000-step limit"
abl stay40-norescue --size 40 --density 0.3 --agents 8,16,32,64,128 --policy chs --on-target nothing --collision simultaneous --no-rescue --label "arrived robots stay, no fallback"
# Lifelong (--on-target restart, #20): throughput, step times and memory. One worker thread
# and one process per policy, so that each episode's peak RSS is its own. POGEMA's
# wfi_warehouse with its start and target pools (pogema-benchmark's protocol: soft
# collisions, R = 5, 256 steps), a MovingAI warehouse (goals anywhere in the component,
# POGEMA's rule without pools), and a generated LoRR-style 140x500 floor with 1,000 robots
# fetching at racks and delivering at stations. The maps come from ../shared/maps.
LIFE_SEEDS=${LIFE_SEEDS:-32}
[ "${QUICK:-0}" = 1 ] && LIFE_SEEDS=4
MAPS=${MAPS:-../shared/maps}
life() { # seeds, name, then chs bench arguments
  local seeds=$1 name=$2; shift 2
  echo "== $name ($seeds seeds, lifelong)" >&2
  $chs bench --model "$MODEL" --seeds "$seeds" --threads 1 --on-target restart --collision soft \
    --obs-radius 5 --max-steps 256 --json "$out/$name.json" "$@" >/dev/null
}
lifelong=()
if [ -f "$MAPS/wfi_warehouse.pogema.txt" ] && [ -f "$MAPS/warehouse-10-20-10-2-1.map" ]; then
  for p in chs pibt; do
    life "$LIFE_SEEDS" "life-wfi-$p" --map "$MAPS/wfi_warehouse.pogema.txt" --agents 32,64,96,128,160,192 --policy "$p"
    life 8 "life-wh-$p" --map "$MAPS/warehouse-10-20-10-2-1.map" --agents 128,256,512 --policy "$p"
  done
  # The network in the loop (issue 15 asks for 5 % more throughput from it).
  life "$LIFE_SEEDS" life-wfi-learned --map "$MAPS/wfi_warehouse.pogema.txt" --agents 64,128,192 --policy chs \
    --crowd-policy learned --label "network breaks ties"
  # Options ranked by progress class alone, ties drawn (the default until 2026-12-22).
  life "$LIFE_SEEDS" life-wfi-ungraded --map "$MAPS/wfi_warehouse.pogema.txt" --agents 64,128,192 --policy chs \
    --graded false --label "ungraded, the default until 2026-12-22"
  lifelong+=("Lifelong on POGEMA's wfi_warehouse (soft collisions, radius 5, 256 steps, its start and target pools)=$out/life-wfi-chs.json+$out/life-wfi-learned.json+$out/life-wfi-ungraded.json+$out/life-wfi-pibt.json")
  lifelong+=("Lifelong on the MovingAI warehouse-10-20-10-2-1 (soft, radius 5, 256 steps, 8 seeds)=$out/life-wh-chs.json+$out/life-wh-pibt.json")
else
  echo "== lifelong sections skipped: no $MAPS/wfi_warehouse.pogema.txt or warehouse-10-20-10-2-1.map" >&2
fi
for p in chs pibt; do
  life 1 "life-lorr-$p" --lorr 140x500 --agents 1000 --policy "$p"
done
lifelong+=("Lifelong on a generated LoRR-style 140x500 warehouse, 1,000 robots (soft, radius 5, 256 steps, one seed)=$out/life-lorr-chs.json+$out/life-lorr-pibt.json")
# Under a deadline (#20): wfi_warehouse with a 5 ms step budget, and 10,000 robots on the
# LoRR-style floor with 500 ms (decisions then depend on the machine's speed).
if [ -f "$MAPS/wfi_warehouse.pogema.txt" ]; then
  life "$LIFE_SEEDS" life-wfi-budget --map "$MAPS/wfi_warehouse.pogema.txt" --agents 128,192 --policy chs \
    --step-budget-ms 5 --label "step budget 5 ms"
  lifelong+=("Lifelong on wfi_warehouse with a 5 ms step budget=$out/life-wfi-budget.json")
fi
# Robots that turn on wfi_warehouse, under both executions (not soft: a turning fleet's
# answers are checked for collisions under the rules a controller carries them out by).
if [ -f "$MAPS/wfi_warehouse.pogema.txt" ]; then
  for c in priority simultaneous; do
    echo "== life-wfi-rot-$c ($LIFE_SEEDS seeds, lifelong, rotate)" >&2
    $chs bench --model "$MODEL" --seeds "$LIFE_SEEDS" --threads 1 --on-target restart --collision "$c" \
      --obs-radius 5 --max-steps 256 --map "$MAPS/wfi_warehouse.pogema.txt" --agents 128,192 --policy chs \
      --motion rotate --json "$out/life-wfi-rot-$c.json" >/dev/null
  done
  lifelong+=("Robots that turn, lifelong wfi_warehouse, sequential (priority; the published rows are for robots that do not turn)=$out/life-wfi-rot-priority.json")
  lifelong+=("Robots that turn, lifelong wfi_warehouse, simultaneous (the published rows are for robots that do not turn)=$out/life-wfi-rot-simultaneous.json")
fi
life 1 life-lorr-10k --lorr 140x500 --agents 10000 --policy chs --step-budget-ms 500 --label "step budget 500 ms"
lifelong+=("Lifelong on the LoRR-style 140x500 warehouse, 10,000 robots, 500 ms step budget (one seed)=$out/life-lorr-10k.json")
python3 scripts/results.py docs/results.md \
  "CHS on 40x40 (the paper's table)=$out/chs40.json,docs/charts/chs40" \
  "Other instances (seeds 100-199), 40x40, 30 %=$out/heldout40.json" \
  "The network's part, 40x40, 30 %, 128 agents, 400 new instances (seeds 3000-3399)=${netrows[0]}" \
  "The network's part, 20x20, 30 %, 64 agents, 400 new instances (seeds 3000-3399)=${netrows[1]}" \
  "The 30 % cell with a 1000-step limit (not the paper's protocol)=$out/long40.json" \
  "CHS without the crowd switch on 40x40=$out/chs40-loops.json,docs/charts/chs40-loops" \
  "Full-information references on 40x40=$out/ref40.json" \
  "Full-information references on 40x40, soft collisions=$out/ref40soft.json" \
  "20x20 (the paper's figure)=$out/chs20.json,docs/charts/chs20" \
  "Shared-map ablation, 80x80, 30 %: full=$out/map80-full.json" \
  "Shared-map ablation, 80x80, 30 %: shared=$out/map80-shared.json" \
  "Shared-map ablation, 80x80, 30 %: local=$out/map80-local.json" \
  "Loop detection off, 40x40, 30 %=$out/loop40-off.json" \
  "The network in the loop with hidden-state upkeep for every agent, 40x40, 30 %=$out/upkeep40-all.json" \
  "Waits instead of priority inheritance, 40x40, 30 %=$out/inherit40-off.json" \
  "Shield and inheritance off, 40x40, 30 %=$out/shield40-off.json" \
  "The network breaking the ties in crowds (the default until 2026-12-22), 40x40, 30 %=$out/learned40.json" \
  "Inheritance ranking each agent's own choice first, 40x40, 30 %=$out/choice40.json" \
  "The network's own choice first, without D* Lite's guidance of the policy, 40x40, 30 %=$out/guide40-off.json" \
  "Inheritance without retrying refused moves, 40x40, 30 %=$out/retry40-off.json" \
  "Inheritance without reshuffling stalled priorities, 40x40, 30 %=$out/reshuffle40-off.json" \
  "Inheritance without nearer-goal-first, 40x40, 30 %=$out/nearer40-off.json" \
  "Inheritance without the swap technique, 40x40, 30 %=$out/swap40-off.json" \
  "Progress ranked by D* Lite's costs instead of contraflow-aware distances, 40x40, 30 %=$out/flow40-off.json" \
  "The network in the loop, argmax instead of sampled actions, 40x40, 30 %=$out/argmax40.json" \
  "The whole 40x40 grid under soft collisions=$out/chs40soft.json" \
  "Trains: chs planned for simultaneous execution, 40x40=$out/trains40.json" \
  "Real robots failing to move, 40x40, 30 %, 64 agents, simultaneous execution: no delay=$out/delay40-0.json" \
  "Real robots failing to move: each robot fails a step with probability 0.1=$out/delay40-1.json" \
  "Real robots failing to move: each robot fails a step with probability 0.3=$out/delay40-3.json" \
  "Real robots failing to move: 4 robots frozen for 20 steps each=$out/freeze40-4.json" \
  "Arrived robots stay on their goals (on_target nothing), simultaneous execution, 40x40=$out/stay40.json" \
  "Arrived robots stay on their goals, sequential execution, 40x40=$out/stay40seq.json" \
  "Arrived robots stay on their goals, without the never-stuck fallback, 40x40, 30 %=$out/stay40-norescue.json" \
  "Robots that turn, sequential execution (priority), 40x40=$out/rot40seq.json" \
  "Robots that turn, simultaneous execution, 40x40=$out/rot40sim.json" \
  "Robots that turn, simultaneous, 30 %, each robot fails a step with probability 0.1=$out/rot40-d1.json" \
  "Robots that turn, simultaneous, 30 %, each robot fails a step with probability 0.3=$out/rot40-d3.json" \
  "Robots that turn, 30 %, 128 agents, sequential, 1000-step limit (not the paper's protocol)=$out/rot40-long.json" \
  "${lifelong[@]}"
# From outside (#30): real POGEMA generates, executes and scores each episode, chs plans
# over REST through the Python adapter (seeds 9000-9099, nothing known up front). Needs
# the client's venv with pogema (bash clients/python/test.sh makes it).
PY=.tools/pyclient/bin/python
if [ -x "$PY" ] && "$PY" -c 'import pogema' 2>/dev/null; then
  pb() { # name, then pogema_bench arguments
    local name=$1; shift
    echo "== pogema $name ($SEEDS seeds)" >&2
    "$PY" scripts/pogema_bench.py --seeds "$SEEDS" --first-seed 9000 --unknown-map \
      --json "$out/pogema-$name.json" "$@" >/dev/null
  }
  pb seq40 --density 0,0.15,0.3 --agents 8,16,32,64,128
  pb seq20 --size 20 --density 0,0.15,0.3 --agents 8,16,32,64
  pb nothing40 --density 0,0.15,0.3 --agents 8,16,32,64,128 --on-target nothing
  # Real robots that all move at once: the adapter executes each step (after, delays,
  # collisions counted) on POGEMA's soft rule.
  pb sim40 --density 0,0.15,0.3 --agents 8,16,32,64,128 --execution simultaneous
  pb sim20 --size 20 --density 0,0.15,0.3 --agents 8,16,32,64 --execution simultaneous
  pb simnothing40 --density 0,0.15,0.3 --agents 8,16,32,64,128 --execution simultaneous --on-target nothing
  pb delay01 --density 0.3 --agents 64,128 --execution simultaneous --delay 0.1
  pb delay03 --density 0.3 --agents 64,128 --execution simultaneous --delay 0.3
  # Lifelong through the adapter: POGEMA's own wfi_warehouse episodes (its start and
  # target pools, radius 5, 256 steps), the next target sent in the step report.
  for e in sequential simultaneous; do
    echo "== pogema life-$e ($LIFE_SEEDS seeds)" >&2
    "$PY" scripts/pogema_bench.py --seeds "$LIFE_SEEDS" --first-seed 9000 --unknown-map \
      --map "$MAPS/wfi_warehouse.pogema.txt" --on-target restart --agents 128,192 \
      --execution "$e" --json "$out/pogema-life-$e.json" >/dev/null
  done
  {
    echo
    echo "## Through POGEMA: both executions, played by real POGEMA 1.4.0"
    echo
    echo "\`.tools/pyclient/bin/python scripts/pogema_bench.py --seeds $SEEDS --first-seed 9000 --unknown-map ...\`"
    echo "(POGEMA generates the instances and scores them; chs plans over REST. \`sequential\`: POGEMA"
    echo "executes with its \`priority\` rule. \`simultaneous\`: the adapter executes each step as robots"
    echo "that move at once, a move waiting for the robots its \`after\` names, with \`--delay\` failed"
    echo "moves, every collision counted, on POGEMA's \`soft\` rule. \`moves POGEMA did not carry out\`:"
    echo "agent-steps where POGEMA's executed move differed from the one it was sent.)"
    echo
    python3 scripts/pogema_bench.py --render "$out"/pogema-{seq40,seq20,nothing40,sim40,sim20,simnothing40,delay01,delay03,life-sequential,life-simultaneous}.json
  } >> docs/results.md
else
  echo "== the POGEMA section skipped: run bash clients/python/test.sh once for its venv" >&2
fi
# League of Robot Runners 2023 (#33): the Main Round's random instances by the
# competition's rules, from a copy of the Benchmark-Archive outside the project
# ($LORR_DATA, default ../lorr-data; docs/lorr.md). A step of its own: skipped, saying
# so, when the archive is not there.
set +e
CHS="$chs" MODEL="$MODEL" OUT="$out/lorr" bash scripts/lorr-bench.sh > "$out/lorr.md"
lorr_rc=$?
set -e
case $lorr_rc in
  0) cat "$out/lorr.md" >> docs/results.md ;;
  3) echo "== the LoRR section skipped: no archive at ${LORR_DATA:-../lorr-data} (bash scripts/lorr-fetch.sh ARCHIVE, docs/lorr.md)" >&2 ;;
  *) echo "== the LoRR section failed (exit $lorr_rc)" >&2; exit "$lorr_rc" ;;
esac
echo "wrote docs/results.md (seeds per cell: $SEEDS, ablations: $ABL_SEEDS)" >&2

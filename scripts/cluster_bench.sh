#!/usr/bin/env bash
# Closed-loop durable throughput of 1, 2 and 3 chs nodes sharing one PostgreSQL, on this
# machine (what docs/performance.md reports, "A cluster"): for each node count, fresh
# nodes on a fresh database, THREADS sessions spread over them, stepped as fast as they
# are answered for SECONDS (scripts/store_bench.py), for each KIND; then the 3 nodes again
# through HAProxy (docker/haproxy.cfg), when it is installed.
#   bash scripts/pg.sh bash scripts/cluster_bench.sh [THREADS] [SECONDS] [KINDS]
# Needs the release binary (cargo build --release --bin chs) and CHS_TEST_POSTGRES (pg.sh).
set -euo pipefail
cd "$(dirname "$0")/.."
. scripts/target-dir.sh
THREADS=${1:-16}
SECONDS_EACH=${2:-15}
KINDS=${3:-tiny sim32}
: "${CHS_TEST_POSTGRES:?run through bash scripts/pg.sh}"
BIN=$(chs_bin release)
[ -x "$BIN" ] || { echo "cluster_bench: build $BIN first" >&2; exit 1; }
export ORT_DYLIB_PATH=${ORT_DYLIB_PATH:-$PWD/.ort/lib/libonnxruntime.so.1.32.0}
root=${CHS_TEST_POSTGRES%/*}
port() { python3 -c 'import socket; s=socket.socket(); s.bind(("127.0.0.1", 0)); print(s.getsockname()[1])'; }
pids=()
stop() {
  for p in "${pids[@]}"; do kill -9 "$p" 2>/dev/null || true; wait "$p" 2>/dev/null || true; done
  pids=()
}
trap stop EXIT
run() { # nodes kind [proxy]
  local n=$1 kind=$2 proxy=${3:-} db="chs_bench_$RANDOM$RANDOM" bases=() ports=()
  psql -q "$CHS_TEST_POSTGRES" -c "CREATE DATABASE $db"
  for i in $(seq 1 "$n"); do
    local p; p=$(port); ports+=("$p"); bases+=("http://127.0.0.1:$p")
    CHS_LOG=warn "$BIN" serve --port "$p" --store "$root/$db" --node-id "bench$i" \
      --advertise "http://127.0.0.1:$p" >/dev/null 2>&1 &
    pids+=($!)
  done
  for b in "${bases[@]}"; do
    for _ in $(seq 1 100); do curl -sf "$b/readyz" >/dev/null && break; sleep 0.1; done
  done
  local urls; urls=$(IFS=,; echo "${bases[*]}")
  if [ -n "$proxy" ]; then
    local pp; pp=$(port)
    CHS_PROXY_BIND=127.0.0.1:$pp CHS_NODE1=127.0.0.1:${ports[0]} CHS_NODE2=127.0.0.1:${ports[1]} \
      CHS_NODE3=127.0.0.1:${ports[2]} "$proxy" -db -f docker/haproxy.cfg >/dev/null 2>&1 &
    pids+=($!)
    for _ in $(seq 1 100); do curl -sf "http://127.0.0.1:$pp/readyz" >/dev/null && break; sleep 0.1; done
    urls="http://127.0.0.1:$pp"
  fi
  echo -n "$n node(s)${proxy:+ behind HAProxy}, "
  python3 scripts/store_bench.py "$urls" "$THREADS" "$SECONDS_EACH" "$kind"
  stop
}
echo "cluster_bench: $(date -u +%Y-%m-%d) $(nproc) CPUs, $THREADS sessions, $SECONDS_EACH s each; load $(cut -d' ' -f1-3 /proc/loadavg)"
for kind in $KINDS; do
  for n in 1 2 3; do run "$n" "$kind"; done
  HAPROXY=$(command -v haproxy || ls /usr/sbin/haproxy 2>/dev/null || true)
  [ -n "$HAPROXY" ] && run 3 "$kind" "$HAPROXY"
done

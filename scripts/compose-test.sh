#!/usr/bin/env bash
# The compose deployment on the real Docker Engine, as a user runs it: builds the image
# (the host's release binary on the local base of scripts/docker-base.sh, see
# docker/README.md), `up -d` with a token, waits for the healthcheck, then through the
# published port (on 127.0.0.1 only) creates an external session, steps it 50 times with
# each step streamed on a WebSocket, and checks that the session and every acknowledged
# step survive `restart chs` and a `docker kill` followed by a new container on the same
# volume, that stepping goes on after each, that no token (or a wrong one) gets 401, and
# that `down -v` leaves nothing behind. Bounded: every wait has a timeout, and everything
# after the binary's build a deadline (CHS_COMPOSE_TIMEOUT seconds, default 600); cleans
# up on any exit. Prints SKIP and exits 0 when no Docker Engine answers.
# CHS_RUNTIME_IMAGE=debian:bookworm-slim (or another) uses that base instead of building
# the local one.
set -euo pipefail
cd "$(dirname "$0")/.."
. scripts/target-dir.sh
VENV=.tools/venv
START=$(date +%s)
say() { echo "compose-test: $*"; }
die() { echo "compose-test: FAIL: $*" >&2; exit 1; }
elapsed() { echo "$(( $(date +%s) - START )) s"; }
# Runs a command with at most $1 seconds, and never past the deadline.
bounded() {
  local limit=$1 left=$(( DEADLINE - $(date +%s) ))
  shift
  [ "$left" -gt 0 ] || die "past the deadline (${CHS_COMPOSE_TIMEOUT:-600} s) before: $*"
  [ "$limit" -le "$left" ] || limit=$left
  local rc=0
  timeout --kill-after=10 "$limit" "$@" || rc=$?
  [ "$rc" != 124 ] && [ "$rc" != 137 ] || echo "compose-test: timed out after $limit s: $*" >&2
  return "$rc"
}

if ! command -v docker >/dev/null || ! timeout 30 docker info >/dev/null 2>&1; then
  say "SKIP: no Docker Engine answers (docker info failed); the compose deployment was not tested"
  exit 0
fi

# Compose: the docker plugin, else docker-compose, else Debian's package.
if docker compose version >/dev/null 2>&1; then
  COMPOSE=(docker compose)
elif command -v docker-compose >/dev/null; then
  COMPOSE=(docker-compose)
elif [ "$(id -u)" = 0 ] && command -v apt-get >/dev/null; then
  say "installing Debian's docker-compose (apt-get)"
  { timeout 300 apt-get install -y -q docker-compose >/dev/null 2>&1 \
    || { timeout 300 apt-get update -q >/dev/null && timeout 300 apt-get install -y -q docker-compose >/dev/null; }; } \
    || die "no Compose: apt-get install docker-compose failed; install the docker compose plugin or docker-compose"
  COMPOSE=(docker-compose)
else
  die "no Compose: install the docker compose plugin (docker compose) or docker-compose"
fi
[ -x "$VENV/bin/pip" ] || python3 -m venv "$VENV" || die "python3 -m venv failed: install python3-venv"
"$VENV/bin/python" -c "import websocket" 2>/dev/null \
  || "$VENV/bin/pip" install --quiet websocket-client || die "cannot install websocket-client"

# The image's files: the ONNX Runtime library, the release binary (a no-op when built),
# its copy without debug line tables (64 MB -> 11 MB), and the base image (once).
# (The build is as long as it is, as in the rest of the test command; the deadline
# starts after it.)
bash scripts/setup.sh >/dev/null
cargo build --release --locked --bin chs --quiet
DEADLINE=$(( $(date +%s) + ${CHS_COMPOSE_TIMEOUT:-600} ))
mkdir -p target/docker
if command -v objcopy >/dev/null; then
  objcopy --strip-debug "$(chs_bin release)" target/docker/chs.tmp
else
  cp "$(chs_bin release)" target/docker/chs.tmp
fi
mv target/docker/chs.tmp target/docker/chs
if [ -z "${CHS_RUNTIME_IMAGE:-}" ]; then
  bounded 900 bash scripts/docker-base.sh
  export CHS_RUNTIME_IMAGE=chs-base:bookworm
fi

PORT=$(python3 -c 'import socket; s = socket.socket(); s.bind(("127.0.0.1", 0)); print(s.getsockname()[1])')
PROJECT="chstest$$$(date +%s)"
TMP=$(mktemp -d)
LOG="$TMP/compose.log"
export CHS_TOKENS="compose-test-$RANDOM$RANDOM" CHS_PUBLISH="127.0.0.1:$PORT" \
  CHS_IMAGE=chs:compose-test CHS_BUILD_TARGET=prebuilt CHS_BINARY=target/docker/chs \
  CHS_LOG=warn CHS_DEMO=false
BASE="http://127.0.0.1:$PORT"
dc() { bounded "$1" "${COMPOSE[@]}" -p "$PROJECT" -f docker/docker-compose.yml "${@:2}" >>"$LOG" 2>&1; }
client() { bounded 120 "$VENV/bin/python" scripts/compose_client.py "$1" "$TMP/state.json" "${@:2}"; }
cleanup() {
  local rc=$?
  if [ "$rc" != 0 ]; then
    echo "compose-test: compose output:" >&2; tail -30 "$LOG" >&2 || true
    echo "compose-test: service logs:" >&2
    timeout 30 "${COMPOSE[@]}" -p "$PROJECT" -f docker/docker-compose.yml logs --no-color --tail=30 >&2 2>&1 || true
  fi
  timeout 90 "${COMPOSE[@]}" -p "$PROJECT" -f docker/docker-compose.yml down -v --remove-orphans -t 10 >/dev/null 2>&1 || true
  # Anonymous volumes of replaced containers (there are none while the data directory is
  # on the named volume) carry no project label: remove the ones seen.
  [ -s "$TMP/anon" ] && xargs -r timeout 30 docker volume rm -f <"$TMP/anon" >/dev/null 2>&1 || true
  rm -rf "$TMP"
  exit "$rc"
}
trap cleanup EXIT
trap 'exit 130' INT TERM

container() { "${COMPOSE[@]}" -p "$PROJECT" -f docker/docker-compose.yml ps -q chs 2>/dev/null; }
# Waits until the service's container (whichever runs now) is healthy.
healthy() {
  local cid s until=$(( $(date +%s) + 90 ))
  while [ "$(date +%s)" -lt "$until" ] && [ "$(date +%s)" -lt "$DEADLINE" ]; do
    cid=$(container || true)
    if [ -n "$cid" ]; then
      s=$(docker inspect -f '{{.State.Status}} {{if .State.Health}}{{.State.Health.Status}}{{end}}' "$cid" 2>/dev/null || true)
      case "$s" in
        "running healthy") return 0 ;;
        exited*|dead*|*unhealthy) die "the container is $s" ;;
      esac
    fi
    sleep 1
  done
  die "not healthy within 90 s or by the deadline (last: ${s:-no container})"
}

say "engine $(docker version -f '{{.Server.Version}}'), ${COMPOSE[*]}, project $PROJECT, port $PORT"
t=$(date +%s); dc 600 build || die "the image did not build"
say "image $CHS_IMAGE built ($(( $(date +%s) - t )) s)"
dc 120 up -d || die "up -d failed"
healthy
say "up and healthy ($(elapsed))"

client create "$BASE" "$CHS_TOKENS"
client stream 50

cid=$(container); started=$(docker inspect -f '{{.State.StartedAt}}' "$cid")
dc 90 restart chs || die "restart failed"
[ "$(docker inspect -f '{{.State.StartedAt}}' "$cid")" != "$started" ] || die "restart did not restart"
healthy
say "restarted ($(elapsed))"
client recovered
client stream 5

old=$(container)
docker inspect -f '{{range .Mounts}}{{if eq .Type "volume"}}{{.Name}}{{"\n"}}{{end}}{{end}}' "$old" \
  | grep -v "^${PROJECT}_" >>"$TMP/anon" || true
docker kill "$old" >/dev/null || die "docker kill failed"
bounded 30 bash -c "while [ \"\$(docker inspect -f '{{.State.Running}}' $old)\" = true ]; do sleep 0.5; done" \
  || die "the killed container still runs"
# Back as a new container (anonymous volumes renewed): only the named volume carries data.
dc 120 up -d --force-recreate --renew-anon-volumes || die "up -d after the kill failed"
[ "$(container)" != "$old" ] || die "no new container after the kill"
healthy
say "killed, back as a new container on the volume ($(elapsed))"
client recovered
client stream 5
client auth

dc 90 down -v --remove-orphans -t 10 || die "down -v failed"
filter="label=com.docker.compose.project=$PROJECT"
left="$(docker ps -aq --filter "$filter")$(docker volume ls -q --filter "$filter")$(docker network ls -q --filter "$filter")"
[ -z "$left" ] || die "left after down -v: $left"
! python3 -c "import socket; socket.create_connection(('127.0.0.1', $PORT), 2)" 2>/dev/null \
  || die "port $PORT still answers after down -v"
say "down -v: no container, volume or network left"
say "passed in $(elapsed)"

#!/usr/bin/env bash
# The viewer in a real headless Chromium (Debian's package) against the running server:
# a simulated session's page goes live, its step counter advances, agents move, and a
# screenshot is saved (docs/img/viewer.png, the README's picture; SHOT=path to change).
set -euo pipefail
cd "$(dirname "$0")/.."
. scripts/target-dir.sh
VENV=.tools/venv
SHOT="${SHOT:-target/viewer.png}"
die() { echo "viewer-test: $*" >&2; exit 1; }
if ! command -v chromium >/dev/null; then
  if [ "$(id -u)" = 0 ] && command -v apt-get >/dev/null; then
    apt-get install -y -q chromium >/dev/null || die "apt-get install chromium failed"
  else
    die "chromium not found: install Debian's chromium package (apt-get install chromium)"
  fi
fi
[ -x "$VENV/bin/pip" ] || python3 -m venv "$VENV" || die "python3 -m venv failed: install python3-venv"
"$VENV/bin/python" -c "import websocket" 2>/dev/null \
  || "$VENV/bin/pip" install --quiet websocket-client || die "cannot install websocket-client"
LOG=$(mktemp)
"$(chs_bin debug)" serve --port 0 --ephemeral --log-level warn >"$LOG" 2>&1 &
PID=$!
trap 'kill $PID 2>/dev/null || true; rm -f "$LOG"' EXIT
for _ in $(seq 1 100); do
  URL=$(grep -o 'listening on http://[0-9.:]*' "$LOG" | sed 's/listening on //' || true)
  [ -n "$URL" ] && break
  sleep 0.1
done
[ -n "$URL" ] || die "the server did not start: $(cat "$LOG")"
# 128 agents on an 80 x 80 warehouse, ten steps a second: the size the viewer must handle.
ID=$("$VENV/bin/python" - "$URL" <<'PY'
import json, sys, urllib.request
body = {"name": "viewer test: 128 robots, 80 x 80 warehouse", "world": "simulated",
        "map": {"kind": "generate", "generator": "warehouse", "width": 80, "height": 80},
        "random_agents": {"count": 128, "seed": 4},
        "config": {"on_target": "restart", "max_steps": 0, "step_interval_ms": 100}}
req = urllib.request.Request(sys.argv[1] + "/v1/sessions", data=json.dumps(body).encode(),
                             headers={"content-type": "application/json"})
print(json.load(urllib.request.urlopen(req))["session"]["id"])
PY
)
"$VENV/bin/python" tests/browser/viewer_test.py "$URL" "$ID" "$SHOT"

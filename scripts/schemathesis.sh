#!/usr/bin/env bash
# Property-based API testing: schemathesis (PyPI) generates requests from the live server's
# /openapi.json and checks that nothing answers 5xx and that every response matches the
# document (status codes, content types, headers, bodies); its stateful phase reaches the
# session routes through the links of the create answer.
#
#   bash scripts/schemathesis.sh            # 40 examples per operation (what CI runs)
#   EXAMPLES=500 bash scripts/schemathesis.sh
#
# Needs the debug binary (cargo build) and the ONNX Runtime library (scripts/setup.sh).
set -euo pipefail
cd "$(dirname "$0")/.."
. scripts/target-dir.sh
EXAMPLES="${EXAMPLES:-40}"
# The stateful phase needs more: most generated creates are refused (sizes, fleets), and
# only a session that was created leads its links to the session routes. At 200 (about
# 5 s) every session route was reached with a real session (seed 1, 2026-12-24: remove
# an agent 200, cells 200, map 200, step 409 / 422 from the session, the WebSocket 400
# without an upgrade); at 40 the agent route was not.
STATEFUL_EXAMPLES="${STATEFUL_EXAMPLES:-200}"
VENV=.tools/venv
if [ ! -x "$VENV/bin/schemathesis" ]; then
  python3 -m venv "$VENV" || { echo "error: python3 -m venv failed: install python3-venv" >&2; exit 1; }
  "$VENV/bin/pip" install --quiet "schemathesis==4.32.5" \
    || { echo "error: cannot install schemathesis from PyPI (network?)" >&2; exit 1; }
fi
LOG=$(mktemp)
# Small limits keep the fuzzed sessions cheap; a demo session gives the first phases data.
"$(chs_bin debug)" serve --port 0 --ephemeral --demo --max-sessions 256 --max-cells 4096 --max-agents 64 \
  --log-level warn >"$LOG" 2>&1 &
PID=$!
trap 'kill $PID 2>/dev/null || true; rm -f "$LOG" "${CONF:-}" "${EMPTY:-}"' EXIT
for _ in $(seq 1 100); do
  URL=$(grep -o 'listening on http://[0-9.:]*' "$LOG" | sed 's/listening on //' || true)
  [ -n "$URL" ] && break
  kill -0 $PID 2>/dev/null || { cat "$LOG" >&2; exit 1; }
  sleep 0.1
done
[ -n "$URL" ] || { echo "error: the server did not start" >&2; cat "$LOG" >&2; exit 1; }
CHECKS=not_a_server_error,status_code_conformance,content_type_conformance,response_headers_conformance,response_schema_conformance
# The examples, coverage and fuzzing phases: path parameters point at the demo session and
# one of its agents, so that generated steps, goals and fleet changes reach the session
# logic instead of a 404.
ID=$(grep -o 'sessions/[0-9a-f-]*' "$LOG" | head -1 | sed 's|sessions/||')
CONF=$(mktemp --suffix .toml)
printf '[parameters]\n"path.id" = "%s"\n"path.agent" = "a3"\n' "$ID" >"$CONF"
"$VENV/bin/schemathesis" --config-file "$CONF" run "$URL/openapi.json" --checks "$CHECKS" \
  --phases examples,coverage,fuzzing \
  --max-examples "$EXAMPLES" --workers 1 --seed 1 --suppress-health-check all
# The stateful phase without them: it creates its own sessions and follows the document's
# links from the create answer (the new session's id, its first agent's) to every session
# operation; a fixed id would override the links (and the demo session may be deleted by
# then).
EMPTY=$(mktemp --suffix .toml)
"$VENV/bin/schemathesis" --config-file "$EMPTY" run "$URL/openapi.json" --checks "$CHECKS" \
  --phases stateful \
  --max-examples "$STATEFUL_EXAMPLES" --workers 1 --seed 1 --suppress-health-check all

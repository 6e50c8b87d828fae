#!/usr/bin/env bash
# The Python client's tests against a live `chs serve` (started by the tests themselves):
# REST, idempotent retries, problem+json errors, the WebSocket stream, and POGEMA
# episodes (finish and lifelong) played through the service with the real `pogema` from
# PyPI. Creates or reuses the venv .tools/pyclient (ignored); needs the debug chs binary (cargo's target directory, asked of cargo)
# (`cargo build`, or CHS_BIN=...). Exits non-zero on any failure, and when no test ran.
set -euo pipefail
HERE="$(cd "$(dirname "$0")" && pwd)"
ROOT="$(cd "$HERE/../.." && pwd)"
VENV="$ROOT/.tools/pyclient"
say() { echo "clients/python/test.sh: $*" >&2; }

command -v python3 >/dev/null || { say "python3 is not installed (apt-get install python3 python3-venv)"; exit 1; }
BIN="${CHS_BIN:-$(cd "$ROOT" && . scripts/target-dir.sh && chs_bin debug)}"
[ -x "$BIN" ] || { say "no chs binary at $BIN: run \`cargo build\` first (or set CHS_BIN)"; exit 1; }

if [ ! -x "$VENV/bin/python" ] || ! "$VENV/bin/python" -c 'import sys' 2>/dev/null; then
    rm -rf "$VENV"
    python3 -m venv "$VENV" || { say "could not create a venv at $VENV (apt-get install python3-venv)"; exit 1; }
fi
# Reinstall only when the package's metadata changed (the install is editable, so code
# changes need none); the stamp is the hash of pyproject.toml.
STAMP="$VENV/.chs-client-stamp"
WANT="$(sha256sum "$HERE/pyproject.toml" | cut -d' ' -f1)"
if [ "$(cat "$STAMP" 2>/dev/null)" != "$WANT" ]; then
    if ! "$VENV/bin/python" -m pip install --quiet --disable-pip-version-check \
            -e "$HERE[test]" pytest "pogema==1.4.0" websocket-client; then
        say "pip could not install chs-client's test requirements (pytest, pogema==1.4.0,"
        say "websocket-client) into $VENV: is PyPI reachable from here? (pip's error is above)"
        exit 1
    fi
    echo "$WANT" > "$STAMP"
fi

cd "$HERE"
set +e
CHS_BIN="$BIN" timeout --kill-after=10 900 "$VENV/bin/python" -m pytest -q -p no:cacheprovider tests "$@"
rc=$?
set -e
case $rc in
    0) ;;
    5) say "pytest collected no test: the test files are missing or all deselected"; exit 1 ;;
    124|137) say "the Python client's tests ran past 15 minutes and were stopped"; exit 1 ;;
    *) say "the Python client's tests failed (pytest exit $rc)"; exit "$rc" ;;
esac

#!/usr/bin/env bash
# Runs a command beside a throwaway PostgreSQL server: `bash scripts/pg.sh CMD ARGS...`.
#
# Exists so that the PostgreSQL store's tests run against the real server without a
# system service: a fresh cluster (initdb) in a temporary directory, listening on a free
# loopback port only, trust authentication (nothing else can reach it), started for the
# command and stopped and removed after it, whatever the command's outcome. The command
# gets the server's URL in CHS_TEST_POSTGRES (database `postgres`, user `chs`; tests make
# a database of their own in it).
#
# PostgreSQL comes from Debian's packages (`apt-get install -y postgresql`), installed
# here when it is missing and this runs as root. initdb refuses to run as root, so as
# root the cluster runs as the `postgres` user the package creates. When PostgreSQL cannot
# be installed or started, this prints a SKIP line saying why and exits 0 without running
# the command (CHS_REQUIRE_POSTGRES=1 makes that a failure instead).
set -euo pipefail
cd "$(dirname "$0")/.."
[ $# -gt 0 ] || { echo "usage: bash scripts/pg.sh COMMAND [ARGS...]" >&2; exit 2; }

skip() {
  if [ "${CHS_REQUIRE_POSTGRES:-}" = 1 ]; then
    echo "pg.sh: FAIL: $* (CHS_REQUIRE_POSTGRES=1)" >&2
    exit 1
  fi
  echo "pg.sh: SKIP the PostgreSQL tests: $*" >&2
  exit 0
}

bindir() { ls -d /usr/lib/postgresql/*/bin 2>/dev/null | sort -V | tail -1; }
if [ -z "$(bindir)" ] || [ ! -x "$(bindir)/initdb" ]; then
  if [ "$(id -u)" = 0 ] && command -v apt-get >/dev/null; then
    echo "pg.sh: PostgreSQL is not installed; installing Debian's postgresql package" >&2
    { apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq postgresql; } >&2 \
      || skip "apt-get install -y postgresql failed (no network to Debian's packages?)"
  else
    skip "PostgreSQL is not installed: install Debian's postgresql package (apt-get install -y postgresql) as root"
  fi
fi
BIN=$(bindir)
[ -x "$BIN/initdb" ] && [ -x "$BIN/pg_ctl" ] || skip "no initdb / pg_ctl under $BIN"

# As root the server runs as `postgres`; otherwise as the current user.
as_pg=()
if [ "$(id -u)" = 0 ]; then
  id postgres >/dev/null 2>&1 || skip "running as root and there is no postgres user to run the server as"
  as_pg=(runuser -u postgres --)
fi

DIR=$(mktemp -d "${TMPDIR:-/tmp}/chs-pg.XXXXXX")
[ ${#as_pg[@]} -eq 0 ] || chown postgres "$DIR"
PORT=$(python3 -c 'import socket; s=socket.socket(); s.bind(("127.0.0.1", 0)); print(s.getsockname()[1])')
stop() {
  "${as_pg[@]}" "$BIN/pg_ctl" -D "$DIR/data" -m immediate stop >/dev/null 2>&1 || true
  rm -rf "$DIR"
}
trap stop EXIT

"${as_pg[@]}" "$BIN/initdb" -D "$DIR/data" -U chs -A trust -E UTF8 --no-sync >"$DIR/initdb.log" 2>&1 \
  || { cat "$DIR/initdb.log" >&2; skip "initdb failed (log above)"; }
# fsync stays on: a commit is on disk before it is answered, as in production.
"${as_pg[@]}" "$BIN/pg_ctl" -D "$DIR/data" -l "$DIR/server.log" -w -t 60 \
  -o "-p $PORT -c listen_addresses=127.0.0.1 -k $DIR -c max_connections=200" start >/dev/null \
  || { cat "$DIR/server.log" >&2; skip "the PostgreSQL server did not start (log above)"; }

export CHS_TEST_POSTGRES="postgres://chs@127.0.0.1:$PORT/postgres"
echo "pg.sh: PostgreSQL $("$BIN/postgres" --version | awk '{print $3}') at $CHS_TEST_POSTGRES ($DIR)" >&2
set +e
"$@"
rc=$?
set -e
exit $rc

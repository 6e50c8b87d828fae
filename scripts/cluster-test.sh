#!/usr/bin/env bash
# The cluster test (tests/cluster.rs): three real chs nodes, a real PostgreSQL and the real
# HAProxy on loopback, one node killed with SIGKILL every 10 s for 60 s (about 80 s in all).
# `bash scripts/cluster-test.sh [CARGO TEST ARGS...]`; scripts/test.sh runs it.
#
# HAProxy comes from Debian's packages (`apt-get install -y haproxy`), installed here when
# it is missing and this runs as root; PostgreSQL through scripts/pg.sh (the same). When
# either cannot be had, this prints a SKIP line saying why and exits 0
# (CHS_REQUIRE_CLUSTER=1 makes that a failure instead).
set -euo pipefail
cd "$(dirname "$0")/.."

skip() {
  if [ "${CHS_REQUIRE_CLUSTER:-}" = 1 ]; then
    echo "cluster-test: FAIL: $* (CHS_REQUIRE_CLUSTER=1)" >&2
    exit 1
  fi
  echo "cluster-test: SKIP the cluster test: $*" >&2
  exit 0
}

haproxy_bin() { command -v haproxy || ls /usr/sbin/haproxy 2>/dev/null || true; }
if [ -z "$(haproxy_bin)" ]; then
  if [ "$(id -u)" = 0 ] && command -v apt-get >/dev/null; then
    echo "cluster-test: HAProxy is not installed; installing Debian's haproxy package" >&2
    { apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq haproxy; } >&2 \
      || skip "apt-get install -y haproxy failed (no network to Debian's packages?)"
  else
    skip "HAProxy is not installed: install Debian's haproxy package (apt-get install -y haproxy) as root"
  fi
fi
export CHS_HAPROXY=$(haproxy_bin)
[ -x "$CHS_HAPROXY" ] || skip "no haproxy binary at $CHS_HAPROXY"
echo "cluster-test: $("$CHS_HAPROXY" -v | head -1)" >&2
# pg.sh skips (exit 0, a SKIP line) when PostgreSQL cannot be had; the cluster test itself
# skips, saying so, without CHS_TEST_POSTGRES.
CHS_REQUIRE_POSTGRES="${CHS_REQUIRE_CLUSTER:-${CHS_REQUIRE_POSTGRES:-}}" \
  bash scripts/pg.sh cargo test "$@" --test cluster --test pauses -- --nocapture

#!/usr/bin/env bash
# The power-loss tests: lossyfs's own tests (lossyfs/, a FUSE filesystem that holds every
# write until it is fsynced and drops the rest on command), then tests/crash.rs' power-loss
# test (the real `chs serve` on it, killed 20 times, the unsynced writes dropped after
# each kill, every acknowledged step still there). About a minute.
# `bash scripts/powerloss-test.sh [CARGO TEST ARGS...]`; scripts/test.sh runs it.
#
# Needs /dev/fuse and Debian's fuse3 package (fusermount3), installed here when missing and
# this runs as root. When FUSE cannot be had or mounted, this prints a SKIP line saying why
# and exits 0 (CHS_REQUIRE_FUSE=1, as scripts/test.sh sets it, makes that a failure).
set -euo pipefail
cd "$(dirname "$0")/.."

skip() {
  if [ "${CHS_REQUIRE_FUSE:-}" = 1 ]; then
    echo "powerloss-test: FAIL: $* (CHS_REQUIRE_FUSE=1)" >&2
    exit 1
  fi
  echo "powerloss-test: SKIP the power-loss tests: $*" >&2
  exit 0
}

[ -c /dev/fuse ] || skip "there is no /dev/fuse: load the fuse kernel module (modprobe fuse), or give the container the device (docker run --device /dev/fuse --cap-add SYS_ADMIN)"
if ! command -v fusermount3 >/dev/null; then
  if [ "$(id -u)" = 0 ] && command -v apt-get >/dev/null; then
    echo "powerloss-test: fusermount3 is not installed; installing Debian's fuse3 package" >&2
    { apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq fuse3; } >&2 \
      || skip "apt-get install -y fuse3 failed (no network to Debian's packages?)"
  else
    skip "fusermount3 is not installed: install Debian's fuse3 package (apt-get install -y fuse3) as root"
  fi
fi
command -v fusermount3 >/dev/null || skip "no fusermount3 after installing fuse3"

export CHS_TEST_FUSE=1
log=$(mktemp)
trap 'rm -f "$log"' EXIT
# lossyfs's own tests first; the first mount says whether FUSE works here at all.
if ! cargo test "$@" -p lossyfs 2>&1 | tee "$log"; then
  if grep -q "cannot mount a FUSE filesystem" "$log"; then
    skip "$(grep -o 'cannot mount a FUSE filesystem.*' "$log" | head -1)"
  fi
  exit 1
fi
cargo test "$@" --test crash power_loss -- --nocapture

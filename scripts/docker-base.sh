#!/usr/bin/env bash
# Builds the runtime base image locally, for machines whose Docker Engine cannot pull one
# from a registry: a Debian bookworm rootfs made by debootstrap from Debian's packages
# (variant minbase: the essential packages, what debian:bookworm-slim is made of), trimmed
# of documentation and caches, then `docker import`ed. docker/Dockerfile takes it as
#   --build-arg RUNTIME_IMAGE=chs-base:bookworm   (compose: CHS_RUNTIME_IMAGE=chs-base:bookworm)
# Idempotent: does nothing when the image exists (FORCE=1 rebuilds it). Needs root (for
# debootstrap) and a Docker Engine; installs debootstrap with apt-get when it is missing.
# Environment: CHS_BASE_IMAGE (the tag, default chs-base:bookworm), DEBIAN_MIRROR (default:
# debootstrap's own), FORCE=1.
set -euo pipefail
cd "$(dirname "$0")/.."
IMAGE="${CHS_BASE_IMAGE:-chs-base:bookworm}"
SUITE=bookworm
MIRROR="${DEBIAN_MIRROR:-}"
# What the binary and the ONNX Runtime library load (ldd: libc, libm, libgcc_s, libstdc++;
# all in minbase), checked in the rootfs below.
LIBS="libc.so.6 libm.so.6 libgcc_s.so.1 libstdc++.so.6 ld-linux-x86-64.so.2"
say() { echo "docker-base: $*"; }
die() { echo "docker-base: $*" >&2; exit 1; }

command -v docker >/dev/null || die "docker not found: install Docker Engine"
timeout 30 docker info >/dev/null 2>&1 || die "no Docker Engine answers (docker info failed)"
if [ "${FORCE:-0}" != 1 ] && docker image inspect "$IMAGE" >/dev/null 2>&1; then
  say "$IMAGE exists; nothing to do (FORCE=1 rebuilds it)"
  exit 0
fi
[ "$(id -u)" = 0 ] || die "debootstrap needs root: run as root, or where a registry is reachable use the usual base (RUNTIME_IMAGE=debian:bookworm-slim, docker/README.md)"
if ! command -v debootstrap >/dev/null; then
  command -v apt-get >/dev/null || die "debootstrap not found and no apt-get to install it"
  say "installing debootstrap (apt-get)"
  { timeout 300 apt-get install -y -q debootstrap >/dev/null 2>&1 \
    || { timeout 300 apt-get update -q >/dev/null 2>&1 && timeout 300 apt-get install -y -q debootstrap >/dev/null; }; } \
    || die "apt-get install debootstrap failed (Debian's package mirror unreachable?)"
fi

work=$(mktemp -d)
trap 'rm -rf "$work"' EXIT
root="$work/rootfs"
say "debootstrap --variant=minbase $SUITE (a few minutes, once)"
start=$(date +%s)
# shellcheck disable=SC2086
if ! timeout 900 debootstrap --variant=minbase --arch=amd64 "$SUITE" "$root" $MIRROR >"$work/log" 2>&1; then
  tail -20 "$work/log" >&2
  [ -f "$root/debootstrap/debootstrap.log" ] && tail -20 "$root/debootstrap/debootstrap.log" >&2
  die "debootstrap failed (Debian's package mirror unreachable? set DEBIAN_MIRROR)"
fi
for lib in $LIBS; do
  [ -n "$(find "$root/lib" "$root/usr/lib" -name "$lib" -print -quit 2>/dev/null)" ] \
    || die "the rootfs lacks $lib, which the binary needs"
done
# Trim what a server image never reads (as debian:bookworm-slim does), and the apt caches.
rm -rf "$root"/usr/share/doc/* "$root"/usr/share/man/* "$root"/usr/share/info/* \
  "$root"/usr/share/locale/* "$root"/var/cache/apt/* "$root"/var/lib/apt/lists/* \
  "$root"/var/log/* "$root"/tmp/* "$root"/debootstrap
echo "$SUITE minbase, debootstrap $(date -u +%Y-%m-%d)" >"$root/etc/chs-base"
say "importing as $IMAGE"
tar --numeric-owner -C "$root" -c . | timeout 300 docker import \
  --change 'CMD ["bash"]' --change 'ENV PATH=/usr/local/sbin:/usr/local/bin:/usr/sbin:/usr/bin:/sbin:/bin' \
  --message "Debian $SUITE minbase (debootstrap)" - "$IMAGE" >/dev/null \
  || die "docker import failed"
size=$(docker image inspect -f '{{.Size}}' "$IMAGE")
say "$IMAGE built in $(( $(date +%s) - start )) s, $(( size / 1000000 )) MB"

#!/usr/bin/env bash
# Installs what chs needs beyond the Rust toolchain, into ignored folders of the checkout.
# A second run reuses what the first one fetched. Needs: cargo, python3 with pip, and the
# PyPI registry (for the ONNX Runtime library, taken from the onnxruntime wheel).
set -euo pipefail
cd "$(dirname "$0")/.."

ORT_VERSION=1.32.0
ORT_DIR=.ort/lib
ORT_LIB="$ORT_DIR/libonnxruntime.so.$ORT_VERSION"

die() { echo "setup: $*" >&2; exit 1; }

command -v cargo >/dev/null || die "cargo not found: install the Rust toolchain (https://rustup.rs) and retry."
command -v python3 >/dev/null || die "python3 not found: install Python 3 with pip (Debian: apt-get install python3 python3-pip) and retry."

if [ ! -f "$ORT_LIB" ]; then
  mkdir -p "$ORT_DIR" 2>/dev/null && [ -w "$ORT_DIR" ] || die "cannot write $PWD/$ORT_DIR: make the checkout writable and retry."
  python3 -m pip --version >/dev/null 2>&1 || die "pip is missing for python3: install it (Debian: apt-get install python3-pip) and retry."
  tmp=$(mktemp -d)
  trap 'rm -rf "$tmp"' EXIT
  echo "setup: fetching ONNX Runtime $ORT_VERSION from the PyPI wheel (once)"
  if ! python3 -m pip download --quiet --no-deps --only-binary=:all: --python-version 3.11 \
      --platform manylinux_2_28_x86_64 -d "$tmp" "onnxruntime==$ORT_VERSION" >"$tmp/pip.log" 2>&1; then
    tail -5 "$tmp/pip.log" >&2
    die "could not download onnxruntime==$ORT_VERSION from PyPI: check the network or a proxy (pip config), then retry."
  fi
  python3 - "$tmp" "$ORT_LIB" "$ORT_VERSION" <<'PY' || die "could not extract the ONNX Runtime library from the wheel."
import glob, sys, zipfile
tmp, dest, version = sys.argv[1:]
wheel = glob.glob(f"{tmp}/onnxruntime-*.whl")[0]
with zipfile.ZipFile(wheel) as z:
    with z.open(f"onnxruntime/capi/libonnxruntime.so.{version}") as src, open(dest, "wb") as out:
        out.write(src.read())
PY
fi
echo "setup: ONNX Runtime library at $ORT_LIB"

#!/usr/bin/env bash
# Starts the service with a simulated demo session (the README's run command).
# Set-up first (the ONNX Runtime library, once), then the release build, then `chs serve`.
# Extra arguments go to `chs serve` (e.g. --port 9000, --bind 0.0.0.0, --token SECRET).
set -euo pipefail
cd "$(dirname "$0")/.."
. scripts/target-dir.sh
bash scripts/setup.sh
cargo build --release --locked --bin chs
exec "$(chs_bin release)" serve --demo "$@"

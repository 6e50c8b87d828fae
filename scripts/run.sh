#!/usr/bin/env bash
# Starts the service with a simulated demo session (the README's run command).
# Set-up first (the ONNX Runtime library, once), then the release build, then `chs serve`.
# Extra arguments go to `chs serve` (e.g. --port 9000, --bind 0.0.0.0, --token SECRET).
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/setup.sh
cargo build --release --locked --bin chs
exec ./target/release/chs serve --demo "$@"

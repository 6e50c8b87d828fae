#!/usr/bin/env bash
# The whole test suite, as the README and CI run it: set-up, then every Rust test
# (unit, property, integration, doc tests), then the benchmarks built but not run.
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/setup.sh
cargo test --all-targets
cargo test --doc
cargo bench --no-run --quiet

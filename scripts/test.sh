#!/usr/bin/env bash
# The whole test suite, as the README and CI run it: set-up, then every Rust test
# (unit, property, integration with the real server, doc tests; the durability tests on
# PostgreSQL too, through scripts/pg.sh; the cluster with HAProxy through
# scripts/cluster-test.sh; the power loss on FUSE through scripts/powerloss-test.sh), the
# benchmarks built but not run, schemathesis against the live server, the deployment
# checks, and the compose deployment on the real Docker Engine (skipped, saying so, when
# none answers).
set -euo pipefail
cd "$(dirname "$0")/.."
# PostgreSQL, HAProxy and FUSE are required: where the scripts cannot install or start
# them, the run fails saying what to install (CHS_REQUIRE_POSTGRES=0 CHS_REQUIRE_CLUSTER=0
# CHS_REQUIRE_FUSE=0 skip those tests instead, saying so, on a machine that lacks them).
export CHS_REQUIRE_POSTGRES="${CHS_REQUIRE_POSTGRES:-1}" CHS_REQUIRE_CLUSTER="${CHS_REQUIRE_CLUSTER:-1}"
export CHS_REQUIRE_FUSE="${CHS_REQUIRE_FUSE:-1}"
bash scripts/setup.sh
cargo test --all-targets
# The durability and crash tests again on the PostgreSQL store, and the store's own
# PostgreSQL unit tests, beside a throwaway server (scripts/pg.sh installs Debian's
# postgresql when missing).
bash scripts/pg.sh cargo test --lib --test durability --test crash postgres
# The power loss: lossyfs's own tests, then the crash test with the data directory on
# lossyfs (FUSE: every write held until it is fsynced), each of 20 kills followed by
# dropping whatever was not synced (about 20 s; Debian's fuse3 installed when missing).
bash scripts/powerloss-test.sh
# The cluster on loopback: real PostgreSQL, three chs nodes, the real HAProxy, a node killed
# every 10 s for 60 s (about 80 s; HAProxy from Debian's packages).
bash scripts/cluster-test.sh
cargo test --doc
cargo bench --no-run --quiet
# The live API against its own OpenAPI document (no 5xx, every response per the spec).
bash scripts/schemathesis.sh
# The Python client (clients/python) on a live server, with POGEMA episodes from PyPI's pogema.
bash clients/python/test.sh
# The compose file through a real parser; the Dockerfile's build commands are the README's.
bash scripts/check-deploy.sh
# The compose deployment for real: build, up, health, 50 steps streamed, restart, kill,
# 401 without the token, down -v.
bash scripts/compose-test.sh
# The viewer in a real headless Chromium: live, the step counter advances, agents move.
bash scripts/viewer-test.sh

#!/usr/bin/env bash
# The test command of README.md: set-up (idempotent), then every test of the workspace.
# The end-to-end tests start the `hpsg` binary as separate processes, so the binaries are
# built first, in the same profile as the tests.
set -euo pipefail
cd "$(dirname "${BASH_SOURCE[0]}")/.."
# The Ray driver's test (tests/tests/ray_cluster.rs) needs its venv: ask set-up for it.
HPSG_SETUP_RAY=1 ./scripts/setup.sh
cargo build --workspace --bins --locked
cargo test --workspace --locked "$@"

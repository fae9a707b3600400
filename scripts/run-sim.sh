#!/usr/bin/env bash
# The main job of README.md: set-up (idempotent), build the release binary, run the cell.
# Until the simulated cell lands this is the frame-transport demo: a synthetic camera
# publishes RGB-D frames over iceoryx2 and `hpsg frames watch` receives and validates them.
set -euo pipefail
cd "$(dirname "${BASH_SOURCE[0]}")/.."
./scripts/setup.sh
cargo build --release --locked -p hpsg-controller
exec ./target/release/hpsg demo "$@"

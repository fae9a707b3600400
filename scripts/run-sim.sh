#!/usr/bin/env bash
# The main job of README.md: set-up (idempotent), build the release binary, run the
# simulated cell — the MuJoCo twin in its own process, frames over iceoryx2, the shipped
# policy in ONNX Runtime — for one episode of blocks10, then print the summary and the
# report's path. Extra arguments go to `hpsg sim` (e.g. --episodes 5 --seed 7).
set -euo pipefail
cd "$(dirname "${BASH_SOURCE[0]}")/.."
./scripts/setup.sh
# The controller (`hpsg`, no MuJoCo) and the twin (`hpsg-twin`, MuJoCo + EGL) side by side.
cargo build --release --locked -p hpsg-controller -p hpsg-sim --bin hpsg --bin hpsg-twin
exec "${CARGO_TARGET_DIR:-target}/release/hpsg" sim "$@"

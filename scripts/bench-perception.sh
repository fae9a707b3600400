#!/usr/bin/env bash
# The perception measurements of README's performance section, on a quiet machine
# (stop training and evaluations first; they would be measured too):
#   1. hpsg bench compare: the Rust loop beside the VPG-style Python pipeline, 1000 cycles
#      each on 8 recorded twin frames  -> docs/bench/compare/
#   2. hpsg bench perception at a 30 Hz camera, with and without [realtime] (SCHED_FIFO 80,
#      mlockall), with and without one competing spinning thread -> docs/bench/realtime/
# Usage: scripts/bench-perception.sh [CYCLES]   (release build; ~10 min at 1000 cycles)
set -euo pipefail
cd "$(dirname "${BASH_SOURCE[0]}")/.."
cycles=${1:-1000}
./scripts/setup.sh
cargo build --release --locked -p hpsg-controller -p hpsg-sim --bins
hpsg=${CARGO_TARGET_DIR:-target}/release/hpsg
"$hpsg" bench compare --cycles "$cycles" --out docs/bench/compare
mkdir -p docs/bench/realtime
for rt in off on; do
  for load in 0 1; do
    flag=(); [ $rt = on ] && flag=(--realtime)
    "$hpsg" bench perception --camera-hz 30 --cycles "$cycles" --load $load "${flag[@]}" \
      --out "docs/bench/realtime/rt-$rt-load-$load.json"
  done
done
python3 - docs/bench/realtime <<'PY'
import json, os, sys
d = sys.argv[1]
rows = []
for rt in ("off", "on"):
    for load in (0, 1):
        r = json.load(open(os.path.join(d, f"rt-{rt}-load-{load}.json")))
        s = {x["stage"]: x for x in r["stages"]}["frame_to_grasp"]
        applied = [o["setting"] for o in r["realtime"] if o["outcome"] == "applied"]
        rows.append(f"| {rt} ({', '.join(applied) or 'normal scheduling'}) | {load} | {s['p50_ms']:.2f} | {s['p99_ms']:.2f} | "
                    f"{s['p999_ms']:.2f} | {s['max_ms']:.2f} | **{r['jitter_ms']:.2f}** | {r['frames_never_seen']} | "
                    f"{r['cycles_over_period']} of {r['cycles']} |")
text = ("# Real-time settings and jitter (hpsg bench perception, camera 30 Hz)\n\n"
        "Made by `scripts/bench-perception.sh`; frame_to_grasp in ms, jitter = p99.9 - p50. "
        "Load = extra threads spinning at normal priority beside the twin (renderer + physics).\n\n"
        "| [realtime] | load threads | p50 | p99 | p99.9 | max | jitter | frames dropped | cycles over 33.3 ms |\n"
        "|---|---:|---:|---:|---:|---:|---:|---:|---:|\n" + "\n".join(rows) + "\n")
open(os.path.join(d, "realtime.md"), "w").write(text)
print(text)
PY

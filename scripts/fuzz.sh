#!/usr/bin/env bash
# Coverage-guided fuzzing of every parser that takes outside bytes (docs/reliability.md):
# libFuzzer through cargo-fuzz with `--sanitizer none`, which needs no nightly toolchain.
#
#   scripts/fuzz.sh                 # 20 s per target (what CI runs)
#   scripts/fuzz.sh 600             # the documented longer run: 10 min per target
#   scripts/fuzz.sh 60 rtde_packages modbus_rtu
#
# Each target starts from its committed seed corpus (fuzz/corpus/TARGET, which also holds
# every input that ever crashed it, so each run replays them first) and grows a working
# corpus in fuzz/corpus-run/TARGET (git-ignored). A crash stops the script with exit 1 and
# leaves the input in fuzz/artifacts/TARGET/. The per-target figures go to
# fuzz/corpus-run/summary.tsv: executions, new corpus entries, crashes.
set -euo pipefail
cd "$(dirname "$0")/.."

SECONDS_PER_TARGET="${1:-20}"
shift || true
TARGETS=("$@")
if [ ${#TARGETS[@]} -eq 0 ]; then
    TARGETS=(frame_header calibration_toml cell_toml onnx_contract link_messages rtde_packages modbus_rtu label_requests)
fi
CARGO_FUZZ_VERSION=0.13.2

if ! cargo fuzz --version 2>/dev/null | grep -q "$CARGO_FUZZ_VERSION"; then
    echo "== installing cargo-fuzz $CARGO_FUZZ_VERSION"
    cargo install cargo-fuzz --version "$CARGO_FUZZ_VERSION" --locked
fi

# The model loader's seed is the shipped reference model (about 100 KB).
MAX_LEN=262144
cd fuzz
echo "== building the fuzz targets (release, libFuzzer coverage, no sanitizer)"
cargo fuzz build --sanitizer none -O
mkdir -p corpus-run
summary=corpus-run/summary.tsv
printf 'target\tseconds\texecutions\tcorpus_seeds\tcorpus_after\tcrashes\n' > "$summary"
for t in "${TARGETS[@]}"; do
    mkdir -p "corpus-run/$t"
    seeds=$(find "corpus/$t" -type f | wc -l)
    echo "== $t: ${SECONDS_PER_TARGET}s from $seeds seeds"
    log="corpus-run/$t.log"
    set +e
    cargo fuzz run --sanitizer none -O "$t" "corpus-run/$t" "corpus/$t" -- \
        -max_total_time="$SECONDS_PER_TARGET" -max_len="$MAX_LEN" -print_final_stats=1 > "$log" 2>&1
    rc=$?
    set -e
    execs=$(grep -o 'stat::number_of_executed_units: [0-9]*' "$log" | awk '{print $2}' | tail -1)
    after=$(find "corpus-run/$t" -type f | wc -l)
    crashes=$(find "artifacts/$t" -type f -newer "$log" 2>/dev/null | wc -l)
    [ "$rc" -ne 0 ] && crashes=$((crashes > 0 ? crashes : 1))
    printf '%s\t%s\t%s\t%s\t%s\t%s\n' "$t" "$SECONDS_PER_TARGET" "${execs:-0}" "$seeds" "$after" "$crashes" >> "$summary"
    if [ "$rc" -ne 0 ]; then
        grep -E 'panicked|ERROR|SUMMARY|Test unit written' "$log" | head -20 >&2
        echo "fuzz target $t failed (exit $rc); the input is in fuzz/artifacts/$t/, the log in fuzz/$log" >&2
        column -t "$summary" >&2 || cat "$summary" >&2
        exit 1
    fi
done
column -t "$summary" 2>/dev/null || cat "$summary"

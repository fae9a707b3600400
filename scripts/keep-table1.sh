#!/usr/bin/env bash
# Copies finished Table I rows from runs/table1 (not kept between sessions) into
# docs/table1 (committed): the model, the run's config, starting weights, reward model and
# curves, the gzipped per-step metrics, the last checkpoint only, and each evaluation
# chunk's eval.json / eval.md (no replay ring, locks or controller folders).
#   scripts/keep-table1.sh binary-push distance
set -euo pipefail
cd "$(dirname "${BASH_SOURCE[0]}")/.."
for r in "$@"; do
  src=runs/table1/$r; dst=docs/table1/$r
  rm -rf "$dst"; mkdir -p "$dst/train/checkpoints" "$dst/eval/chunks"
  cp "$src/model.onnx" "$dst/"
  for f in config.json init.bpk reward-model.onnx curves.png; do
    if [ -f "$src/train/$f" ]; then cp "$src/train/$f" "$dst/train/"; fi
  done
  gzip -c "$src/train/metrics.jsonl" > "$dst/train/metrics.jsonl.gz"
  last=$(ls -d "$src"/train/checkpoints/step-* | sort | tail -1)
  cp -r "$last" "$dst/train/checkpoints/"
  printf %s "$(basename "$last")" > "$dst/train/checkpoints/latest"
  for c in "$src"/eval/chunks/*/; do
    n=$(basename "$c")
    if [ -f "$c/eval.json" ]; then mkdir -p "$dst/eval/chunks/$n"; cp "$c/eval.json" "$c/eval.md" "$dst/eval/chunks/$n/"; fi
  done
  for f in eval.json eval.md; do if [ -f "$src/eval/$f" ]; then cp "$src/eval/$f" "$dst/eval/"; fi; done
  echo "$r: $(ls "$dst/eval/chunks" | wc -l) chunks"
done
for f in plan.json table1.md table1.html table1.json curves.png; do
  if [ -f runs/table1/$f ]; then cp runs/table1/$f docs/table1/; fi
done

#!/usr/bin/env bash
# Copies the Table II run from runs/table2 (not kept between sessions) into docs/table2
# (committed): the plan, the tables, and each cell's finished chunk records (eval.json /
# eval.md; no controller folders, no locks), and drops the per-attempt pictures of the
# finished chunks in runs/table2 (run it every few chunks while a long run goes). A next session goes on with
#   mkdir -p runs && cp -r docs/table2 runs/table2 && hpsg-train table2 --out runs/table2
set -euo pipefail
cd "$(dirname "${BASH_SOURCE[0]}")/.."
src=runs/table2; dst=docs/table2
mkdir -p "$dst"
for f in plan.json table2.md table2.html table2.json; do if [ -f $src/$f ]; then cp $src/$f $dst/; fi; done
for cell in "$src"/*/*/; do
  rel=${cell#"$src"/}
  [ -d "$cell/eval/chunks" ] || continue
  for c in "$cell"/eval/chunks/*/; do
    n=$(basename "$c")
    if [ -f "$c/eval.json" ]; then
      mkdir -p "$dst/$rel/eval/chunks/$n"; cp "$c/eval.json" "$c/eval.md" "$dst/$rel/eval/chunks/$n/"
      # Builds before session 15 draw a Q-map overlay per attempt (~300 MB per blocks30
      # chunk; a whole table filled a 90 GB disk). Nothing reads them once the chunk's
      # record is kept, so a finished chunk loses them.
      rm -f "$c"/controller/frame-*.png
    fi
  done
  for f in eval.json eval.md; do if [ -f "$cell/eval/$f" ]; then cp "$cell/eval/$f" "$dst/$rel/eval/"; fi; done
  echo "$rel: $(ls "$dst/$rel/eval/chunks" 2>/dev/null | wc -l) chunks"
done

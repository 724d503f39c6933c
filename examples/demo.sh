#!/usr/bin/env bash
# The README's main job: synth -> prepare -> train (ang+multi) -> localize -> report
# on a built-in synthetic scene. Settings are the `fast` recipe's (docs/results.md).
set -euo pipefail
cd "$(dirname "$0")/.."
OUT="${DEMO_DIR:-demo-out}"
BIN="${RELOC_BIN:-.venv/bin/reloc}"
mkdir -p "$OUT"

"$BIN" synth "$OUT/scene" --overwrite ${DEMO_SYNTH_ARGS:-}
"$BIN" prepare "$OUT/scene" --out "$OUT/scene.h5" --workdir "$OUT/colmap" ${DEMO_PREPARE_ARGS:-}
"$BIN" train "$OUT/scene.h5" --loss ang+multi --recipe fast --out "$OUT/run" ${DEMO_TRAIN_ARGS:-}
"$BIN" localize --scene "$OUT/scene.h5" --split test --model "$OUT/run" --out "$OUT/run/poses.txt"
"$BIN" report "$OUT/run/poses.txt" --scene "$OUT/scene.h5"

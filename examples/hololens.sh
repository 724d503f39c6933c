#!/usr/bin/env bash
# Real images: train on hololens-cafe with `ang` and with `ang+multi`, localize its
# test split with each, and print the side-by-side 5cm/5deg table.
#
#   bash examples/hololens.sh [DATASET] [OUT]
#
# DATASET defaults to ../shared/data/hololens-cafe (540x360 RGB, poses, full K;
# depth is never read for training). Both runs use the `fast` recipe (its
# input height from the scene: 176x120 here, docs/results.md) for
# HOLO_ITERATIONS steps (default 26000: about 22 minutes each on a 2-core CPU
# with bfloat16 at about 20 steps/s, over an hour in float32 on a CPU without
# it); `ang+multi` also gets the recipe's triangulated warm start (sparse SfM
# points as supervision, not in the paper), `ang` has no co-visibility to
# warm-start from. HOLO_THREADS sets torch's threads per run (default 2);
# HOLO_LOSSES the losses (default "ang ang+multi"); HOLO_TRAIN_ARGS extra options
# for `reloc train`. An existing OUT/scene.h5 is used as it is (prepare is
# skipped). Results are in docs/results.md.
set -euo pipefail
cd "$(dirname "$0")/.."
DATA="${1:-../shared/data/hololens-cafe}"
OUT="${2:-holo-out}"
BIN="${RELOC_BIN:-.venv/bin/reloc}"
ITERATIONS="${HOLO_ITERATIONS:-26000}"
THREADS="${HOLO_THREADS:-2}"
LOSSES="${HOLO_LOSSES:-ang ang+multi}"

mkdir -p "$OUT"
[ -f "$OUT/scene.h5" ] || "$BIN" prepare "$DATA" --out "$OUT/scene.h5" --workdir "$OUT/colmap"
runs=()
for loss in $LOSSES; do
  run="$OUT/${loss//+/-}"
  # resumes a run that was interrupted; a finished run is only localized again
  if [ -f "$run/checkpoint.pt" ]; then resume=(--resume); else resume=(); fi
  "$BIN" train "$OUT/scene.h5" --loss "$loss" --recipe fast --iterations "$ITERATIONS" \
    --threads "$THREADS" --out "$run" "${resume[@]}" ${HOLO_TRAIN_ARGS:-}
  "$BIN" localize --scene "$OUT/scene.h5" --split test --model "$run" \
    --out "$run/poses.txt" --overwrite
  runs+=("$run/poses.txt")
done
"$BIN" report "${runs[@]}" --scene "$OUT/scene.h5" --labels "${LOSSES// /,}" \
  --thresholds 10cm,10deg 25cm,5deg

#!/usr/bin/env bash
# The learned variants of Table III and Fig. 7, each trained on Table III's preset with the same budget
# and seeds: checkpoints/learning/VARIANT/seedK (one `resloco train --out` each). Resumable: a run with a
# checkpoint continues from it (--resume), so the script can be stopped and started again at will.
#   ITERATIONS=500 SEEDS="0 1" VARIANTS="res-all phase" benchmarks/train_learning.sh
# baseline-RL, the end-to-end baseline, is the last of the default variants (Table III and Fig. 7 run it too); it
# trains in two stages, benchmarks/train_baseline_rl.sh: flat ground first (ROOT/baseline-RL/flat/seedK,
# 500 iterations), then this preset from that policy (ROOT/baseline-RL/seedK, ITERATIONS).
set -euo pipefail
cd "$(dirname "$0")/.."
ITERATIONS=${ITERATIONS:-500}  # 500 x 20,000 = 10 M environment steps per run
SEEDS=${SEEDS:-"0 1"}
VARIANTS=${VARIANTS:-"res-all fpos-phase phase fpos-phase-dynRL jpos-dynRL baseline-RL"}
ROOT=${ROOT:-checkpoints/learning}
for v in $VARIANTS; do
  for s in $SEEDS; do
    out="$ROOT/$v/seed$s"
    if [ "$v" = baseline-RL ]; then
      SEED=$s FLAT="$ROOT/$v/flat/seed$s" OUT="$out" PRESET=table3 ITERATIONS="$ITERATIONS" benchmarks/train_baseline_rl.sh
    elif [ -f "$out/checkpoint.pt" ]; then
      resloco train --out "$out" --iterations "$ITERATIONS" --resume
    else
      resloco train --preset table3 --env.variant "$v" --seed "$s" --iterations "$ITERATIONS" --out "$out"
    fi
  done
done

#!/usr/bin/env bash
# baseline-RL, the end-to-end baseline, in two stages (docs/training.md, "Walking: two stages"):
#   1. FLAT: flat ground, no payload, pushes, CoM offset or curriculum, commands within +-1, with legged_gym's
#      reward and PPO practice; this is where it learns to walk (checkpoints/learning/baseline-RL/flat/seedK);
#   2. OUT: from stage 1's actor and critic (--init-from), the same practice on PRESET's ranges (table1: the
#      paper's Table I, for Fig. 6; table3: Table III's preset) with the curriculum from level 0.2.
# Resumable: a stage with a checkpoint continues from it (--resume) up to its iteration count; a finished
# stage (as many curve rows as iterations) is skipped.
#   FLAT_ITERATIONS=500 ITERATIONS=1000 PRESET=table1 OUT=checkpoints/baseline_RL_run benchmarks/train_baseline_rl.sh
# (benchmarks/train_learning.sh runs it for Table III's row: PRESET=table3, OUT=checkpoints/learning/baseline-RL/seedK.)
set -euo pipefail
cd "$(dirname "$0")/.."
SEED=${SEED:-0}
FLAT=${FLAT:-checkpoints/learning/baseline-RL/flat/seed$SEED}
FLAT_ITERATIONS=${FLAT_ITERATIONS:-500}
OUT=${OUT:-checkpoints/baseline_RL_run}
ITERATIONS=${ITERATIONS:-1000}
PRESET=${PRESET:-table1}
PRACTICE=(--env.r-alive 0 --env.r-fail 0 --env.e2e-rewards.only-positive --ppo.entropy-coef 0.01
          --ppo.learning-rate 1e-3 --ppo.critic-warmup 0 --ppo.gamma 0.99)
done_its() { if [ -f "$1/curve.csv" ]; then echo $(( $(wc -l < "$1/curve.csv") - 1 )); else echo 0; fi; }
if [ "$(done_its "$FLAT")" -ge "$FLAT_ITERATIONS" ]; then
  echo "$FLAT: $FLAT_ITERATIONS iterations done"
elif [ -f "$FLAT/checkpoint.pt" ]; then
  resloco train --out "$FLAT" --iterations "$FLAT_ITERATIONS" --resume
else
  resloco train --env.variant baseline-RL --seed "$SEED" --iterations "$FLAT_ITERATIONS" --val-every 1000 \
    --val-table2 0 --curriculum.no-enabled --env.level 1.0 --env.ranges.terrain-kinds flat \
    --env.ranges.terrain-probs 1.0 --env.ranges.payload-mass 0 0 --env.ranges.com-offset 0 0 0 0 0 0 \
    --env.ranges.init-rpy-deg 0 0 0 0 0 0 --env.ranges.init-dz 0 0 --env.ranges.cmd-vel -1 1 -1 1 -1 1 \
    --env.max-pushes 0 --env.payload-pos-range 0 0 --ppo.last-layer-scale 1.0 "${PRACTICE[@]}" --out "$FLAT"
fi
if [ -f "$OUT/checkpoint.pt" ]; then
  resloco train --out "$OUT" --iterations "$ITERATIONS" --resume
else
  resloco train --env.variant baseline-RL --preset "$PRESET" --seed "$SEED" --init-from "$FLAT/checkpoint.pt" \
    --iterations "$ITERATIONS" "${PRACTICE[@]}" --out "$OUT"
fi

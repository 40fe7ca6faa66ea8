#!/usr/bin/env bash
# Every table and figure in the README, with fixed seeds (about 35 min on 2 cores, without training).
# Training itself is documented in checkpoints/README.md (hours; resumable).
set -euo pipefail
cd "$(dirname "$0")/.."
export MUJOCO_GL=${MUJOCO_GL:-egl}
resloco experiment nominal --out results/nominal
resloco experiment robustness --out results/robustness          # with res-all when the checkpoint exists
resloco experiment robustness --payload 3 --out results/robustness_3kg
resloco experiment sweep --out results/sweep
resloco eval --controllers vanilla-mpc,res-dyn,res-all --episodes 50 --out results/eval50
resloco bench --json benchmarks/bench.json
resloco bench train --json benchmarks/bench_train.json

#!/usr/bin/env bash
# Every table and figure in the README, with fixed seeds (about 60 min on 2 cores, without training).
# Training itself is documented in checkpoints/README.md (hours; resumable).
set -euo pipefail
cd "$(dirname "$0")/.."
export MUJOCO_GL=${MUJOCO_GL:-egl}
resloco experiment nominal --out results/nominal
resloco experiment robustness --out results/robustness          # with res-all when the checkpoint exists
resloco experiment robustness --payload 3 --out results/robustness_3kg
resloco experiment sweep --out results/sweep
resloco experiment factors --controllers vanilla-mpc,res-dyn --episodes 50 --out results/factors
resloco eval --controllers vanilla-mpc,res-dyn --episodes 200 --out results/eval200
# res-all and the deployable variant, once π_RF's run is finished:
# resloco eval --controllers vanilla-mpc,res-dyn,res-all,res-all:learned:kf --episodes 200 --out results/eval200
resloco bench --json benchmarks/bench.json
resloco bench train --json benchmarks/bench_train.json

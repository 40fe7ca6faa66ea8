#!/usr/bin/env bash
# Every table and figure in the README, with fixed seeds (about 25 min on 2 cores).
set -euo pipefail
cd "$(dirname "$0")/.."
resloco experiment nominal --out results/nominal
resloco experiment robustness --out results/robustness
resloco experiment robustness --payload 3 --out results/robustness_3kg
resloco experiment sweep --out results/sweep
resloco bench --json benchmarks/bench.json

#!/usr/bin/env bash
# Every table and figure in the README, with fixed seeds (about 120 min on 2 cores, without training).
# Training itself is documented in checkpoints/README.md (hours; resumable).
set -euo pipefail
cd "$(dirname "$0")/.."
export MUJOCO_GL=${MUJOCO_GL:-egl}
ROB=vanilla-mpc,res-dyn,res-const,res-all,res-dyn:learned,res-dyn:learned:kf,res-all:learned:kf
TABLE3_RUNS=results/ablation,results/ablation_learned_seed0,results/ablation_dynrl_seed0,results/ablation_jposdynrl_seed0
TABLE3_RUNS=$TABLE3_RUNS,results/ablation_baselinerl_seed0,results/ablation_resall_seed1,results/ablation_fposphase_seed1
TABLE3_RUNS=$TABLE3_RUNS,results/ablation_phase_seed1,results/ablation_dynrl_seed1,results/ablation_jposdynrl_seed1
TABLE3_RUNS=$TABLE3_RUNS,results/ablation_baselinerl_seed1
resloco experiment nominal --out results/nominal
python benchmarks/kf_bias.py > results/kf_bias.md
python benchmarks/kf_bias.py --no-rolling > results/kf_bias_no_rolling.md
resloco experiment robustness --controllers $ROB --out results/robustness
resloco experiment robustness --controllers $ROB --payload 3 --push-sweep "" --out results/robustness_3kg
resloco experiment rd-compare --estimator ground-truth --out results/rd_compare_gt
resloco experiment rd-compare --estimator kf --out results/rd_compare
resloco experiment rd-compare --against window --estimator ground-truth --out results/rd_compare_window
# Table III with the shipped π_RF (trained on Table I) as res-all; --runs '' runs the shipped checkpoints
# instead of the Table III-preset runs of checkpoints/learning
resloco experiment ablation --controllers vanilla-mpc,res-dyn,resdyn-window,res-const,res-all --runs '' --out results/ablation
# the shipped baseline-RL (Table I, after flat ground) on the same cells against the shipped π_RF
resloco experiment ablation --controllers res-all,baseline-RL --runs '' --jobs 2 --out results/ablation_baselinerl_table1
# Table III's learned rows, each paired against res-all of the same training seed, from the runs of
# checkpoints/learning; then every row over both training seeds in one table (results/table3)
resloco experiment ablation --controllers res-all,fpos-phase,phase --jobs 1 --out results/ablation_learned_seed0
resloco experiment ablation --controllers res-all,fpos-phase-dynRL --out results/ablation_dynrl_seed0
resloco experiment ablation --controllers res-all,jpos-dynRL --jobs 2 --out results/ablation_jposdynrl_seed0
resloco experiment ablation --controllers res-all,baseline-RL --jobs 2 --out results/ablation_baselinerl_seed0
resloco experiment ablation --controllers res-all --run-seed 1 --jobs 2 --out results/ablation_resall_seed1
resloco experiment ablation --controllers res-all,fpos-phase --run-seed 1 --jobs 2 --out results/ablation_fposphase_seed1
resloco experiment ablation --controllers res-all,phase --run-seed 1 --jobs 2 --out results/ablation_phase_seed1
resloco experiment ablation --controllers res-all,fpos-phase-dynRL --run-seed 1 --jobs 2 --out results/ablation_dynrl_seed1
resloco experiment ablation --controllers res-all,jpos-dynRL --run-seed 1 --jobs 2 --out results/ablation_jposdynrl_seed1
resloco experiment ablation --controllers res-all,baseline-RL --run-seed 1 --jobs 2 --out results/ablation_baselinerl_seed1
resloco experiment ablation --merge "$TABLE3_RUNS" --out results/table3
# which Table III condition res-all and baseline-RL (seed 0) fail on, one changed at a time
mkdir -p results/table3_factors
python benchmarks/table3_factors.py --episodes 40 --jobs 2 > results/table3_factors/table3_factors.md
resloco experiment weights --controllers vanilla-mpc,res-all --out results/weights
resloco experiment ood --out results/ood
# Fig. 7 from the learned variants' training runs, once they exist (checkpoints/README.md)
if [ -d checkpoints/learning ]; then resloco experiment learning --out results/learning; fi
resloco experiment sweep --out results/sweep
resloco experiment factors --controllers vanilla-mpc,res-dyn --episodes 50 --out results/factors
resloco eval --controllers $ROB --episodes 200 --jobs 2 --out results/eval200
# the deployable gap split into π_RD's part and the KF's: res-all with π_RD on ground truth
resloco eval --controllers res-all:learned --episodes 200 --jobs 2 --out results/eval200_resall_learned_gt
# the best constant policy on the validation episodes: the reference a trained π_RF must beat
python benchmarks/constant_phase_sweep.py --episodes 100 > results/constant_phase_sweep.md
python benchmarks/policy_parts.py --episodes 100 > results/policy_parts.md
if [ -d runs/rd_dataset_v67 ]; then python benchmarks/rd_r2_split.py runs/rd_dataset_v67 checkpoints/res_dynamics/checkpoint.pt; fi
python benchmarks/speed_probe.py > results/speed_probe.txt
resloco bench --json benchmarks/bench.json
resloco bench eval --json benchmarks/bench_eval.json
resloco bench train --json benchmarks/bench_train.json

"""The ``resloco`` argument parser, its value parsers, and the checks every command shares."""

from __future__ import annotations

import argparse
import os

import numpy as np

EXPERIMENTS = ("nominal", "robustness", "sweep", "rd-compare", "factors", "ablation", "weights")


def _floats(text: str, n: int, flag: str) -> tuple[float, ...]:
    try:
        vals = tuple(float(v) for v in text.split(","))
    except ValueError:
        vals = ()
    if len(vals) != n or not all(np.isfinite(vals)):
        raise ValueError(f"{flag} {text!r} is malformed; expected {n} comma-separated numbers")
    return vals


def _positive(text: str, flag: str) -> float:
    try:
        v = float(text)
    except ValueError:
        raise ValueError(f"{flag} {text!r} is not a number") from None
    if not (np.isfinite(v) and v > 0):
        raise ValueError(f"{flag} {v} must be a finite number > 0")
    return v


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="resloco", description=__doc__)
    sub = p.add_subparsers(dest="command", required=True)

    r = sub.add_parser("run", help="simulate one episode and write summary.json, traces, plots")
    r.add_argument("--controller", default="vanilla-mpc",
                   help="vanilla-mpc | res-dyn | res-all | res-const | resdyn-window")
    r.add_argument("--policy", default=None, help="res-all: π_RF checkpoint (default: the shipped one)")
    r.add_argument("--rd", default="analytic", help="residual dynamics: analytic | learned (π_RD)")
    r.add_argument("--rd-checkpoint", default=None, help="--rd learned: π_RD checkpoint (default: the shipped one)")
    r.add_argument("--rd-source", default="commanded", help="forces in the analytic residual: commanded | measured")
    r.add_argument("--terrain", default="flat", help="flat | rough | stepped | stairs")
    r.add_argument("--terrain-height", default="0.05", help="h_env: max height difference (m)")
    r.add_argument("--friction", default="0.8")
    r.add_argument("--payload", default="0", help="payload mass (kg)")
    r.add_argument("--payload-pos", default="0,0,0.05", help="x,y,z in the trunk frame (m)")
    r.add_argument("--payload-at", default="0", help="attach time (s)")
    r.add_argument("--push", action="append", default=[], help="time,fx,fy,fz,duration (repeatable)")
    r.add_argument("--cmd", default="0.5,0,0", help="v_x,v_y,omega_z")
    r.add_argument("--duration", default="10")
    r.add_argument("--seed", type=int, default=0)
    r.add_argument("--estimator", default="ground-truth", help="ground-truth | kf")
    r.add_argument("--t-stance", default="0.3", help="trot stance time (s); the paper's gait is 0.3 / 0.3")
    r.add_argument("--t-swing", default="0.3", help="trot swing time (s)")
    r.add_argument("--blind-footholds", action="store_true",
                   help="footholds at each leg's previous touchdown height, not chosen on the terrain's height map")
    r.add_argument("--out", default="runs/run")
    r.add_argument("--video", action="store_true")

    d = sub.add_parser("demo", help="vanilla-mpc vs res-dyn vs res-all on the payload + push scenario")
    d.add_argument("--out", default="runs/demo")
    d.add_argument("--policy", default=None, help="π_RF checkpoint for res-all (default: the shipped one)")
    d.add_argument("--course", action="store_true", help="instead: the nominal controller on flat, rough, stepped")
    d.add_argument("--duration", type=float, default=6.0, help="--course: seconds per terrain")
    d.add_argument("--no-video", action="store_true")
    d.add_argument("--quick", action="store_true", help="the scenario only up to just after the first push")

    x = sub.add_parser("experiment",
                       help="named, seeded experiments: nominal | robustness | sweep | rd-compare | factors | "
                            "ablation | weights")
    x.add_argument("name", help="nominal | robustness | sweep | rd-compare | factors | ablation (Table III) | "
                                "weights (Fig. 5)")
    x.add_argument("--controllers", default=None,
                   help="factors (default vanilla-mpc,res-dyn) and robustness (default vanilla-mpc,res-dyn,res-all): "
                        "comma-separated controller[:rd[:estimator]], e.g. res-all:learned:kf")
    x.add_argument("--episodes", type=int, default=None,
                   help="episodes per cell: factors (default 50), ablation (100), weights (10)")
    x.add_argument("--quick", action="store_true",
                   help="ablation, weights: 4 episodes of 3 s per cell (a check that the protocol runs)")
    x.add_argument("--jobs", type=int, default=2, help="ablation, weights: processes")
    x.add_argument("--ray", default=None,
                   help="run on Ray: local (start one here) | auto (join this machine's cluster) | HOST:PORT")
    x.add_argument("--trunk-mass", type=float, default=None,
                   help="ablation: M of the payload cells M_p = k·M (kg; default the model's trunk, 5.2)")
    x.add_argument("--extra-policy", action="append", default=[],
                   help="weights: NAME=CKPT, one more panel running that π_RF checkpoint as res-all (repeatable)")
    x.add_argument("--rd-checkpoint", default=None,
                   help="rd-compare, robustness: π_RD checkpoint (default: the shipped one)")
    x.add_argument("--estimator", default="kf", help="rd-compare: state fed to π_RD: kf | ground-truth")
    x.add_argument("--against", default="learned",
                   help="rd-compare: the estimate beside the analytic residual: learned (π_RD) | window "
                        "(resdyn-window)")
    x.add_argument("--payload", type=float, default=6.0, help="robustness: payload mass (kg)")
    x.add_argument("--push-force", type=float, default=60.0, help="robustness: push force (N)")
    x.add_argument("--push-sweep", default="40,60,80,100,120",
                   help="robustness: push magnitudes (N, comma-separated) of the push-magnitude sweep, each run on "
                        "the --variants; empty: no sweep")
    x.add_argument("--variants", type=int, default=5,
                   help="robustness: seeded variants of the push sequence (shuffled order, magnitude x U[0.8, 1.2])")
    x.add_argument("--out", default=None)
    x.add_argument("--policy", default=None, help="robustness: π_RF checkpoint for res-all (default: the shipped one)")
    x.add_argument("--seeds", type=int, default=20)
    x.add_argument("--duration", type=float, default=10.0)

    k = sub.add_parser("soak", help="randomised episodes over every controller, estimator and terrain: crashes, "
                                    "NaNs, QP failures")
    k.add_argument("--episodes", type=int, default=1000)
    k.add_argument("--duration", type=float, default=3.0, help="seconds per episode")
    k.add_argument("--seed", type=int, default=5000)
    k.add_argument("--jobs", type=int, default=2)
    k.add_argument("--ray", default=None,
                   help="run on Ray: local (start one here) | auto (join this machine's cluster) | HOST:PORT")
    k.add_argument("--out", default="runs/soak")

    b = sub.add_parser("bench", help="speed figures, each beside a baseline measured in the same run")
    b.add_argument("what", nargs="?", default="control",
                   help="control (MPC tick, closed-loop overhead) | train (PPO throughput against bare physics) | "
                        "eval (episodes/s on the local pool and on Ray)")
    b.add_argument("--json", default=None)
    b.add_argument("--worlds", type=int, default=100)
    b.add_argument("--seconds", type=float, default=1.0)
    b.add_argument("--workers", type=int, default=2)
    b.add_argument("--repeats", type=int, default=3, help="train: interleaved rounds (bare, fast, numpy) (default 3)")

    e = sub.add_parser("eval", help="held-out Table I evaluation set, per controller")
    e.add_argument("--controllers", default="vanilla-mpc,res-dyn,res-const,res-all",
                   help="comma-separated controller[:rd[:estimator]], e.g. res-all,res-all:learned:kf")
    e.add_argument("--rd-checkpoint", default=None, help="π_RD checkpoint for :learned variants")
    e.add_argument("--episodes", type=int, default=200)
    e.add_argument("--seed", type=int, default=1000)
    e.add_argument("--policy", default=None)
    e.add_argument("--out", default="runs/eval")
    e.add_argument("--jobs", type=int, default=1, help="processes (the results do not depend on it)")
    e.add_argument("--ray", default=None,
                   help="run on Ray: local (start one here) | auto (join this machine's cluster) | HOST:PORT")
    e.add_argument("--cmd-ramp", type=float, default=None,
                   help="seconds over which each command ramps in (default: the training env's, 1 s)")
    e.add_argument("--disturbances", default="none",
                   help="none (Table I only) | train (also the training env's pushes and payload positions)")

    t = sub.add_parser("train", help="train the residual footstep policy with PPO (rsl-rl-lib)")
    t.add_argument("--out", default="runs/train")
    t.add_argument("--iterations", type=int, default=500)
    t.add_argument("--num-envs", type=int, default=100)
    t.add_argument("--workers", type=int, default=2)
    t.add_argument("--ray", default=None,
                   help="run the workers as Ray actors: local | auto | HOST:PORT (default: local processes)")
    t.add_argument("--rollout", default="async",
                   help="async (each worker runs the policy on its envs for the whole rollout; default) | sync "
                        "(the main process runs the policy, every env step waits for all workers)")
    t.add_argument("--compiled-mpc", action=argparse.BooleanOptionalAction, default=True,
                   help="solve the worlds' MPC QPs in one compiled call (MPCConfig.compiled; the same forces to "
                        "rounding; default on, --no-compiled-mpc: the numpy MPC)")
    t.add_argument("--leg-loop", default="compiled",
                   help="compiled (the nine leg ticks between two MPC ticks run world by world in one numba call; "
                        "default) | numpy (the batched numpy loop, which the shipped checkpoint was trained on)")
    t.add_argument("--seed", type=int, default=0)
    t.add_argument("--save-every", type=int, default=5)
    t.add_argument("--randomize-mpc-weights", action=argparse.BooleanOptionalAction, default=True,
                   help="draw the MPC's cost weights per episode (w_p, w_phi in [10, 30], w_v, w_omega in "
                        "[0.1, 0.3]) and apply them to that episode's MPC (default: on, the paper's model)")
    t.add_argument("--resume", action="store_true")
    t.add_argument("--variant", default="res-all",
                   help="the learned controller to train: res-all (π_RF; default) | fpos-phase | phase | "
                        "fpos-phase-dynRL | jpos-dynRL (the paper's learned baselines, resloco.residual.variants)")
    t.add_argument("--preset", default="table1",
                   help="randomisation ranges: table1 (the paper's Table I; default) | table3 (Table I with the "
                        "ablation's payload M_p in [0.9, 1.8]M and h_env in [0, 0.2] m)")
    t.add_argument("--init-std", type=float, default=None,
                   help="initial noise of the twelve foothold actions (default: PPOConfig's, 0.15)")
    t.add_argument("--phase-std", type=float, default=None,
                   help="noise of the four phase actions (fresh run: default PPOConfig's, 0.5; --resume: reset "
                        "it to this)")
    t.add_argument("--phase-bias", type=float, default=0.0,
                   help="mean of the four phase actions (fresh run: their initial value; --resume: added to the "
                        "loaded policy's, then --critic-warmup critic-only iterations)")
    t.add_argument("--reset-head", action="store_true",
                   help="with --resume: re-initialise the actor's output layer (near-zero residual) before "
                        "--phase-bias, then --critic-warmup critic-only iterations")
    t.add_argument("--critic-warmup", type=int, default=None,
                   help="first iterations that train the critic only (default: PPOConfig's, 20)")
    t.add_argument("--gamma", type=float, default=0.996,
                   help="PPO discount (Table IV: 0.996); on --resume with another value, the first "
                        "--critic-warmup iterations train the critic alone")
    t.add_argument("--steps-per-env", type=int, default=200,
                   help="policy steps per env in each PPO update (Table IV: 200)")
    t.add_argument("--lr", type=float, default=5e-4,
                   help="PPO learning rate (Table IV: 5e-4); on --resume it replaces the checkpoint's")
    t.add_argument("--lr-schedule", default="adaptive",
                   help="adaptive (rsl_rl's KL-driven, from --lr; default) | fixed (--lr throughout)")
    t.add_argument("--no-curriculum", action="store_true", help="train on the full Table I ranges from the start")
    t.add_argument("--curriculum-start", type=float, default=0.2, help="first curriculum level, in [0, 1]")
    t.add_argument("--dataset", default=None, help="collect the residual-dynamics dataset into this folder")
    t.add_argument("--dataset-max-samples", type=int, default=None, help="per worker")
    t.add_argument("--dataset-env-stride", type=int, default=1, help="record every k-th env only")
    t.add_argument("--freeze-hidden", action="store_true",
                   help="PPO updates only the actor's output layer and noise (hidden layers kept)")
    t.add_argument("--fall-penalty", type=float, default=None,
                   help="reward of the tick that ends in a fall (r_fail; default EnvConfig's, -2; a second of "
                        "perfect walking earns 2)")
    t.add_argument("--val-every", type=int, default=50,
                   help="every N iterations, evaluate the policy as res-all on a validation set and keep the "
                        "best in best.pt (0: never; default 50)")
    t.add_argument("--val-episodes", type=int, default=100)
    t.add_argument("--val-seed", type=int, default=2000, help="the validation set's seed (the eval's is 1000)")
    t.add_argument("--val-disturbances", default="none",
                   help="none | train: the validation set with the training env's pushes and payload positions")

    f = sub.add_parser("fit-rd", help="train π_RD (learned residual dynamics) on the collected dataset")
    f.add_argument("--dataset", default="runs/rd_dataset")
    f.add_argument("--out", default="runs/fit_rd")
    f.add_argument("--history", type=int, default=4)
    f.add_argument("--epochs", type=int, default=40)
    f.add_argument("--samples-per-epoch", type=int, default=1_000_000)
    f.add_argument("--batch-size", type=int, default=4096)
    f.add_argument("--lr", type=float, default=None,
                   help="Adam learning rate (default 1e-3); with --resume it replaces the saved rate")
    f.add_argument("--lr-plateau", type=int, default=2,
                   help="halve the rate after every N epochs without a better held-out loss; 0: fixed")
    f.add_argument("--feedback-noise", type=float, default=0.1)
    f.add_argument("--max-samples", type=int, default=None)
    f.add_argument("--no-feedback", action="store_true",
                   help="zero the f̂_{k-1} input (measurements only; closed loop = teacher-forced)")
    f.add_argument("--patience", type=int, default=5)
    f.add_argument("--seed", type=int, default=0)
    f.add_argument("--resume", action="store_true")

    o = sub.add_parser("export", help="export π_RF and / or π_RD to ONNX and check parity with PyTorch")
    o.add_argument("--policy", default=None, help="π_RF checkpoint (resloco train)")
    o.add_argument("--rd", default=None, help="π_RD checkpoint (resloco fit-rd)")
    o.add_argument("--out", default="runs/export")
    return p


def _check_args(a) -> None:
    """Checks every command shares: no NaN or infinite number in any flag, and an output folder that can be
    written (made here, before any simulation starts)."""
    for name, v in vars(a).items():
        if isinstance(v, float) and not np.isfinite(v):
            raise ValueError(f"--{name.replace('_', '-')} {v} is not a finite number")
    out = getattr(a, "out", None)
    if isinstance(out, str) and out:
        os.makedirs(out, exist_ok=True)
        probe = os.path.join(out, ".resloco-write-test")
        with open(probe, "w"):
            pass
        os.remove(probe)

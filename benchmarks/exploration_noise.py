"""What the exploration noise alone does to the nominal controller, per-tick against held residuals.

    python benchmarks/exploration_noise.py [--envs 60] [--seed 5] [--level 1.0]

The zero residual plus Gaussian action noise (by default σ 0.3 on the twelve foothold actions, 0.5 on
the four phase actions), run in ``ResidualFootstepEnv`` until each env's first
episode ends, under two controller designs: ``per-tick`` (every MPC tick's residual moves the swing
targets, each leg integrates its own phase residual) and ``held`` (the default: the foothold residual
is held from lift-off to touchdown, the mean phase residual is held over each segment). The noise-free
zero residual is the baseline. Prints the share of first episodes that fell and their mean length.
"""

import argparse
from dataclasses import replace

import numpy as np
import torch

from resloco.control.controller import ControllerConfig
from resloco.learn.env import EnvConfig, ResidualFootstepEnv

DESIGNS = {
    "per-tick": dict(hold_foothold_residual=False, phase_residual="per_leg", hold_phase_residual=False),
    "held": {},
}


def first_episodes(design: dict, std: np.ndarray, n: int, seed: int, level: float) -> tuple[float, float]:
    ctl = replace(ControllerConfig(), **design)
    env = ResidualFootstepEnv(EnvConfig(num_envs=n, seed=seed, level=level, controller=ctl))
    rng = np.random.default_rng(seed)
    done_once, failed, length = np.zeros(n, bool), np.zeros(n, bool), np.full(n, env.max_episode_length)
    for t in range(env.max_episode_length):
        a = rng.standard_normal((n, 16)) * std
        _, _, d, ex = env.step(torch.from_numpy(a.astype(np.float32)))
        d, to = d.numpy(), ex["time_outs"].numpy()
        new = d & ~done_once
        failed |= new & ~to
        length[new] = t + 1
        done_once |= d
        if done_once.all():
            break
    return float(failed.mean()), float(length.mean())


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--envs", type=int, default=60)
    ap.add_argument("--seed", type=int, default=5)
    ap.add_argument("--level", type=float, default=1.0)
    ap.add_argument("--std-foothold", type=float, default=0.3)
    ap.add_argument("--std-phase", type=float, default=0.5)
    ap.add_argument("--designs", default="zero,per-tick,held")
    a = ap.parse_args()
    torch.set_num_threads(1)
    noisy = np.r_[np.full(12, a.std_foothold), np.full(4, a.std_phase)]
    rows = [("zero residual, no noise", {}, np.zeros(16))] + [(f"noise, {k}", d, noisy) for k, d in DESIGNS.items()]
    keep = a.designs.split(",")
    rows = [r for r, k in zip(rows, ["zero", *DESIGNS]) if k in keep]
    print(f"| design (level {a.level}, {a.envs} envs, seed {a.seed}, σ foothold {a.std_foothold}, σ phase "
          f"{a.std_phase}) | first episodes fallen | mean length (ticks) |")
    print("|---|---|---|")
    for name, design, std in rows:
        fell, length = first_episodes(design, std, a.envs, a.seed, a.level)
        print(f"| {name} | {100 * fell:.0f} % | {length:.0f} |", flush=True)


if __name__ == "__main__":
    main()

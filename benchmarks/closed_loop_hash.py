"""A fingerprint of a closed loop, for checking that a refactor is bit-identical.

20 training envs (seed 5), 150 env steps with seeded random actions of the initial policy's size; the
SHA-1 of every step's qpos and MPC forces. Run it before and after a change: equal digests mean bitwise
the same simulation. ``--leg-loop numpy`` hashes the batched numpy loop (the reference),
``compiled`` the default of every closed loop. From the repository root:

    python benchmarks/closed_loop_hash.py --leg-loop numpy
"""

import argparse
import hashlib

import torch

from resloco.learn.env import EnvConfig, ResidualFootstepEnv


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--leg-loop", choices=("compiled", "numpy"), default="numpy")
    a = ap.parse_args()
    torch.set_num_threads(1)
    env = ResidualFootstepEnv(EnvConfig(num_envs=20, seed=5, fused_leg_loop=a.leg_loop == "compiled"))
    g = torch.Generator().manual_seed(0)
    std = torch.tensor([0.05] * 12 + [0.3] * 4)
    h = hashlib.sha1()
    for _ in range(150):
        env.step(torch.randn(20, 16, generator=g) * std)
        h.update(env.sim.qpos.tobytes())
        h.update(env.ctl.mpc.last_u.tobytes())
    print(h.hexdigest())


if __name__ == "__main__":
    main()

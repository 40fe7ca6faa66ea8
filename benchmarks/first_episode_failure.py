"""How often a π_RF checkpoint falls in the training env itself, and how late.

    python benchmarks/first_episode_failure.py CHECKPOINT det|stoch [SEED]

60 envs of ``ResidualFootstepEnv`` at curriculum level 1 (full Table I ranges, pushes and payload
positions on), each followed until its first episode ends (fall, time-out at 1 000 ticks or leaving the
terrain). ``det`` runs the actor's mean action, as every controller and eval does; ``stoch`` adds the
policy's own Gaussian noise, as PPO's rollouts do. Prints the share of first episodes that ended in a
fall and their mean length in ticks (a survivor counts 1 000).
"""

import sys

import numpy as np
import torch

from resloco.learn.env import EnvConfig, ResidualFootstepEnv
from resloco.residual.footstep import PolicyFootstepResidual


def main(ckpt: str, mode: str, seed: int = 5, n: int = 60) -> None:
    if mode not in ("det", "stoch"):
        raise SystemExit(f"mode {mode!r} is not known; allowed: det, stoch")
    torch.set_num_threads(1)
    env = ResidualFootstepEnv(EnvConfig(num_envs=n, seed=seed, level=1.0))
    pol = PolicyFootstepResidual(ckpt, n)
    std = torch.load(ckpt, weights_only=True)["actor_state_dict"]["distribution.std_param"].numpy()
    rng = np.random.default_rng(seed)
    done_once, failed, length = np.zeros(n, bool), np.zeros(n, bool), np.full(n, env.max_episode_length)
    obs = env.obs.copy()
    for t in range(env.max_episode_length):
        a = pol.action(obs)
        if mode == "stoch":
            a = a + rng.standard_normal(a.shape) * std
        o, _, d, ex = env.step(torch.from_numpy(a.astype(np.float32)))
        obs, d, to = o["policy"].numpy(), d.numpy(), ex["time_outs"].numpy()
        new = d & ~done_once
        failed |= new & ~to
        length[new] = t + 1
        done_once |= d
    print(f"{ckpt} {mode}: {100 * failed.mean():.0f} % of {n} first episodes fell; "
          f"mean first-episode length {length.mean():.0f} ticks")


if __name__ == "__main__":
    main(sys.argv[1], sys.argv[2], *(int(v) for v in sys.argv[3:4]))

"""Cost of one MuJoCo step while trotting, against the bare step and with MuJoCo's own timers.

50 training-env worlds (Table I mixed terrain, seed 123) trot for 1.5 s with a zero residual; their
state is saved, then 100 steps are timed three ways from that same state: bare ``mj_step`` (with the
controller's last torques), ``BatchSim.step`` (the per-world Python work included), and MuJoCo's timers.

    python benchmarks/physics_probe.py
"""

import time
from collections import Counter

import mujoco
import numpy as np
import torch

from resloco.learn.env import EnvConfig, ResidualFootstepEnv

N_ENVS, N_STEPS = 50, 100


def main() -> None:
    env = ResidualFootstepEnv(EnvConfig(num_envs=N_ENVS, seed=123))
    for _ in range(150):
        env.step(torch.zeros(N_ENVS, 16))
    sim = env.sim
    worlds = [(w.model, w.data) for w in sim.worlds]
    saved = [(d.qpos.copy(), d.qvel.copy(), d.time) for _, d in worlds]

    def restore():
        for (m, d), (q, v, t) in zip(worlds, saved):
            d.qpos[:], d.qvel[:], d.time = q, v, t
            mujoco.mj_forward(m, d)

    tau = sim.tau.copy()
    restore()
    t0 = time.perf_counter()
    for _ in range(N_STEPS):
        for i, (m, d) in enumerate(worlds):
            d.ctrl[:] = tau[i]
            mujoco.mj_step(m, d)
    bare = (time.perf_counter() - t0) / N_STEPS / N_ENVS * 1e6
    restore()
    t0 = time.perf_counter()
    for _ in range(N_STEPS):
        sim.step(tau)
    batch = (time.perf_counter() - t0) / N_STEPS / N_ENVS * 1e6
    print(f"terrains {dict(Counter(w.cfg.terrain.kind for w in sim.worlds))}, mean contacts "
          f"{np.mean([d.ncon for _, d in worlds]):.1f}, constraint rows {np.mean([d.nefc for _, d in worlds]):.1f}")
    print(f"bare mj_step {bare:.1f} us per world step; BatchSim.step {batch:.1f} us")
    restore()
    for _, d in worlds:
        for t in d.timer:
            t.duration, t.number = 0.0, 0
    for _ in range(N_STEPS):
        for i, (m, d) in enumerate(worlds):
            d.ctrl[:] = tau[i]
            mujoco.mj_step(m, d)
    names = [mujoco.mjtTimer(i).name for i in range(len(worlds[0][1].timer))]
    for k, name in enumerate(names):
        us = sum(d.timer[k].duration for _, d in worlds) / N_STEPS / N_ENVS * 1e6
        if us > 0.05:
            print(f"  {name:26s} {us:6.1f} us")


if __name__ == "__main__":
    main()

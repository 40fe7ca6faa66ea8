"""Why the compiled leg loop is faster: the same physics steps, inside the env and bare.

50 trotting worlds in one process, the batched numpy leg loop (``fused_leg_loop=False``). Each round
records the torques of 20 env steps (200 physics steps per world), then replays them bare from the
same start states twice: one step of each world in turn (the numpy loop's order), and 10 steps of one
world before the next (the compiled loop's order). Same inputs, same trajectories (the script counts
the worlds that end bitwise equal; a world that reset inside the window does not). From the
repository root:

    python benchmarks/leg_loop_probe.py
"""

import time

import mujoco
import numpy as np
import torch

from resloco.learn.env import EnvConfig, ResidualFootstepEnv


def main(rounds: int = 4) -> None:
    torch.set_num_threads(1)
    env = ResidualFootstepEnv(EnvConfig(num_envs=50, fused_leg_loop=False))
    zero = torch.zeros(50, 16)
    for _ in range(100):
        env.step(zero)
    worlds = [(w.model, w.data) for w in env.sim.worlds]
    sim, step = env.sim, env.sim.step
    rec = []

    def recording(tau, active=None):
        rec.append(tau.copy())
        step(tau, active)

    sim.step = recording
    for _ in range(rounds):
        start = []
        for m, d in worlds:
            s = mujoco.MjData(m)
            mujoco.mj_copyData(s, m, d)
            start.append(s)
        rec.clear()
        t0 = dict(env.timing)
        for _ in range(20):
            env.step(zero)
        n = len(rec) * len(worlds)
        in_env = (env.timing["physics_s"] - t0["physics_s"]) / n * 1e6
        end = [d.qpos.copy() for _, d in worlds]
        out = {}
        for order in ("in turn", "10 in a row"):
            for (m, d), s in zip(worlds, start):
                mujoco.mj_copyData(d, m, s)
            t = time.perf_counter()
            if order == "in turn":
                for tau in rec:
                    for i, (m, d) in enumerate(worlds):
                        d.ctrl[:] = tau[i]
                        mujoco.mj_step(m, d)
            else:
                for k in range(0, len(rec), 10):
                    for i, (m, d) in enumerate(worlds):
                        for tau in rec[k:k + 10]:
                            d.ctrl[:] = tau[i]
                            mujoco.mj_step(m, d)
            out[order] = (time.perf_counter() - t) / n * 1e6
            same = sum(np.array_equal(e, d.qpos) for e, (_, d) in zip(end, worlds))
        print(f"mj_step inside the env (numpy loop): {in_env:6.1f} us;  bare replay, in turn: {out['in turn']:6.1f} us;"
              f"  bare replay, 10 in a row: {out['10 in a row']:6.1f} us;  worlds bitwise equal: {same}/{len(worlds)}")


if __name__ == "__main__":
    main()

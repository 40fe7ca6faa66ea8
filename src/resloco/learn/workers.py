"""Split one VecEnv over worker processes (``--workers``), so both cores step worlds during collection.

Each worker owns a :class:`ResidualFootstepEnv` with a slice of the envs and its own seed; the main
process only concatenates numpy arrays (and runs the PPO update while the workers wait).
"""

from __future__ import annotations

import multiprocessing as mp
import resource
import time
from dataclasses import replace

import numpy as np
import torch
from tensordict import TensorDict

from resloco.learn.env import NUM_ACTIONS, EnvConfig, ResidualFootstepEnv

try:
    from rsl_rl.env import VecEnv
except ImportError:  # pragma: no cover
    VecEnv = object  # type: ignore


def _worker(conn, cfg: EnvConfig) -> None:
    torch.set_num_threads(1)
    env = ResidualFootstepEnv(cfg)
    conn.send(env.obs.copy())
    first_step = None
    cpu0 = None
    while True:
        cmd, arg = conn.recv()
        if cmd == "step":
            if first_step is None:
                first_step = time.perf_counter()
                cpu0 = resource.getrusage(resource.RUSAGE_SELF)
            obs, rew, done, extras = env.step(torch.from_numpy(arg))
            conn.send((obs["policy"].numpy(), rew.numpy(), done.numpy(), extras["time_outs"].numpy(),
                       {k: float(v) for k, v in extras["log"].items()}))
        elif cmd == "level":
            env.set_level(arg)
        elif cmd == "timing":
            alive = 0.0 if first_step is None else time.perf_counter() - first_step
            conn.send({**env.timing_summary(), "wall_s": alive, **cpu_since(cpu0)})
        elif cmd == "close":
            if env.dataset is not None:
                env.dataset.flush()
            conn.close()
            return


def cpu_since(r0) -> dict:
    """User and system CPU seconds of this process since the rusage snapshot r0 (zeros if None)."""
    if r0 is None:
        return {"cpu_user_s": 0.0, "cpu_sys_s": 0.0}
    r = resource.getrusage(resource.RUSAGE_SELF)
    return {"cpu_user_s": r.ru_utime - r0.ru_utime, "cpu_sys_s": r.ru_stime - r0.ru_stime}


def split_counts(num_envs: int, workers: int) -> list[int]:
    base, extra = divmod(num_envs, workers)
    return [base + (1 if i < extra else 0) for i in range(workers)]


class ParallelEnv(VecEnv):
    def __init__(self, cfg: EnvConfig, workers: int = 2, device: str = "cpu"):
        if workers < 1 or workers > cfg.num_envs:
            raise ValueError(f"workers {workers} must be between 1 and num_envs={cfg.num_envs}")
        self.cfg = cfg
        self.num_envs = cfg.num_envs
        self.num_actions = NUM_ACTIONS
        self.max_episode_length = cfg.episode_length
        self.device = device
        self.episode_length_buf = torch.zeros(self.num_envs, dtype=torch.long)
        ctx = mp.get_context("spawn")
        self.counts = split_counts(cfg.num_envs, workers)
        self.bounds = np.cumsum([0] + self.counts)
        self.conns, self.procs = [], []
        for k, n in enumerate(self.counts):
            parent, child = ctx.Pipe()
            p = ctx.Process(target=_worker, args=(child, replace(cfg, num_envs=n, seed=cfg.seed * 1000 + k,
                                                                     writer_id=k)), daemon=True)
            p.start()
            self.conns.append(parent)
            self.procs.append(p)
        self.obs = np.concatenate([c.recv() for c in self.conns], axis=0)
        self.level = cfg.level

    def get_observations(self) -> TensorDict:
        o = torch.from_numpy(self.obs.copy())
        return TensorDict({"policy": o, "critic": o}, batch_size=[self.num_envs])

    def step(self, actions: torch.Tensor):
        a = actions.detach().cpu().numpy()
        for k, c in enumerate(self.conns):
            c.send(("step", a[self.bounds[k]:self.bounds[k + 1]]))
        parts = [c.recv() for c in self.conns]
        self.obs = np.concatenate([p[0] for p in parts])
        rew = np.concatenate([p[1] for p in parts])
        done = np.concatenate([p[2] for p in parts])
        to = np.concatenate([p[3] for p in parts])
        self.episode_length_buf += 1
        self.episode_length_buf[torch.from_numpy(done)] = 0
        logs = {k: float(np.mean([p[4][k] for p in parts])) for k in parts[0][4]}
        return (self.get_observations(), torch.from_numpy(rew), torch.from_numpy(done),
                {"time_outs": torch.from_numpy(to), "log": logs})

    def set_level(self, level: float) -> None:
        for c in self.conns:
            c.send(("level", float(level)))
        self.level = float(level)

    def timing_summary(self) -> list[dict]:
        """Per worker: its accumulated step times (``ResidualFootstepEnv.timing_summary``) and the wall
        time since its first step, so busy = step_s / wall_s."""
        for c in self.conns:
            c.send(("timing", None))
        return [c.recv() for c in self.conns]

    def close(self) -> None:
        for c in self.conns:
            try:
                c.send(("close", None))
            except (BrokenPipeError, OSError):
                pass
        for p in self.procs:
            p.join(timeout=5)

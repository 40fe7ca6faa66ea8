"""Split one VecEnv over worker processes (``--workers``), so both cores step worlds during collection.

Each worker owns a :class:`ResidualFootstepEnv` with a slice of the envs and its own seed. Two ways to
collect a PPO rollout (``TrainConfig.rollout``):

- ``sync``: the main process runs the policy; every env step is a round trip to all workers, which wait
  for the slowest of them and for the policy at every step (rsl_rl's own loop).
- ``async`` (:func:`collect`): each worker gets a copy of the actor and the critic and runs the whole
  rollout on its own, policy included, then sends it back at once; the workers meet only at the PPO
  update. The policy is the same in both (the observation normaliser does not change during a rollout
  in rsl_rl either), so the transitions follow the same distribution; only the random streams differ.
"""

from __future__ import annotations

import copy
import multiprocessing as mp
import resource
import time
from dataclasses import replace

import numpy as np
import torch
from tensordict import TensorDict

from resloco.learn.env import NUM_ACTIONS, EnvConfig, ResidualFootstepEnv, obs_dict

try:
    from rsl_rl.env import VecEnv
except ImportError:  # pragma: no cover
    VecEnv = object  # type: ignore


def _worker(conn, cfg: EnvConfig) -> None:
    torch.set_num_threads(1)
    torch.manual_seed(cfg.seed)  # the action noise of async rollouts
    env = ResidualFootstepEnv(cfg)
    conn.send(env.obs.copy())
    first_step = None
    cpu0 = None
    while True:
        cmd, arg = conn.recv()
        if cmd in ("step", "rollout") and first_step is None:
            first_step = time.perf_counter()
            cpu0 = resource.getrusage(resource.RUSAGE_SELF)
        if cmd == "step":
            obs, rew, done, extras = env.step(torch.from_numpy(arg))
            conn.send((obs["critic"].numpy(), rew.numpy(), done.numpy(), extras["time_outs"].numpy(),
                       {k: float(v) for k, v in extras["log"].items()}))
        elif cmd == "rollout":
            actor, critic, num_steps = arg
            conn.send(collect(env, actor, critic, num_steps))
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


def collect(env, actor, critic, num_steps: int) -> dict:
    """Run ``num_steps`` env steps with actions sampled from ``actor`` (rsl_rl model, stochastic output)
    and values from ``critic``; return the rollout as numpy arrays with a leading time axis: ``obs``
    (the observation each action was taken in), ``actions``, ``values`` (T, n, 1), ``log_prob`` (T, n),
    ``dist`` (the distribution's parameters, e.g. mean and std), ``rewards``, ``dones``, ``time_outs``,
    and ``last_obs`` (the observation after the last step, for the bootstrap). ``env.obs`` goes on from
    where it was. The policy's time goes into ``env.timing["policy_s"]``."""
    o = env.get_observations()
    n = o.batch_size[0]
    out = {"obs": np.empty((num_steps, *o["critic"].shape), np.float32),
           "rewards": np.empty((num_steps, n), np.float32), "dones": np.empty((num_steps, n), bool),
           "time_outs": np.empty((num_steps, n), bool)}
    cols: dict[str, list] = {"actions": [], "values": [], "log_prob": [], "dist": []}
    policy_s = 0.0
    with torch.inference_mode():
        for t in range(num_steps):
            t0 = time.perf_counter()
            a = actor(o, stochastic_output=True)
            cols["values"].append(critic(o))
            cols["log_prob"].append(actor.get_output_log_prob(a))
            cols["dist"].append(tuple(p.clone() for p in actor.output_distribution_params))
            cols["actions"].append(a)
            policy_s += time.perf_counter() - t0
            out["obs"][t] = o["critic"].numpy()  # the actor's and the critic's inputs
            o, rew, done, extras = env.step(a)
            out["rewards"][t] = rew.numpy()
            out["dones"][t] = done.numpy()
            out["time_outs"][t] = extras["time_outs"].numpy()
    for k in ("actions", "values", "log_prob"):
        out[k] = torch.stack(cols[k]).numpy()
    out["dist"] = tuple(torch.stack(p).numpy() for p in zip(*cols["dist"]))
    out["last_obs"] = o["critic"].numpy().copy()
    env.timing["policy_s"] += policy_s
    return out


def _policy_copy(model):
    """A CPU copy of an rsl_rl model to send to a worker, without the torch distribution of its last
    forward pass (whose tensors cannot be copied; the next forward pass makes a new one)."""
    dist = getattr(model, "distribution", None)
    last = getattr(dist, "_distribution", None)
    if last is not None:
        dist._distribution = None
    try:
        return copy.deepcopy(model).cpu().eval()
    finally:
        if last is not None:
            dist._distribution = last


def cpu_since(r0) -> dict:
    """User and system CPU seconds of this process since the rusage snapshot r0 (zeros if None)."""
    if r0 is None:
        return {"cpu_user_s": 0.0, "cpu_sys_s": 0.0}
    r = resource.getrusage(resource.RUSAGE_SELF)
    return {"cpu_user_s": r.ru_utime - r0.ru_utime, "cpu_sys_s": r.ru_stime - r0.ru_stime}


def split_counts(num_envs: int, workers: int) -> list[int]:
    base, extra = divmod(num_envs, workers)
    return [base + (1 if i < extra else 0) for i in range(workers)]


def worker_configs(cfg: EnvConfig, workers: int) -> list[EnvConfig]:
    """The env config of each worker: its slice of the envs, its own seed and dataset writer id."""
    return [replace(cfg, num_envs=n, seed=cfg.seed * 1000 + k, writer_id=k)
            for k, n in enumerate(split_counts(cfg.num_envs, workers))]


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
        for wcfg in worker_configs(cfg, workers):
            parent, child = ctx.Pipe()
            p = ctx.Process(target=_worker, args=(child, wcfg), daemon=True)
            p.start()
            self.conns.append(parent)
            self.procs.append(p)
        self.obs = np.concatenate([c.recv() for c in self.conns], axis=0)
        self.level = cfg.level

    def get_observations(self) -> TensorDict:
        return obs_dict(self.obs.copy())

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

    def rollout(self, actor, critic, num_steps: int) -> dict:
        """An async rollout (:func:`collect`) in every worker at once, joined along the env axis."""
        actor, critic = _policy_copy(actor), _policy_copy(critic)
        for c in self.conns:
            c.send(("rollout", (actor, critic, num_steps)))
        parts = [c.recv() for c in self.conns]
        out = {k: np.concatenate([p[k] for p in parts], axis=1) for k in parts[0] if k not in ("dist", "last_obs")}
        out["dist"] = tuple(np.concatenate(ps, axis=1) for ps in zip(*[p["dist"] for p in parts]))
        out["last_obs"] = np.concatenate([p["last_obs"] for p in parts], axis=0)
        self.obs = out["last_obs"].copy()
        for d in out["dones"]:
            self.episode_length_buf += 1
            self.episode_length_buf[torch.from_numpy(d)] = 0
        return out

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

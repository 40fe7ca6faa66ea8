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
        self._ctx = mp.get_context("spawn")
        self.counts = split_counts(cfg.num_envs, workers)
        self.bounds = np.cumsum([0] + self.counts)
        self.configs = worker_configs(cfg, workers)
        self.conns, self.procs = [None] * workers, [None] * workers
        self.restarts = 0
        """Workers that died (killed, or aborted by a MuJoCo error) and were started afresh."""
        self.level = cfg.level
        for k in range(workers):
            self._start(k)
        self.obs = np.concatenate([self._first_obs(k) for k in range(workers)], axis=0)

    def _start(self, k: int, attempt: int = 0) -> None:
        """Start worker k; a restart gets a fresh seed (its episodes are not a replay) and the current level."""
        cfg = self.configs[k]
        if attempt:
            cfg = replace(cfg, seed=cfg.seed + 1_000_003 * attempt, level=self.level)
        parent, child = self._ctx.Pipe()
        p = self._ctx.Process(target=_worker, args=(child, cfg), daemon=True)
        p.start()
        child.close()  # only the worker holds this end: its death ends the pipe (EOF here)
        self.conns[k], self.procs[k] = parent, p

    def _first_obs(self, k: int) -> np.ndarray:
        return self.conns[k].recv()

    def _restart(self, k: int) -> np.ndarray:
        """Replace dead worker k by a fresh one; returns its first observation."""
        import warnings

        self.restarts += 1
        try:
            self.procs[k].kill()
            self.procs[k].join(timeout=5)
        except (OSError, ValueError, AttributeError):
            pass
        warnings.warn(f"training worker {k} died (exit code {self.procs[k].exitcode}); restarted it with fresh "
                      f"episodes ({self.restarts} restart(s) so far)", RuntimeWarning, stacklevel=3)
        self._start(k, attempt=self.restarts)
        obs = self._first_obs(k)
        self.obs[self.bounds[k]:self.bounds[k + 1]] = obs
        return obs

    def _call(self, k: int, msg) -> object:
        """Send ``msg`` to worker k and return its answer; a worker that died meanwhile is restarted and
        asked again (``_restart``)."""
        for _ in range(3):
            try:
                self.conns[k].send(msg)
                return self.conns[k].recv()
            except (EOFError, BrokenPipeError, ConnectionResetError, OSError):
                self._restart(k)
        raise RuntimeError(f"training worker {k} died three times in a row on {msg[0]!r}")

    def get_observations(self) -> TensorDict:
        return obs_dict(self.obs.copy())

    def step(self, actions: torch.Tensor):
        a = actions.detach().cpu().numpy()
        parts = [self._step_part(k, a[self.bounds[k]:self.bounds[k + 1]]) for k in range(len(self.conns))]
        self.obs = np.concatenate([p[0] for p in parts])
        rew = np.concatenate([p[1] for p in parts])
        done = np.concatenate([p[2] for p in parts])
        to = np.concatenate([p[3] for p in parts])
        self.episode_length_buf += 1
        self.episode_length_buf[torch.from_numpy(done)] = 0
        keys = set.intersection(*(set(p[4]) for p in parts))
        logs = {k: float(np.mean([p[4][k] for p in parts])) for k in sorted(keys)}
        return (self.get_observations(), torch.from_numpy(rew), torch.from_numpy(done),
                {"time_outs": torch.from_numpy(to), "log": logs})

    def _step_part(self, k: int, a: np.ndarray):
        """Worker k's step; if it died, its envs start afresh: their step ends the episodes as time-outs."""
        try:
            self.conns[k].send(("step", a))
            return self.conns[k].recv()
        except (EOFError, BrokenPipeError, ConnectionResetError, OSError):
            obs = self._restart(k)
            n = obs.shape[0]
            return obs, np.zeros(n, np.float32), np.ones(n, bool), np.ones(n, bool), {}

    def rollout(self, actor, critic, num_steps: int) -> dict:
        """An async rollout (:func:`collect`) in every worker at once, joined along the env axis. A worker
        that dies is restarted and runs its share again from fresh episodes."""
        actor, critic = _policy_copy(actor), _policy_copy(critic)
        msg = ("rollout", (actor, critic, num_steps))
        for c in self.conns:
            try:
                c.send(msg)
            except (BrokenPipeError, ConnectionResetError, OSError):
                pass  # answered by _call below
        parts = []
        for k in range(len(self.conns)):
            try:
                parts.append(self.conns[k].recv())
            except (EOFError, BrokenPipeError, ConnectionResetError, OSError):
                self._restart(k)
                parts.append(self._call(k, msg))
        out = {k: np.concatenate([p[k] for p in parts], axis=1) for k in parts[0] if k not in ("dist", "last_obs")}
        out["dist"] = tuple(np.concatenate(ps, axis=1) for ps in zip(*[p["dist"] for p in parts]))
        out["last_obs"] = np.concatenate([p["last_obs"] for p in parts], axis=0)
        self.obs = out["last_obs"].copy()
        for d in out["dones"]:
            self.episode_length_buf += 1
            self.episode_length_buf[torch.from_numpy(d)] = 0
        return out

    def set_level(self, level: float) -> None:
        self.level = float(level)
        for k, c in enumerate(self.conns):
            try:
                c.send(("level", float(level)))
            except (BrokenPipeError, ConnectionResetError, OSError):
                self._restart(k)  # a restarted worker starts at the current level

    def timing_summary(self) -> list[dict]:
        """Per worker: its accumulated step times (``ResidualFootstepEnv.timing_summary``) and the wall
        time since its first step, so busy = step_s / wall_s."""
        return [self._call(k, ("timing", None)) for k in range(len(self.conns))]

    def close(self) -> None:
        for c in self.conns:
            try:
                c.send(("close", None))
            except (BrokenPipeError, OSError):
                pass
        for p in self.procs:
            p.join(timeout=5)

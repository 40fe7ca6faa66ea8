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

from resloco.learn.config import EnvConfig
from resloco.learn.env import ResidualFootstepEnv, obs_dict, observation_sizes
from resloco.parallel import init_ray, one_thread, ray_dead_errors
from resloco.residual.variants import check_variant

try:
    from rsl_rl.env import VecEnv
except ImportError:  # pragma: no cover
    VecEnv = object  # type: ignore


class EnvServer:
    """One worker's slice of the envs and the commands it answers: the body of a pipe worker process
    (:func:`_worker`) and of a Ray actor (:mod:`resloco.parallel`), so both backends run the same code."""

    def __init__(self, cfg: EnvConfig):
        one_thread()
        torch.manual_seed(cfg.seed)  # the action noise of async rollouts
        self.env = ResidualFootstepEnv(cfg)
        self._first_step = None
        self._cpu0 = None

    def _started(self) -> None:
        if self._first_step is None:
            self._first_step = time.perf_counter()
            self._cpu0 = resource.getrusage(resource.RUSAGE_SELF)

    def first_obs(self) -> np.ndarray:
        return self.env.obs.copy()

    def step(self, actions: np.ndarray):
        self._started()
        obs, rew, done, extras = self.env.step(torch.from_numpy(actions))
        return (obs["critic"].numpy(), rew.numpy(), done.numpy(), extras["time_outs"].numpy(),
                {k: float(v) for k, v in extras["log"].items()})

    def rollout(self, actor, critic, num_steps: int) -> dict:
        self._started()
        return collect(self.env, actor, critic, num_steps)

    def level(self, level: float) -> None:
        self.env.set_level(level)

    def timing(self) -> dict:
        alive = 0.0 if self._first_step is None else time.perf_counter() - self._first_step
        return {**self.env.timing_summary(), "wall_s": alive, **cpu_since(self._cpu0)}

    def close(self) -> None:
        if self.env.dataset is not None:
            self.env.dataset.flush()


def _worker(conn, cfg: EnvConfig) -> None:
    """A worker process: answers (command, argument) messages with :class:`EnvServer`'s methods. It ends
    quietly when the main process has gone (its pipe closed) or on Ctrl-C, which the main one reports."""
    try:
        _serve(conn, cfg)
    except (EOFError, BrokenPipeError, KeyboardInterrupt):
        pass


def _serve(conn, cfg: EnvConfig) -> None:
    server = EnvServer(cfg)
    conn.send(server.first_obs())
    while True:
        cmd, arg = conn.recv()
        if cmd == "step":
            conn.send(server.step(arg))
        elif cmd == "rollout":
            conn.send(server.rollout(*arg))
        elif cmd == "level":
            server.level(arg)
        elif cmd == "timing":
            conn.send(server.timing())
        elif cmd == "close":
            server.close()
            conn.close()
            return


def collect(env, actor, critic, num_steps: int) -> dict:
    """Run ``num_steps`` env steps with actions sampled from ``actor`` (rsl_rl model, stochastic output)
    and values from ``critic``; return the rollout as numpy arrays with a leading time axis: ``obs``
    (the observation each action was taken in), ``actions``, ``values`` (T, n, 1), ``log_prob`` (T, n),
    ``dist`` (the distribution's parameters, e.g. mean and std), ``rewards``, ``dones``, ``time_outs``,
    ``tracking`` (the env's tracking reward of each step),
    and ``last_obs`` (the observation after the last step, for the bootstrap). ``env.obs`` goes on from
    where it was. The policy's time goes into ``env.timing["policy_s"]``."""
    o = env.get_observations()
    n = o.batch_size[0]
    out = {"obs": np.empty((num_steps, *o["critic"].shape), np.float32),
           "rewards": np.empty((num_steps, n), np.float32), "dones": np.empty((num_steps, n), bool),
           "time_outs": np.empty((num_steps, n), bool), "tracking": np.zeros((num_steps, n), np.float32)}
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
            out["tracking"][t] = env.tracking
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


_PIPE_DEAD = (EOFError, BrokenPipeError, ConnectionResetError, OSError)


class ParallelEnv(VecEnv):
    """The envs split over ``workers`` :class:`EnvServer` s: local worker processes behind pipes, or Ray
    actors (``ray``: an address for :func:`resloco.parallel.init_ray`), which may sit on other nodes. A
    worker that dies (killed, or aborted by a MuJoCo error) is restarted with fresh episodes and counted
    in :attr:`restarts`; the request it was answering is asked again (a rollout) or ends its envs'
    episodes as time-outs (a step)."""

    def __init__(self, cfg: EnvConfig, workers: int = 2, device: str = "cpu", ray: str | None = None):
        if workers < 1 or workers > cfg.num_envs:
            raise ValueError(f"workers {workers} must be between 1 and num_envs={cfg.num_envs}")
        self.cfg = cfg
        self.num_envs = cfg.num_envs
        self.num_actions = check_variant(cfg.variant).actions.size
        self.num_policy_obs = observation_sizes(cfg.variant)[0]
        self.max_episode_length = cfg.episode_steps()
        self.device = device
        self.episode_length_buf = torch.zeros(self.num_envs, dtype=torch.long)
        self.counts = split_counts(cfg.num_envs, workers)
        self.bounds = np.cumsum([0] + self.counts)
        self.configs = worker_configs(cfg, workers)
        self.handles, self.procs = [None] * workers, [None] * workers
        self.restarts = 0
        """Workers that died and were started afresh."""
        self.level = cfg.level
        self._ray = ray
        self._dead: tuple = _PIPE_DEAD
        if ray is not None:
            init_ray(ray)
            self._dead = ray_dead_errors()
        else:
            self._ctx = mp.get_context("spawn")
        for k in range(workers):
            self._start(k)
        self.obs = np.concatenate([self._first_obs(k) for k in range(workers)], axis=0)

    # -------------------------------------------------------------- transport
    def _start(self, k: int, attempt: int = 0) -> None:
        """Start worker k; a restart gets a fresh seed (its episodes are not a replay) and the current level."""
        cfg = self.configs[k]
        if attempt:
            cfg = replace(cfg, seed=cfg.seed + 1_000_003 * attempt, level=self.level)
        if self._ray is not None:
            self.handles[k] = _remote_env_server().remote(cfg)
            return
        parent, child = self._ctx.Pipe()
        p = self._ctx.Process(target=_worker, args=(child, cfg), daemon=True)
        p.start()
        child.close()  # only the worker holds this end: its death ends the pipe (EOF here)
        self.handles[k], self.procs[k] = parent, p

    def _send(self, k: int, method: str, arg=None):
        """Ask worker k; returns what :meth:`_recv` waits on."""
        if self._ray is not None:
            h = getattr(self.handles[k], method)
            return h.remote(*arg) if method == "rollout" else (h.remote(arg) if arg is not None else h.remote())
        self.handles[k].send((method, arg))
        return None

    def _recv(self, k: int, token):
        if self._ray is not None:
            import ray

            return ray.get(token)
        return self.handles[k].recv()

    def _first_obs(self, k: int) -> np.ndarray:
        return self._recv(k, self._send(k, "first_obs") if self._ray is not None else None)

    def _restart(self, k: int) -> np.ndarray:
        """Replace dead worker k by a fresh one; returns its first observation."""
        import warnings

        self.restarts += 1
        code = None
        if self._ray is not None:
            import ray

            try:
                ray.kill(self.handles[k])
            except Exception:  # noqa: BLE001 - it is dead already
                pass
        else:
            try:
                self.procs[k].kill()
                self.procs[k].join(timeout=5)
                code = self.procs[k].exitcode
            except (OSError, ValueError, AttributeError):
                pass
        warnings.warn(f"training worker {k} died (exit code {code}); restarted it with fresh episodes "
                      f"({self.restarts} restart(s) so far)", RuntimeWarning, stacklevel=3)
        self._start(k, attempt=self.restarts)
        obs = self._first_obs(k)
        self.obs[self.bounds[k]:self.bounds[k + 1]] = obs
        return obs

    def _ask_all(self, method: str, args: list, on_dead=None) -> list:
        """``method`` on every worker at once (``args[k]`` for worker k), their answers in order. A worker
        that died is restarted; its answer is then ``on_dead(obs)`` of its fresh envs, or (None) it is
        asked again."""
        tokens, failed = [None] * len(self.handles), set()
        for k in range(len(self.handles)):
            try:
                tokens[k] = self._send(k, method, args[k])
            except self._dead:
                failed.add(k)
        out = []
        for k in range(len(self.handles)):
            if k not in failed:
                try:
                    out.append(self._recv(k, tokens[k]))
                    continue
                except self._dead:
                    pass
            for _ in range(3):
                obs = self._restart(k)
                if on_dead is not None:
                    out.append(on_dead(obs))
                    break
                try:
                    out.append(self._recv(k, self._send(k, method, args[k])))
                    break
                except self._dead:
                    continue
            else:
                raise RuntimeError(f"training worker {k} died three times in a row on {method!r}")
        return out

    # -------------------------------------------------------------- VecEnv API
    def get_observations(self) -> TensorDict:
        return obs_dict(self.obs.copy(), self.num_policy_obs)

    def step(self, actions: torch.Tensor):
        a = actions.detach().cpu().numpy()

        def fresh(obs):  # the dead worker's envs start afresh: their step ends the episodes as time-outs
            n = obs.shape[0]
            return obs, np.zeros(n, np.float32), np.ones(n, bool), np.ones(n, bool), {}

        parts = self._ask_all("step", [a[self.bounds[k]:self.bounds[k + 1]] for k in range(len(self.handles))],
                              on_dead=fresh)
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

    def rollout(self, actor, critic, num_steps: int) -> dict:
        """An async rollout (:func:`collect`) in every worker at once, joined along the env axis. A worker
        that dies is restarted and runs its share again from fresh episodes."""
        actor, critic = _policy_copy(actor), _policy_copy(critic)
        parts = self._ask_all("rollout", [(actor, critic, num_steps)] * len(self.handles))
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
        for k in range(len(self.handles)):
            try:
                token = self._send(k, "level", float(level))
                if self._ray is not None:
                    self._recv(k, token)
            except self._dead:
                self._restart(k)  # a restarted worker starts at the current level

    def timing_summary(self) -> list[dict]:
        """Per worker: its accumulated step times (``ResidualFootstepEnv.timing_summary``) and the wall
        time since its first step, so busy = step_s / wall_s."""
        return self._ask_all("timing", [None] * len(self.handles))

    def close(self) -> None:
        for k in range(len(self.handles)):
            try:
                token = self._send(k, "close")
                if self._ray is not None:
                    self._recv(k, token)
            except Exception:  # noqa: BLE001 - closing; a dead worker has nothing to flush
                pass
        if self._ray is not None:
            import ray

            for h in self.handles:
                try:
                    ray.kill(h)
                except Exception:  # noqa: BLE001
                    pass
            return
        for p in self.procs:
            p.join(timeout=5)


_REMOTE_SERVER = None


def _remote_env_server():
    """:class:`EnvServer` as a Ray actor class (one CPU each)."""
    global _REMOTE_SERVER
    if _REMOTE_SERVER is None:
        import ray

        _REMOTE_SERVER = ray.remote(num_cpus=1)(EnvServer)
    return _REMOTE_SERVER

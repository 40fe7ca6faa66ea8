"""`resloco bench`: speed figures, each beside a baseline measured in the same run.

- ``mpc_tick_ms``: median MPC tick per env (build + solve) with the chosen solver, from the closed loop
  of N worlds (the batched part of the build is shared by the N envs);
  ``mpc_tick_ms_osqp`` / ``mpc_tick_ms_proxsuite``: the same recorded QPs solved by the other solvers
  (build time added), with their max deviation from the chosen solver's solution.
- ``overhead_ratio``: wall time of the closed loop / bare ``mj_step`` of the same worlds from the same
  state, replaying the same torques, for the same simulated time. Both are timed while trotting at
  0.5 m/s, after 1 s of untimed start-up (settling on four feet, command ramp).
- ``realtime_factor_1`` / ``realtime_factor_100``: simulated seconds per wall second, summed over worlds.
- ``mpc_tick_ms_compiled`` / ``overhead_ratio_compiled``: the same closed loop with ``MPCConfig.compiled``
  (the per-world QPs assembled and solved in one compiled call), run after the numpy one.
- ``residual_dynamics``: the cost of res-dyn's analytic residual and resdyn-window's sliding-window
  regression per world and MPC tick, beside the MPC tick of the same closed loop (:func:`residual_cost`).
"""

from __future__ import annotations

import copy
import json
import os
import platform
import time
from dataclasses import replace

import mujoco
import numpy as np

from resloco.control import qp
from resloco.control.controller import Controller, ControllerConfig
from resloco.control.state import RobotState
from resloco.controllers import make_controller
from resloco.learn.config import EnvConfig
from resloco.learn.env import ResidualFootstepEnv
from resloco.learn.train import PPOConfig, TrainConfig, train
from resloco.learn.workers import worker_configs
from resloco.parallel import Backend
from resloco.sim.batch import BatchSim
from resloco.sim.world import WorldConfig


class _Recorder:
    """Wraps qp.solve to keep a sample of the QPs the MPC solved."""

    def __init__(self, keep_every: int = 7, limit: int = 300):
        self.problems: list = []
        self.keep_every, self.limit, self.count = keep_every, limit, 0
        self._orig = qp.solve

    def __enter__(self):
        def rec(name, *args):
            self.count += 1
            if self.count % self.keep_every == 0 and len(self.problems) < self.limit:
                self.problems.append(tuple(np.array(a, copy=True) if a is not None else None for a in args[:7]))
            return self._orig(name, *args)

        qp.solve = rec
        return self

    def __exit__(self, *exc):
        qp.solve = self._orig


def _closed_loop(num_worlds: int, seconds: float, cmd=(0.5, 0.0, 0.0), warmup: float = 1.0,
                 cfg: ControllerConfig = ControllerConfig(), name: str | None = None, time_rd: bool = False):
    """Trot for ``warmup`` s untimed (settling, command ramp), then time ``seconds`` of trotting.
    Returns the wall time, the torques applied while timed, the controller, and copies of the worlds'
    data at the start of the timed part (for the bare replay). ``name``: a controller of
    :mod:`resloco.controllers` instead of the bare nominal controller; ``time_rd``: its residual dynamics
    wrapped in a timer (:class:`_TimedResidual`) for the timed part."""
    sim = BatchSim([WorldConfig() for _ in range(num_worlds)])
    sim.reset()
    ctl = Controller(num_worlds, cfg) if name is None else make_controller(name, num_worlds, cfg)
    ctl.reset(RobotState.from_mujoco(sim.qpos, sim.qvel, sim.leg_bias))
    c = np.tile(cmd, (num_worlds, 1))
    for k in range(int(warmup / sim.dt)):
        sim.step(ctl.step(RobotState.from_mujoco(sim.qpos, sim.qvel, sim.leg_bias), c * min(1.0, k / 500)))
    snapshot = [copy.copy(w.data) for w in sim.worlds]
    ctl.mpc.stats = type(ctl.mpc.stats)()
    if time_rd:
        ctl.rd = _TimedResidual(ctl.rd)
    n = int(seconds / sim.dt)
    taus = np.zeros((n, num_worlds, 12))
    t0 = time.perf_counter()
    for k in range(n):
        tau = ctl.step(RobotState.from_mujoco(sim.qpos, sim.qvel, sim.leg_bias), c)
        sim.step(tau)
        taus[k] = tau
    wall = time.perf_counter() - t0
    return wall, taus, ctl, [(w.model, d) for w, d in zip(sim.worlds, snapshot)]


def _bare(worlds, taus: np.ndarray) -> float:
    """Bare mj_step of the same worlds from the same state, replaying the same torques."""
    t0 = time.perf_counter()
    for tau in taus:
        for i, (m, d) in enumerate(worlds):
            d.ctrl[:] = tau[i]
            mujoco.mj_step(m, d)
    return time.perf_counter() - t0


def _solver_comparison(problems, build_ms: float) -> dict:
    out = {}
    ref = [qp.solve("daqp", *p)[0] for p in problems]
    for name in qp.SOLVERS:
        times, dev = [], []
        for p, x_ref in zip(problems, ref):
            t0 = time.perf_counter()
            x, ok, _ = qp.solve(name, *p)
            times.append(time.perf_counter() - t0)
            dev.append(np.abs(x - x_ref).max() if ok else np.inf)
        out[name] = {"solve_ms": float(np.median(times) * 1e3), "tick_ms": float(np.median(times) * 1e3 + build_ms),
                     "max_dev_N": float(np.max(dev)), "median_dev_N": float(np.median(dev))}
    return out


class _TimedResidual:
    """Wraps a controller's residual dynamics, summing the time spent in ``observe`` and ``value``."""

    def __init__(self, rd):
        self.rd, self.seconds, self.values = rd, 0.0, 0

    def __getattr__(self, name):
        return getattr(self.rd, name)

    def observe(self, *args, **kwargs):
        t0 = time.perf_counter()
        self.rd.observe(*args, **kwargs)
        self.seconds += time.perf_counter() - t0

    def value(self):
        t0 = time.perf_counter()
        out = self.rd.value()
        self.seconds += time.perf_counter() - t0
        self.values += 1
        return out


def residual_cost(num_worlds: int = 100, seconds: float = 0.5) -> dict:
    """Time per world and MPC tick (its 10 observations at 1 kHz and the value at the MPC tick) of the
    residual dynamics of res-dyn (the filtered analytic residual) and resdyn-window (the sliding-window
    regression), each in its own closed loop of ``num_worlds`` trotting worlds, beside the MPC tick of
    the same run."""
    out = {}
    for name in ("res-dyn", "resdyn-window"):
        _, _, ctl, _ = _closed_loop(num_worlds, seconds, name=name, time_rd=True)
        st, timed = ctl.mpc.stats, ctl.rd
        ms = 1e3 * timed.seconds / max(1, timed.values) / num_worlds
        out[name] = {"rd_ms_per_world_tick": float(ms),
                     "mpc_tick_ms": float(np.median(np.asarray(st.build_s) + np.asarray(st.solve_s)) * 1e3)}
    out["window_over_analytic"] = out["resdyn-window"]["rd_ms_per_world_tick"] / out["res-dyn"]["rd_ms_per_world_tick"]
    return out


def bench_control(num_worlds: int = 100, seconds: float = 1.0) -> dict:
    c0 = ControllerConfig()
    reference = replace(c0, mpc=replace(c0.mpc, compiled=False))  # the numpy MPC, solver by solver
    wall1, taus1, ctl1, _ = _closed_loop(1, max(seconds, 2.0), cfg=reference)
    st = ctl1.mpc.stats
    tick = np.asarray(st.build_s) + np.asarray(st.solve_s)
    with _Recorder(keep_every=max(1, num_worlds // 3)) as rec:
        wallN, tausN, ctlN, snapshot = _closed_loop(num_worlds, seconds, cfg=reference)
    bareN = _bare(snapshot, tausN)
    stN = ctlN.mpc.stats
    tickN = np.asarray(stN.build_s) + np.asarray(stN.solve_s)
    solvers = _solver_comparison(rec.problems, float(np.median(stN.build_s) * 1e3))

    compiled = replace(c0, mpc=replace(c0.mpc, compiled=True))
    _closed_loop(2, 0.05, cfg=compiled)  # compile the kernel outside the timing
    wallC, tausC, ctlC, snapC = _closed_loop(num_worlds, seconds, cfg=compiled)
    bareC = _bare(snapC, tausC)
    stC = ctlC.mpc.stats
    return {
        "machine": f"{platform.processor() or platform.machine()}, {__import__('os').cpu_count()} cores",
        "solver": ControllerConfig().mpc.solver,
        "mpc_tick_ms": float(np.median(tickN) * 1e3),
        "mpc_tick_ms_single_world": float(np.median(tick) * 1e3),
        "mpc_tick_ms_compiled": float(np.median(np.asarray(stC.build_s) + np.asarray(stC.solve_s)) * 1e3),
        "overhead_ratio_compiled": float(wallC / bareC),
        "mpc_tick_ms_osqp": solvers["osqp"]["tick_ms"],
        "mpc_tick_ms_proxsuite": solvers["proxsuite"]["tick_ms"],
        "solvers_on_recorded_qps": solvers,
        "qps_compared": len(rec.problems),
        "overhead_ratio": float(wallN / bareN),
        "closed_loop_s": float(wallN),
        "bare_mujoco_s": float(bareN),
        "realtime_factor_1": float(taus1.shape[0] * 1e-3 / wall1),
        f"realtime_factor_{num_worlds}": float(num_worlds * seconds / wallN),
        "bare_realtime_factor_" + str(num_worlds): float(num_worlds * seconds / bareN),
        "num_worlds": num_worlds,
        "simulated_seconds": seconds,
        "residual_dynamics": residual_cost(num_worlds, min(seconds, 0.5)),
    }


def bench_train(num_envs: int = 100, workers: int = 2, iterations: int = 3, steps_per_env: int = 200,
                rollouts: tuple[str, ...] = ("async", "sync"), numpy_leg_loop: bool = True, repeats: int = 3,
                compiled_mpc: bool = True) -> dict:
    """End-to-end PPO throughput (collection + update) on the Table I mixed terrain, beside the bare
    MuJoCo rate of the same worlds (no controller, no learning) measured in the same run.

    The measurements are interleaved, ``repeats`` rounds of: bare physics of the same worlds in
    ``workers`` concurrent processes, a short training run on the fast path (compiled leg loop, and
    the compiled MPC unless ``compiled_mpc`` is False), and, with ``numpy_leg_loop``, the same run with
    the batched numpy leg loop and numpy MPC; each ratio is taken within its round, and the median
    over the rounds is reported with its spread (a host's speed drifts from minute to minute). The
    other ``rollouts`` modes run once, after the rounds.

    Iterations as in training (200 steps per env, actor and critic updated); a run's figure is the
    median over the iterations after the first, whose 2 s all start from a reset: every robot settling
    on four feet at once, with QPs twice the size of a trot's."""
    c0 = ControllerConfig()
    fast_ctl = replace(c0, mpc=replace(c0.mpc, compiled=compiled_mpc))
    env_cfg = EnvConfig(num_envs=num_envs, seed=123, controller=fast_ctl)
    slow_cfg = replace(env_cfg, controller=replace(c0, mpc=replace(c0.mpc, compiled=False)), fused_leg_loop=False)
    # bare physics of the same worlds in one process: the per-core rate
    env = ResidualFootstepEnv(env_cfg)
    worlds = [(w.model, w.data) for w in env.sim.worlds]
    n_phys = 200
    bare = num_envs * n_phys / _bare_steps(worlds, n_phys)
    kinds = [w.cfg.terrain.kind for w in env.sim.worlds]
    del env, worlds
    rounds = []
    for _ in range(max(1, repeats)):
        r = {"bare_concurrent": _bare_concurrent(env_cfg, workers, n_phys),
             "fast": _train_run(env_cfg, workers, iterations, steps_per_env, rollouts[0])}
        if numpy_leg_loop:
            r["numpy"] = _train_run(slow_cfg, workers, iterations, steps_per_env, rollouts[0])
        r["end_to_end_over_bare_concurrent"] = r["fast"]["policy_steps_per_s"] / (r["bare_concurrent"] / 10.0)
        if numpy_leg_loop:
            r["fast_over_numpy"] = r["fast"]["policy_steps_per_s"] / r["numpy"]["policy_steps_per_s"]
        rounds.append(r)

    def stat(key, sub=None):
        v = [(r[key][sub] if sub else r[key]) for r in rounds]
        return {"median": float(np.median(v)), "min": float(np.min(v)), "max": float(np.max(v)),
                "values": [float(x) for x in v]}

    main = rounds[int(np.argsort([r["fast"]["policy_steps_per_s"] for r in rounds])[len(rounds) // 2])]["fast"]
    out = {
        "rollout": rollouts[0],
        "compiled_mpc": compiled_mpc,
        "repeats": len(rounds),
        "policy_steps_per_s": stat("fast", "policy_steps_per_s")["median"],
        "policy_steps_per_s_rounds": stat("fast", "policy_steps_per_s"),
        "end_to_end_over_bare_concurrent": stat("end_to_end_over_bare_concurrent")["median"],
        "end_to_end_over_bare_concurrent_rounds": stat("end_to_end_over_bare_concurrent"),
        "physics_steps_per_s": float(bare),
        "physics_steps_per_s_all_workers_concurrent": stat("bare_concurrent")["median"],
        "bare_policy_step_equivalent_per_s_concurrent": stat("bare_concurrent")["median"] / 10.0,
        "parallel_scaling_of_bare_physics": stat("bare_concurrent")["median"] / (bare * workers),
        "bare_steps_in_a_row_per_world": BARE_RUN,
        "num_envs": num_envs, "workers": workers, "steps_per_env": steps_per_env, "iterations": iterations,
        "terrain_mix": {k: kinds.count(k) for k in set(kinds)},
        "where_the_time_goes": main["where_the_time_goes"],
        "cpu_use_cores": main["cpu_use_cores"],
    }
    if numpy_leg_loop:
        out["numpy_policy_steps_per_s"] = stat("numpy", "policy_steps_per_s")["median"]
        out["fast_over_numpy"] = stat("fast_over_numpy")["median"]
        out["fast_over_numpy_rounds"] = stat("fast_over_numpy")
    for r in rollouts[1:]:
        run = _train_run(env_cfg, workers, iterations, steps_per_env, r)
        out[f"{r}_rollout"] = run
        out[f"{rollouts[0]}_over_{r}"] = out["policy_steps_per_s"] / run["policy_steps_per_s"]
    return out


BARE_RUN = 10
"""The bare bench steps each world this many times in a row before the next one, as training does since
the compiled leg loop (one MPC period of 10 steps per world). Stepping the worlds in turn, one step each,
costs more: each step then finds its world's data evicted by the others."""


def _bare_steps(worlds, n_phys: int, run: int = BARE_RUN) -> float:
    """Wall time of n_phys bare mj_steps of every world, ``run`` steps of one world at a time."""
    t0 = time.perf_counter()
    for _ in range(n_phys // run):
        for m, d in worlds:
            for _ in range(run):
                mujoco.mj_step(m, d)
    return time.perf_counter() - t0


def _bare_worker(cfg, n_phys: int, barrier, queue) -> None:
    env = ResidualFootstepEnv(cfg)
    worlds = [(w.model, w.data) for w in env.sim.worlds]
    barrier.wait()
    queue.put((len(worlds) * n_phys, _bare_steps(worlds, n_phys)))


def _bare_concurrent(env_cfg, workers: int, n_phys: int) -> float:
    """Bare ``mj_step`` rate of the same worlds split over ``workers`` processes that step at the same time
    (the training's layout): what the machine's cores give together right now. On a shared host this can
    be far below ``workers`` times the one-process rate, and it moves from minute to minute."""
    import multiprocessing as mp

    ctx = mp.get_context("spawn")
    barrier, queue = ctx.Barrier(workers), ctx.Queue()
    procs = [ctx.Process(target=_bare_worker, args=(c, n_phys, barrier, queue), daemon=True)
             for c in worker_configs(env_cfg, workers)]
    for p in procs:
        p.start()
    res = [queue.get() for _ in procs]
    for p in procs:
        p.join()
    return float(sum(n for n, _ in res) / max(t for _, t in res))


def _train_run(env_cfg, workers: int, iterations: int, steps_per_env: int, rollout: str) -> dict:
    """A short training run with ``rollout``; its throughput and where its time went."""
    import csv
    import tempfile

    cfg = TrainConfig(env=env_cfg, ppo=PPOConfig(num_steps_per_env=steps_per_env, critic_warmup=0),
                      iterations=iterations, workers=workers, rollout=rollout, save_every=10**9)
    with tempfile.TemporaryDirectory() as tmp:
        t0 = time.perf_counter()
        train(cfg, tmp, progress=False)
        wall = time.perf_counter() - t0
        with open(os.path.join(tmp, "curve.csv")) as f:
            rows = list(csv.DictReader(f))
        with open(os.path.join(tmp, "timing.json")) as f:
            timing = json.load(f)
    per_it = [float(r["steps_per_s"]) for r in rows]
    steady = per_it[1:] if len(per_it) > 1 else per_it
    return {"policy_steps_per_s": float(np.median(steady)), "policy_steps_per_s_first_iteration": per_it[0],
            "iterations": len(per_it), "wall_s_including_start_up": float(wall),
            "where_the_time_goes": time_breakdown(timing), "cpu_use_cores": cpu_use(timing)}


def time_breakdown(timing: dict) -> dict:
    """Shares of the workers' wall time (summed over workers, from their first step to the end) spent in
    each part of an env step, and the idle rest (waiting for the policy, the PPO update and the slower
    worker); and the share of the main process's wall time spent in the PPO update."""
    ws = timing["workers"]
    wall = sum(w["wall_s"] for w in ws)
    tot = lambda k: sum(w.get(k, 0.0) for w in ws)  # noqa: E731  (policy_s: async runs only)
    parts = {
        "physics (mj_step)": tot("physics_s"),
        "MPC: QP solver (daqp)": tot("qp_solver_s"),
        "MPC: condensing and QP build": tot("mpc_s") - tot("qp_solver_s"),
        "1 kHz control chain (state, gait, footholds, swing, stance, residual)": tot("controller_s") - tot("mpc_s"),
        "policy and critic forward in the workers (async rollout)": tot("policy_s"),
        "resets (episode draws, world rebuilds, settling set-up)": tot("reset_s"),
        "rest of the env step (observation, reward, fall test, dataset)":
            tot("step_s") - tot("physics_s") - tot("controller_s") - tot("reset_s"),
    }
    out = {k: float(v / wall) for k, v in parts.items()} if wall > 0 else {}
    if wall > 0:
        busy = tot("step_s") + tot("policy_s")
        out["idle (waiting for the policy, the update or the other worker)"] = float(1.0 - busy / wall)
    main = timing.get("main", {})
    if main.get("wall_s"):
        out["main process: PPO update share of its wall time"] = float(main["update_s"] / main["wall_s"])
    return out


def cpu_use(timing: dict) -> dict:
    """CPU seconds per wall second (cores kept busy) of the worker processes together and of the main
    process, user and system apart; empty when the run had no worker processes."""
    ws, main = timing["workers"], timing.get("main", {})
    if not ws or "cpu_user_s" not in ws[0]:
        return {}
    span = max(w["wall_s"] for w in ws)
    out = {"workers_user": sum(w["cpu_user_s"] for w in ws) / span,
           "workers_system": sum(w["cpu_sys_s"] for w in ws) / span}
    if "cpu_user_s" in main and main.get("wall_s"):
        out["main_user"] = main["cpu_user_s"] / main["wall_s"]
        out["main_system"] = main["cpu_sys_s"] / main["wall_s"]
    return {k: float(v) for k, v in out.items()}


def bench_eval(episodes: int = 16, duration: float = 3.0, batch: int = 2) -> dict:
    """Evaluation episodes per second on the local process pool (1 and 2 processes) and on a local Ray
    instance (1 and 2 tasks in flight): the same seeded episodes (``resloco eval``'s batches) each time,
    interleaved in one run, each backend warmed up first (processes spawned, Ray started, one batch
    run) so that the figure is the steady rate. The per-episode results must be equal across the four."""
    from resloco.experiments.evaluate import eval_set, run_variants

    eps = eval_set(1000, episodes, duration)
    warm = eval_set(999, 2 * batch, 0.5)
    out, ref = {}, None
    for name, jobs, ray, in_flight in (("local_1", 1, None, None), ("ray_1", 1, "local", 1),
                                       ("local_2", 2, None, None), ("ray_2", 1, "local", 2)):
        backend = Backend(jobs=jobs, ray=ray, ray_in_flight=in_flight)
        run_variants(("vanilla-mpc",), warm, batch=batch, backend=backend)
        t0 = time.perf_counter()
        res = run_variants(("vanilla-mpc",), eps, batch=batch, backend=backend)["vanilla-mpc"]
        wall = time.perf_counter() - t0
        digest = [(s["success"], s["rms_vel_error"]) for s in res]
        ref = digest if ref is None else ref
        out[name] = {"episodes_per_s": episodes / wall, "wall_s": wall, "same_results_as_local_1": digest == ref}
    base = out["local_1"]["episodes_per_s"]
    for name in out:
        out[name]["over_local_1"] = out[name]["episodes_per_s"] / base
    return {"episodes": episodes, "episode_s": duration, "batch": batch, "backends": out,
            "note": "both keep their worker processes between calls; each is warmed up first"}

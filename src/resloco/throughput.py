"""`resloco bench train` and `resloco bench eval`: training and evaluation throughput, each beside a
baseline measured in the same run (the bare physics rate of the same worlds; one local process)."""

from __future__ import annotations

import json
import os
import time
from dataclasses import replace

import numpy as np

from resloco.benchmarks import _bare
from resloco.control.controller import ControllerConfig
from resloco.learn.config import EnvConfig
from resloco.learn.env import ResidualFootstepEnv
from resloco.learn.train import PPOConfig, TrainConfig, train
from resloco.learn.workers import worker_configs
from resloco.parallel import Backend


def bench_train(num_envs: int = 100, workers: int = 2, iterations: int = 3, steps_per_env: int = 200,
                rollouts: tuple[str, ...] = ("async", "sync"), numpy_leg_loop: bool = True, repeats: int = 3,
                compiled_mpc: bool = True, variant: str = "res-all", ldp_mpc: bool = True) -> dict:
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
    on four feet at once, with QPs twice the size of a trot's. ``variant``: the learned controller trained
    (:data:`resloco.residual.variants.VARIANTS`). ``ldp_mpc``: each round also times the fast path with the
    MPC's QPs handed to daqp in their least-distance form (``MPCConfig.ldp``), reported as ``ldp_*``."""
    c0 = ControllerConfig()
    fast_ctl = replace(c0, mpc=replace(c0.mpc, compiled=compiled_mpc))
    env_cfg = EnvConfig(num_envs=num_envs, seed=123, controller=fast_ctl, variant=variant)
    ldp_cfg = replace(env_cfg, controller=replace(fast_ctl, mpc=replace(fast_ctl.mpc, ldp=True)))
    ldp_mpc = ldp_mpc and compiled_mpc and not fast_ctl.mpc.ldp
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
        if ldp_mpc:
            r["ldp"] = _train_run(ldp_cfg, workers, iterations, steps_per_env, rollouts[0])
            r["ldp_over_fast"] = r["ldp"]["policy_steps_per_s"] / r["fast"]["policy_steps_per_s"]
            r["ldp_end_to_end_over_bare_concurrent"] = r["ldp"]["policy_steps_per_s"] / (r["bare_concurrent"] / 10.0)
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
        "variant": variant,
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
    if ldp_mpc:
        out["ldp_policy_steps_per_s"] = stat("ldp", "policy_steps_per_s")["median"]
        out["ldp_over_fast"] = stat("ldp_over_fast")
        out["ldp_end_to_end_over_bare_concurrent"] = stat("ldp_end_to_end_over_bare_concurrent")
        if numpy_leg_loop:
            out["ldp_over_numpy"] = stat("ldp", "policy_steps_per_s")["median"] / out["numpy_policy_steps_per_s"]
        ldp_main = rounds[int(np.argsort([r["ldp"]["policy_steps_per_s"] for r in rounds])[len(rounds) // 2])]["ldp"]
        out["ldp_where_the_time_goes"] = ldp_main["where_the_time_goes"]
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
    """Wall time of n_phys bare mj_steps of every world, ``run`` steps of one world at a time, each
    world's control held (:func:`resloco.benchmarks._bare`)."""
    held = np.array([d.ctrl for _, d in worlds])
    return _bare(worlds, np.broadcast_to(held, (n_phys // run * run, *held.shape)), run=run)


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

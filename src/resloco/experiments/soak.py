"""``resloco soak``: randomised Table I episodes over every controller, estimator and terrain kind, to
find crashes, NaNs and QP failures rather than to score the controllers.

Episode i draws its Table I factors from ``sample_batch(seed, n)`` with all four terrain kinds (stairs
included), takes controller ``CONTROLLERS[i % 5]`` and alternates ground truth and the KF. Batches of
``batch`` episodes of one (controller, estimator) run as one task (``--jobs`` / ``--ray``). Recorded per
episode: whether the batch raised (the exception's type and message), non-finite torques replaced
before the simulator (``nonfinite_torque_ticks``), a non-finite final state, and the MPC's QP failures
(counted per batch, where the last good forces are kept).
"""

from __future__ import annotations

import os
import time
from dataclasses import replace

from resloco.controllers import CONTROLLERS
from resloco.experiments.episode import EpisodeConfig, run_episodes
from resloco.experiments.evaluate import EVAL_CMD_RAMP
from resloco.files import write_json
from resloco.parallel import Backend
from resloco.sim.randomize import RandomizationRanges, sample_batch
from resloco.sim.terrain import TERRAIN_KINDS
from resloco.sim.world import WorldConfig

SOAK_SEED = 5000


def soak_set(n: int, seed: int = SOAK_SEED, duration: float = 3.0) -> list[tuple[str, str, object]]:
    """(controller, estimator, EpisodeConfig) of each soak episode."""

    kinds = tuple(TERRAIN_KINDS)
    ranges = replace(RandomizationRanges(), terrain_kinds=kinds, terrain_probs=(1.0,) * len(kinds))
    out = []
    for i, p in enumerate(sample_batch(seed, n, ranges)):
        world = WorldConfig(terrain=p.terrain, friction=float(p.friction), payload_mass=float(p.payload_mass),
                            com_offset=tuple(float(v) for v in p.com_offset))
        ep = EpisodeConfig(world=world, cmd=tuple(float(v) for v in p.cmd), duration=duration,
                           init_rpy=tuple(float(v) for v in p.init_rpy), init_dz=float(p.init_dz),
                           cmd_ramp=EVAL_CMD_RAMP, seed=i)
        out.append((CONTROLLERS[i % len(CONTROLLERS)], ("ground-truth", "kf")[(i // len(CONTROLLERS)) % 2], ep))
    return out


def _soak_batch(task) -> list[dict]:
    """One (controller, estimator) batch; an exception is recorded, not raised."""
    (ctl, est), idx, eps = task

    t0 = time.perf_counter()
    try:
        rs = run_episodes(eps, controller=ctl, estimator=est, record=False)
    except Exception as e:  # noqa: BLE001 - the soak's job is to record what breaks
        return [{"index": i, "controller": ctl, "estimator": est, "crash": f"{type(e).__name__}: {e}"[:300]}
                for i in idx]
    out = []
    for k, (i, r) in enumerate(zip(idx, rs)):
        s = r["summary"]
        out.append({"index": i, "controller": ctl, "estimator": est, "crash": None, "success": s["success"],
                    "nonfinite_torque_ticks": s["nonfinite_torque_ticks"],
                    "mpc_failures_batch": s["mpc_failures"] if k == 0 else 0,
                    "wall_s": time.perf_counter() - t0 if k == 0 else 0.0})
    return out


def _summary(rows: list[dict], episodes: int, seed: int, duration: float, wall: float) -> dict:
    rows = sorted(rows, key=lambda r: r["index"])
    per = {}
    for r in rows:
        c = per.setdefault(r["controller"], {"episodes": 0, "crashes": 0, "nonfinite_torque_episodes": 0,
                                             "qp_failures": 0, "success": 0})
        c["episodes"] += 1
        if r["crash"]:
            c["crashes"] += 1
            continue
        c["nonfinite_torque_episodes"] += int(r["nonfinite_torque_ticks"] > 0)
        c["qp_failures"] += r["mpc_failures_batch"]
        c["success"] += int(r["success"])
    return {"episodes": episodes, "episodes_done": len(rows), "complete": len(rows) == episodes, "seed": seed,
            "duration_s": duration, "wall_s": wall,
            "crashes": sum(c["crashes"] for c in per.values()),
            "nonfinite_torque_episodes": sum(c["nonfinite_torque_episodes"] for c in per.values()),
            "qp_failures": sum(c["qp_failures"] for c in per.values()),
            "per_controller": per, "crash_examples": [r for r in rows if r["crash"]][:20]}


def soak(out: str = "runs/soak", episodes: int = 1000, seed: int = SOAK_SEED, duration: float = 3.0,
         batch: int = 25, jobs: int = 2, ray: str | None = None, verbose: bool = True, chunk: int = 40) -> dict:
    """Runs the soak set and writes ``out/soak.json``: after every ``chunk`` tasks (batches), so that a long
    soak stopped early leaves its summary so far (``episodes_done``, ``complete``)."""
    items = soak_set(episodes, seed, duration)
    groups: dict = {}
    for i, (ctl, est, ep) in enumerate(items):
        groups.setdefault((ctl, est), []).append((i, ep))
    per_group = [[(key, [i for i, _ in members[j:j + batch]], [e for _, e in members[j:j + batch]])
                  for j in range(0, len(members), batch)] for key, members in groups.items()]
    # round-robin over the (controller, estimator) groups, so every chunk covers all of them
    tasks = [t for k in range(max(map(len, per_group))) for g in per_group if k < len(g) for t in [g[k]]]
    t0 = time.perf_counter()
    rows: list[dict] = []
    backend = Backend(jobs=jobs, ray=ray)
    for k in range(0, len(tasks), chunk):  # the summary is rewritten after every chunk of tasks
        rows += [r for part in backend.map(_soak_batch, tasks[k:k + chunk]) for r in part]
        summary = _summary(rows, episodes, seed, duration, time.perf_counter() - t0)
        os.makedirs(out, exist_ok=True)
        write_json(os.path.join(out, "soak.json"), summary)
        if verbose and k + chunk < len(tasks):
            print(f"{summary['episodes_done']} of {episodes} episodes: {summary['crashes']} crashes so far", flush=True)
    if verbose:
        print(f"{episodes} episodes of {duration:g} s: {summary['crashes']} crashes, "
              f"{summary['nonfinite_torque_episodes']} with non-finite torques, {summary['qp_failures']} QP "
              f"failures (handled: last forces kept); per controller in {out}/soak.json")
    return summary


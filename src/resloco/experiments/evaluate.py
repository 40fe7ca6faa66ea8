"""`resloco eval`: a fixed, held-out evaluation set drawn from Table I (seed 1000 by default, training
uses seeds 0…), 10 s episodes over flat, rough and stepped terrain, for each named controller.

An episode whose robot leaves its terrain before 10 s ends there (terrains are 16 m across); it counts
as a success if it had not fallen.
"""

from __future__ import annotations

import os

import numpy as np

from resloco.closed_loop import check_estimator
from resloco.controllers import check_controller, check_rd
from resloco.experiments.episode import EpisodeConfig, run_episodes
from resloco.files import write_json, write_report
from resloco.parallel import Backend, one_thread
from resloco.planning.gait import GaitConfig
from resloco.sim.randomize import (
    DISTURBANCES,
    PAYLOAD_SEED_OFFSET,
    PUSH_SEED_OFFSET,
    Disturbances,
    RandomizationRanges,
    draw_payload_pos,
    draw_pushes,
    episode_rng,
    first_push_time,
    sample_batch,
)
from resloco.sim.world import WorldConfig

EVAL_CMD_RAMP = 1.0
"""Seconds over which each episode's command ramps in: the training env's ``EnvConfig.cmd_ramp``."""


def eval_set(seed: int = 1000, n: int = 200, duration: float = 10.0,
             ranges: RandomizationRanges = RandomizationRanges(), cmd_ramp: float = EVAL_CMD_RAMP,
             disturbances: str = "none") -> list[EpisodeConfig]:
    if not cmd_ramp >= 0:
        raise ValueError(f"cmd_ramp {cmd_ramp} must be >= 0 (seconds)")
    if disturbances not in DISTURBANCES:
        raise ValueError(f"disturbances {disturbances!r} is not known; allowed: {', '.join(DISTURBANCES)}")
    d = Disturbances()  # disturbances == "train": the training env's own draws (generators, offsets, ranges)
    t_push = first_push_time(GaitConfig().settle_time, cmd_ramp)
    eps = []
    for i, p in enumerate(sample_batch(seed, n, ranges)):
        pushes, payload_pos = (), (0.0, 0.0, 0.05)
        if disturbances == "train":
            pushes = draw_pushes(episode_rng(seed + PUSH_SEED_OFFSET, i), t_push, duration, d.max_pushes,
                                 d.push_force, d.push_duration)
            payload_pos = draw_payload_pos(episode_rng(seed + PAYLOAD_SEED_OFFSET, i), *d.payload_pos_range)
        world = WorldConfig(terrain=p.terrain, friction=float(p.friction), payload_mass=float(p.payload_mass),
                            payload_pos=payload_pos, com_offset=tuple(float(v) for v in p.com_offset),
                            pushes=pushes)
        eps.append(EpisodeConfig(world=world, cmd=tuple(float(v) for v in p.cmd), duration=duration,
                                 init_rpy=tuple(float(v) for v in p.init_rpy), init_dz=float(p.init_dz),
                                 cmd_ramp=cmd_ramp))
    return eps


def parse_variant(spec: str) -> tuple[str, str, str]:
    """"controller[:rd[:estimator]]" -> (controller, rd, estimator), e.g. "res-all:learned:kf"."""

    parts = spec.split(":")
    if len(parts) > 3:
        raise ValueError(f"controller variant {spec!r} is malformed; expected controller[:rd[:estimator]]")
    name, rd, est = (parts + ["analytic", "ground-truth"][len(parts) - 1:])[:3]
    check_controller(name)
    check_rd(rd)
    check_estimator(est)
    return name, rd, est


SPEED_BANDS = ((0.0, 0.7), (0.7, 1.2), (1.2, float("inf")))
"""|v_x| command bands (m/s) of the per-speed success table: the trot's reach ends near 1.2-1.4 m/s."""


def _run_batch(task) -> list[dict]:
    """One (variant, slice of the set) job; a module-level function so a process pool can run it."""
    (name, rd, est), eps, policy, rd_checkpoint, progress = task
    one_thread()
    rs = run_episodes(eps, controller=name, record=True, progress=progress, policy=policy, rd=rd, estimator=est,
                      rd_checkpoint=rd_checkpoint)
    return [r["summary"] for r in rs]


def sign_test_p(a: int, b: int) -> float:
    """Two-sided exact sign test: the probability of a split at least as uneven as (a, b) when each of
    the a + b discordant episodes is a fair coin."""
    from math import comb

    n, k = a + b, min(a, b)
    if n == 0:
        return 1.0
    return min(1.0, 2.0 * sum(comb(n, i) for i in range(k + 1)) / 2.0**n)


def paired_comparisons(result: dict) -> dict:
    """Each variant after the first against the first, on the same episodes: how many only it survived,
    how many only the first survived, and the sign test's p on those discordant episodes."""
    names = list(result)
    if len(names) < 2:
        return {}
    return paired_against(result, names[0])


def paired_against(result: dict, base_name: str) -> dict:
    """:func:`paired_comparisons` against the variant ``base_name`` instead of the first; also, over the
    episodes both survived (``both_success``), each one's mean RMS velocity error (``rms_this_both``,
    ``rms_first_both``, None where there is none) and in how many of them this variant's is the lower
    (``lower_this_both``)."""
    out = {}
    for name in (n for n in result if n != base_name):
        out[name] = {}
        for key, suffix in (("success", ""), ("success_strict", "_strict")):
            base = [s[key] for s in result[base_name]["episodes"]]
            ok = [s[key] for s in result[name]["episodes"]]
            a = sum(x and not y for x, y in zip(ok, base))
            b = sum(y and not x for x, y in zip(ok, base))
            out[name].update({f"only_this{suffix}": a, f"only_first{suffix}": b,
                              f"p_sign_test{suffix}": sign_test_p(a, b)})
        pairs = zip(result[name]["episodes"], result[base_name]["episodes"])
        both = [(x.get("rms_vel_error"), y.get("rms_vel_error")) for x, y in pairs if x["success"] and y["success"]]
        both = [(u, v) for u, v in both if u is not None and v is not None]
        out[name].update({"both_success": len(both),
                          "rms_this_both": float(np.mean([u for u, _ in both])) if both else None,
                          "rms_first_both": float(np.mean([v for _, v in both])) if both else None,
                          "lower_this_both": sum(u < v for u, v in both)})
    return out


FAST = SPEED_BANDS[-1][0]
"""|v_x| from which a command counts as fast in the by-direction table (m/s)."""


def variant_stats(summaries: list[dict], vx: np.ndarray, terrain: list[str] | None = None,
                  vx_signed: np.ndarray | None = None) -> dict:
    """One variant's figures from its episode summaries; vx (n,) the commanded |v_x| of each episode,
    ``terrain`` its terrain kind (adds ``success_by_terrain``), ``vx_signed`` the commanded v_x with its
    sign (adds ``success_fast_by_direction``: forward and backward commands of at least ``FAST``)."""
    ev = [s["rms_vel_error"] for s in summaries if s["rms_vel_error"] is not None]
    ev_ok = [s["rms_vel_error"] for s in summaries if s["success"] and s["rms_vel_error"] is not None]
    ok = np.array([s["success"] for s in summaries])
    bands = {f"{lo:g}-{hi:g}": (vx >= lo) & (vx < hi) for lo, hi in SPEED_BANDS}
    return {"success_rate": float(ok.mean()),
            "success_rate_strict": float(np.mean([s["success_strict"] for s in summaries])),
            "rms_vel_error_mean": float(np.mean(ev)) if ev else None,
            "rms_vel_error_median": float(np.median(ev)) if ev else None,
            "rms_vel_error_success_mean": float(np.mean(ev_ok)) if ev_ok else None,
            "success_by_abs_vx": {k: (float(ok[m].mean()) if m.any() else None) for k, m in bands.items()},
            **({} if terrain is None else {"success_by_terrain": {
                k: float(ok[np.asarray(terrain) == k].mean()) for k in sorted(set(terrain))}}),
            **({} if vx_signed is None else {"success_fast_by_direction": {
                k: (float(ok[m].mean()) if m.any() else None)
                for k, m in (("forward", vx_signed >= FAST), ("backward", vx_signed <= -FAST))}}),
            "episodes": summaries}


def eval_markdown(result: dict, paired: dict, vx: np.ndarray, head: str, terrain: list[str] | None = None,
                  vx_signed: np.ndarray | None = None) -> str:
    """The eval.md tables: success (strict beside the fall rule), RMS velocity error (all episodes up to
    the fall, and the successful ones only, as in the paper's cells), per speed band, fast commands by
    direction (with ``vx_signed``), per terrain kind
    (with ``terrain``, the episodes' kinds), paired tests."""
    f = lambda v: "-" if v is None else f"{v:.3f}"  # noqa: E731
    pct = lambda v: "-" if v is None else f"{100 * v:.0f} %"  # noqa: E731
    names = list(result)
    lines = [head, "", "Success: no trunk, hip or thigh contact, no tilt over 1 rad, no collapse; strict: no "
             "shin contact either. RMS velocity error over each episode up to its fall, and over the "
             "successful episodes only (the paper's cells).", "",
             "| controller | success (strict) | success | mean rms_vel_error, successful | mean rms_vel_error "
             "| median rms_vel_error |", "| --- | --- | --- | --- | --- | --- |"]
    for name, r in result.items():
        strict = r.get("success_rate_strict")
        lines.append(f"| {name} | {'-' if strict is None else f'{100 * strict:.1f} %'} | "
                     f"{100 * r['success_rate']:.1f} % | {f(r.get('rms_vel_error_success_mean'))} | "
                     f"{f(r['rms_vel_error_mean'])} | {f(r['rms_vel_error_median'])} |")
    counts = [int(((vx >= lo) & (vx < hi)).sum()) for lo, hi in SPEED_BANDS]
    heads = [f"\\|v_x\\| {lo:g}-{hi:g} m/s ({c})".replace("-inf", "+") for (lo, hi), c in zip(SPEED_BANDS, counts)]
    lines += ["", "Success by commanded |v_x| (episodes in each band in brackets):", "",
              "| controller | " + " | ".join(heads) + " |", "| --- |" + " --- |" * len(heads)]
    for name, r in result.items():
        lines.append(f"| {name} | " + " | ".join(pct(v) for v in r["success_by_abs_vx"].values()) + " |")
    if vx_signed is not None:
        fw, bw = int((vx_signed >= FAST).sum()), int((vx_signed <= -FAST).sum())
        lines += ["", f"Fast commands (|v_x| of {FAST:g} m/s or more) by direction (episodes in brackets):", "",
                  f"| controller | forward ({fw}) | backward ({bw}) |", "| --- | --- | --- |"]
        for name, r in result.items():
            d = r["success_fast_by_direction"]
            lines.append(f"| {name} | {pct(d['forward'])} | {pct(d['backward'])} |")
    if terrain is not None:
        kinds = sorted(set(terrain))
        lines += ["", "Success by terrain (episodes of each kind in brackets; heightfield episodes end, as "
                  "successes, when the robot leaves the terrain, flat ones run their full length):", "",
                  "| controller | " + " | ".join(f"{k} ({list(terrain).count(k)})" for k in kinds) + " |",
                  "| --- |" + " --- |" * len(kinds)]
        for name, r in result.items():
            lines.append(f"| {name} | " + " | ".join(pct(r["success_by_terrain"][k]) for k in kinds) + " |")
    if paired:
        lines += ["", "Paired on the same episodes, each variant against the first (episodes only it survived, "
                  "only the first survived; two-sided exact sign test on those):", "",
                  f"| variant | only it | only {names[0]} | p |", "| --- | --- | --- | --- |"]
        for name, c in paired.items():
            lines.append(f"| {name} | {c['only_this']} | {c['only_first']} | {c['p_sign_test']:.3f} |")
    if "res-all" in result and names[0] != "res-all" and len(names) > 2:
        lines += ["", "Paired on the same episodes, res-all against each variant (episodes only res-all survived, "
                  "only the other survived, sign test; the strict rule beside):", "",
                  "| against | only res-all | only it | p | strict: only res-all | only it | p |",
                  "| --- | --- | --- | --- | --- | --- | --- |"]
        for name, c in paired_against(result, "res-all").items():
            lines.append(f"| {name} | {c['only_first']} | {c['only_this']} | {c['p_sign_test']:.3f} | "
                         f"{c['only_first_strict']} | {c['only_this_strict']} | {c['p_sign_test_strict']:.3f} |")
    return "\n".join(lines) + "\n"


def run_variants(controllers, eps: list[EpisodeConfig], policy: str | None = None, rd_checkpoint: str | None = None,
                 jobs: int = 1, batch: int = 50, progress: bool = False, ray: str | None = None,
                 backend: Backend | None = None, policies: dict[str, str] | None = None) -> dict[str, list[dict]]:
    """The episode summaries of every variant "controller[:rd[:estimator]]" on the episodes ``eps``, cut
    into batches of ``batch``; ``jobs`` > 1 runs the (variant, batch) pieces in that many processes, ``ray``
    as Ray tasks (:class:`resloco.parallel.Backend`). The pieces are the same either way, so the results
    do not depend on ``jobs`` or ``ray``. ``backend`` replaces the one ``jobs`` and ``ray`` make.
    ``policies`` maps a controller name to its own policy checkpoint (the others take ``policy``)."""
    backend = Backend(jobs=jobs, ray=ray) if backend is None else backend
    ray = backend.ray
    controllers = list(controllers)
    variants = [parse_variant(c) for c in controllers]
    n = len(eps)
    policies = policies or {}
    tasks = [(v, eps[i:i + batch], policies.get(v[0], policy), rd_checkpoint,
              progress and backend.jobs == 1 and ray is None)
             for v in variants for i in range(0, n, batch)]
    parts = backend.map(_run_batch, tasks)
    per_variant = len(range(0, n, batch))
    return {spec: [s for part in parts[k * per_variant:(k + 1) * per_variant] for s in part]
            for k, spec in enumerate(controllers)}


def evaluate(controllers=("vanilla-mpc", "res-dyn", "res-const", "res-all"), out: str = "runs/eval", seed: int = 1000,
             n: int = 200, batch: int = 50, policy: str | None = None, rd_checkpoint: str | None = None,
             jobs: int = 1, duration: float = 10.0, cmd_ramp: float = EVAL_CMD_RAMP,
             disturbances: str = "none", verbose: bool = True, ray: str | None = None) -> dict:
    """Each entry of ``controllers`` is a variant "controller[:rd[:estimator]]". The set is cut into
    batches of ``batch`` episodes; ``jobs`` > 1 runs the (variant, batch) pieces in that many processes.
    The pieces are the same either way, so the results do not depend on ``jobs``."""
    if jobs < 1:
        raise ValueError(f"jobs {jobs} must be >= 1")
    os.makedirs(out, exist_ok=True)
    eps = eval_set(seed, n, duration, cmd_ramp=cmd_ramp, disturbances=disturbances)
    runs = run_variants(controllers, eps, policy=policy, rd_checkpoint=rd_checkpoint, jobs=jobs, batch=batch,
                        progress=jobs == 1 and verbose, ray=ray)
    vx_signed = np.array([e.cmd[0] for e in eps])
    vx = np.abs(vx_signed)
    terrain = [e.world.terrain.kind for e in eps]
    result = {spec: variant_stats(runs[spec], vx, terrain, vx_signed) for spec in controllers}
    paired = paired_comparisons(result)
    write_json(os.path.join(out, "eval.json"), {**result, "_paired": paired} if paired else result)
    head = (f"Held-out set: {n} episodes (seed {seed}) of {duration:g} s drawn from Table I, "
            f"commands ramped in over {cmd_ramp:g} s"
            + (", with the training env's pushes and payload positions." if disturbances == "train" else "."))
    write_report(os.path.join(out, "eval.md"), eval_markdown(result, paired, vx, head, terrain, vx_signed), verbose)
    return result

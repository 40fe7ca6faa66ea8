"""`resloco eval`: a fixed, held-out evaluation set drawn from Table I (seed 1000 by default, training
uses seeds 0…), 10 s episodes over flat, rough and stepped terrain, for each named controller.

An episode whose robot leaves its terrain before 10 s ends there (terrains are 16 m across); it counts
as a success if it had not fallen.
"""

from __future__ import annotations

import os

import numpy as np

from resloco.experiments.episode import EpisodeConfig, run_episodes
from resloco.experiments.report import write_json
from resloco.sim.randomize import RandomizationRanges, sample_batch
from resloco.sim.world import WorldConfig


def eval_set(seed: int = 1000, n: int = 200, duration: float = 10.0,
             ranges: RandomizationRanges = RandomizationRanges()) -> list[EpisodeConfig]:
    eps = []
    for p in sample_batch(seed, n, ranges):
        world = WorldConfig(terrain=p.terrain, friction=float(p.friction), payload_mass=float(p.payload_mass),
                            payload_pos=(0.0, 0.0, 0.05), com_offset=tuple(float(v) for v in p.com_offset))
        eps.append(EpisodeConfig(world=world, cmd=tuple(float(v) for v in p.cmd), duration=duration,
                                 init_rpy=tuple(float(v) for v in p.init_rpy), init_dz=float(p.init_dz)))
    return eps


def parse_variant(spec: str) -> tuple[str, str, str]:
    """"controller[:rd[:estimator]]" -> (controller, rd, estimator), e.g. "res-all:learned:kf"."""
    from resloco.controllers import check_controller, check_rd
    from resloco.experiments.episode import check_estimator

    parts = spec.split(":")
    if len(parts) > 3:
        raise ValueError(f"controller variant {spec!r} is malformed; expected controller[:rd[:estimator]]")
    name, rd, est = (parts + ["analytic", "ground-truth"][len(parts) - 1:])[:3]
    check_controller(name)
    check_rd(rd)
    check_estimator(est)
    return name, rd, est


def evaluate(controllers=("vanilla-mpc", "res-dyn", "res-all"), out: str = "runs/eval", seed: int = 1000,
             n: int = 200, batch: int = 50, policy: str | None = None, rd_checkpoint: str | None = None) -> dict:
    """Each entry of ``controllers`` is a variant "controller[:rd[:estimator]]"."""
    variants = [parse_variant(c) for c in controllers]
    os.makedirs(out, exist_ok=True)
    eps = eval_set(seed, n)
    result = {}
    for spec, (name, rd, est) in zip(controllers, variants):
        summaries = []
        for i in range(0, n, batch):
            rs = run_episodes(eps[i:i + batch], controller=name, record=True, progress=True, policy=policy,
                              rd=rd, estimator=est, rd_checkpoint=rd_checkpoint)
            summaries += [r["summary"] for r in rs]
        ev = [s["rms_vel_error"] for s in summaries if s["rms_vel_error"] is not None]
        result[spec] = {"success_rate": float(np.mean([s["success"] for s in summaries])),
                        "rms_vel_error_mean": float(np.mean(ev)) if ev else None,
                        "rms_vel_error_median": float(np.median(ev)) if ev else None,
                        "episodes": summaries}
    write_json(os.path.join(out, "eval.json"), result)
    lines = [f"Held-out set: {n} episodes (seed {seed}) of 10 s drawn from Table I.", "",
             "| controller | success rate | mean rms_vel_error | median rms_vel_error |", "| --- | --- | --- | --- |"]
    for name, r in result.items():
        f = lambda v: "-" if v is None else f"{v:.3f}"  # noqa: E731
        lines.append(f"| {name} | {100 * r['success_rate']:.1f} % | {f(r['rms_vel_error_mean'])} | "
                     f"{f(r['rms_vel_error_median'])} |")
    md = "\n".join(lines) + "\n"
    with open(os.path.join(out, "eval.md"), "w") as fh:
        fh.write(md)
    print(md)
    return result

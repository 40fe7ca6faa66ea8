"""`resloco experiment factors`: which Table I factor makes the held-out evaluation hard.

The held-out episodes of `resloco eval` (same seed) are first made *clean*: no initial tilt or drop,
the command halved (Table I's ranges at half width), no payload, no CoM offset, friction 0.8, flat
ground. Each row then puts back one factor as drawn, and the last row puts back all of them, which is
exactly the `eval` set. Success rate and mean rms_vel_error per controller.
"""

from __future__ import annotations

import dataclasses as dc
import os

import numpy as np

from resloco.experiments.episode import EpisodeConfig, run_episodes
from resloco.experiments.evaluate import eval_set
from resloco.files import write_json
from resloco.sim.terrain import TerrainConfig

FACTORS = {
    "init": "initial tilt and drop",
    "cmd": "full command range",
    "payload": "payload mass and CoM offset",
    "friction": "friction",
    "terrain": "rough and stepped terrain",
}
ROWS = ((), ("init",), ("cmd",), ("payload",), ("friction",), ("terrain",), tuple(FACTORS))


def with_factors(e: EpisodeConfig, keep: tuple[str, ...]) -> EpisodeConfig:
    """The episode with the factors not in ``keep`` replaced by their clean values."""
    bad = [k for k in keep if k not in FACTORS]
    if bad:
        raise ValueError(f"factor {bad[0]!r} is not known; allowed: {', '.join(FACTORS)}")
    w = e.world
    if "init" not in keep:
        e = dc.replace(e, init_rpy=(0.0, 0.0, 0.0), init_dz=0.0)
    if "cmd" not in keep:
        e = dc.replace(e, cmd=tuple(0.5 * float(c) for c in e.cmd))
    if "payload" not in keep:
        w = dc.replace(w, payload_mass=0.0, com_offset=(0.0, 0.0, 0.0))
    if "friction" not in keep:
        w = dc.replace(w, friction=0.8)
    if "terrain" not in keep:
        w = dc.replace(w, terrain=TerrainConfig())
    return dc.replace(e, world=w)


def factors_experiment(out: str = "runs/factors", controllers=("vanilla-mpc", "res-dyn"), n: int = 50,
                       seed: int = 1000, policy: str | None = None) -> dict:
    os.makedirs(out, exist_ok=True)
    base = eval_set(seed, n)
    result: dict = {}
    for keep in ROWS:
        label = "clean" if not keep else ("all (the eval set)" if keep == tuple(FACTORS) else FACTORS[keep[0]])
        row = {}
        for name in controllers:
            rs = run_episodes([with_factors(e, keep) for e in base], controller=name, record=True, policy=policy)
            s = [r["summary"] for r in rs]
            ev = [x["rms_vel_error"] for x in s if x["rms_vel_error"] is not None]
            row[name] = {"success_rate": float(np.mean([x["success"] for x in s])),
                         "rms_vel_error_mean": float(np.mean(ev)) if ev else None}
        result[label] = row
    write_json(os.path.join(out, "factors.json"), result)
    head = "| factors put back | " + " | ".join(controllers) + " |"
    lines = [f"{n} held-out episodes (seed {seed}); cells: success rate (mean rms_vel_error).", "", head,
             "| --- |" + " --- |" * len(controllers)]
    for label, row in result.items():
        cells = [f"{100 * r['success_rate']:.0f} % ({_fmt(r['rms_vel_error_mean'])})" for r in row.values()]
        lines.append(f"| {label} | " + " | ".join(cells) + " |")
    md = "\n".join(lines) + "\n"
    with open(os.path.join(out, "factors.md"), "w") as fh:
        fh.write(md)
    print(md)
    return result


def _fmt(v: float | None) -> str:
    return "-" if v is None else f"{v:.3f}"

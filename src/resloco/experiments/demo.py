"""`resloco demo`: the paper's robustness scenario (Table II, Fig. 3-4) with vanilla-mpc, res-dyn and res-all
(the shipped π_RF): a 6 kg payload on the head, then four pushes. Prints the Table II-style comparison
beside the paper's, writes fig3.png / fig4.png and a side-by-side video.

``resloco demo --course``: the nominal controller walking at 0.5 m/s over flat, rough (h_env 5 cm) and
stepped (5 cm blocks) ground, simulated as one batch, with plots per terrain and a video."""

from __future__ import annotations

import os
from dataclasses import replace

import numpy as np

from resloco.controllers import DEFAULT_POLICY
from resloco.experiments.episode import EpisodeConfig, run_episodes
from resloco.experiments.report import write_run
from resloco.experiments.robustness import RobustnessScenario, robustness_experiment
from resloco.experiments.video import render_side_by_side
from resloco.sim.terrain import TerrainConfig
from resloco.sim.world import WorldConfig

COURSES = (("flat", 0.0), ("rough", 0.05), ("stepped", 0.05))


def demo(out: str = "runs/demo", video: bool = True, policy: str | None = None, quick: bool = False) -> dict:
    """The three controllers on the robustness scenario (``quick``: only up to the first push)."""
    names = ("vanilla-mpc", "res-dyn", "res-all")
    if not os.path.exists(policy or DEFAULT_POLICY):
        print(f"no π_RF checkpoint at {policy or DEFAULT_POLICY}: res-all is left out (train one with `resloco train`)")
        names = names[:2]
    sc = RobustnessScenario()
    if quick:
        sc = replace(sc, duration=sc.t_pushes[0] + 0.5)
    print(f"simulating {', '.join(names)} on the robustness scenario ({sc.duration:g} s each) ...")
    rows = robustness_experiment(out, controllers=names, scenario=sc, policy=policy)
    for name, r in rows.items():
        s = r["summary"]
        print(f"{name:<12} " + ("survived" if s["success"] else f"fell at {s['fall_time']:.2f} s"))
    if video:
        runs = {}
        for name in names:
            tr = np.load(os.path.join(out, f"trace_{name}.npz"))
            runs[name] = (tr["qpos"], tr["t"])
        path = render_side_by_side(sc.world(), runs, os.path.join(out, "side_by_side.mp4"), t_end=sc.duration,
                                   still_at=sc.t_pushes[0] + 0.1)
        print(f"video (left to right: {', '.join(names)}): {path}, a still at the first push: {out}/still.png")
    print(f"table {out}/table2.md, figures {out}/fig3.png {out}/fig4.png")
    return rows


def course(out: str = "runs/demo_course", duration: float = 6.0, video: bool = True, seed: int = 0) -> list[dict]:
    eps = [EpisodeConfig(world=WorldConfig(terrain=TerrainConfig(kind=k, height=h, seed=seed)),
                         cmd=(0.5, 0.0, 0.0), duration=duration, seed=seed) for k, h in COURSES]
    print(f"simulating vanilla-mpc on {', '.join(k for k, _ in COURSES)} for {duration:.0f} s each ...")
    results = run_episodes(eps, progress=True)
    rows = []
    for (kind, h), ep, res in zip(COURSES, eps, results):
        write_run(res, ep, os.path.join(out, kind), video=video and kind == "rough")
        s = res["summary"]
        rows.append((kind, h, s["success"], s["rms_vel_error"], s["rms_roll"], s.get("distance")))
    print(f"\n{'terrain':<9}{'h_env':>6}  {'success':<8}{'rms_vel_err':>12}{'rms_roll':>10}{'distance':>10}")
    for kind, h, ok, ev, er, dist in rows:
        f = lambda v: f"{v:.3f}" if v is not None else "-"  # noqa: E731
        print(f"{kind:<9}{h:>6.2f}  {str(ok):<8}{f(ev):>12}{f(er):>10}{f(dist):>10}")
    print(f"\nplots in {out}/<terrain>/, video {out}/rough/video.mp4" if video else f"\nplots in {out}/<terrain>/")
    return results

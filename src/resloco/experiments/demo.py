"""`resloco demo`: the nominal controller (vanilla-mpc) walking at 0.5 m/s over flat, rough (h_env 5 cm)
and stepped (5 cm blocks) ground, simulated as one batch. Prints a summary table; writes plots per
terrain and a video of the rough-terrain run."""

from __future__ import annotations

import os

from resloco.experiments.episode import EpisodeConfig, run_episodes
from resloco.experiments.report import write_run
from resloco.sim.terrain import TerrainConfig
from resloco.sim.world import WorldConfig

COURSES = (("flat", 0.0), ("rough", 0.05), ("stepped", 0.05))


def demo(out: str = "runs/demo", duration: float = 6.0, video: bool = True, seed: int = 0) -> list[dict]:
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

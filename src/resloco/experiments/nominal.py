"""`resloco experiment nominal`: the acceptance figures of the nominal stack (vanilla-mpc), fixed seeds.

Writes ``nominal.json`` and ``nominal.md`` (tables used in the README):
command sweep on flat ground, rough (h_env 5 cm) and stepped (5 cm) terrain over 20 seeds, the KF
estimator, and a 6 kg payload 0.25 m ahead of the CoM.
"""

from __future__ import annotations

import os

import numpy as np

from resloco.experiments.episode import EpisodeConfig, run_episodes
from resloco.experiments.report import write_json
from resloco.sim.terrain import TerrainConfig
from resloco.sim.world import WorldConfig

FAST_TROT = (0.2, 0.2)
"""Stance / swing times (s) of the faster trot used beside the paper's 0.3 / 0.3 for 1.5 m/s: at 1.5 m/s a
0.3 s stance sweeps each foot ~0.5 m under the hip, past the Go1 knee's −0.89 rad limit at lift-off."""
FAST_COMMANDS = ((1.5, 0, 0), (1.0, 0, 0))
COMMANDS = ((0.5, 0, 0), (0, 0, 0), (1.0, 0, 0), (1.5, 0, 0), (-0.5, 0, 0), (-1.0, 0, 0), (0, 0.5, 0),
            (0, -0.5, 0), (0, 0, 1.0), (0, 0, -1.0), (0.5, 0, 0.5))


def _terrain_batch(kind: str, height: float, seeds: int, duration: float):
    eps = [EpisodeConfig(world=WorldConfig(terrain=TerrainConfig(kind=kind, height=height, seed=s)),
                         duration=duration, seed=s) for s in range(seeds)]
    return [r["summary"] for r in run_episodes(eps, progress=True)]


def nominal_experiment(out: str = "runs/nominal", duration: float = 10.0, seeds: int = 20) -> dict:
    os.makedirs(out, exist_ok=True)
    report: dict = {}
    eps = [EpisodeConfig(cmd=c, duration=duration) for c in COMMANDS]
    report["commands"] = [dict(cmd=list(c), **r["summary"]) for c, r in zip(COMMANDS, run_episodes(eps, progress=True))]
    from dataclasses import replace

    from resloco.control.controller import ControllerConfig

    c0 = ControllerConfig()
    fast = replace(c0, gait=replace(c0.gait, t_stance=FAST_TROT[0], t_swing=FAST_TROT[1]))
    eps = [EpisodeConfig(cmd=c, duration=duration) for c in FAST_COMMANDS]
    report["fast_trot"] = [dict(cmd=list(c), **r["summary"])
                           for c, r in zip(FAST_COMMANDS, run_episodes(eps, ctrl_cfg=fast, progress=True))]
    for kind in ("rough", "stepped"):
        rs = _terrain_batch(kind, 0.05, seeds, duration)
        report[kind] = {"success_rate": float(np.mean([r["success"] for r in rs])),
                        "success_rate_strict": float(np.mean([r["success_strict"] for r in rs])), "runs": rs}
    kf = run_episodes([EpisodeConfig(duration=duration)], estimator="kf")[0]["summary"]
    report["kf"] = kf
    pay = WorldConfig(payload_mass=6.0, payload_pos=(0.25, 0.0, 0.05), payload_at=2.0)
    report["payload"] = run_episodes([EpisodeConfig(world=pay, cmd=(0, 0, 0), duration=duration)])[0]["summary"]
    write_json(os.path.join(out, "nominal.json"), report)
    md = _markdown(report, seeds)
    with open(os.path.join(out, "nominal.md"), "w") as f:
        f.write(md)
    print(md)
    return report


def _f(v, nd=3):
    return "-" if v is None else f"{v:.{nd}f}"


def _markdown(r: dict, seeds: int) -> str:
    lines = ["| command v_x, v_y, ω_z | success | rms_vel_error | rms_vel_error, cycle-averaged | "
             "mean error (v_x, v_y, ω_z) | rms_roll |",
             "| --- | --- | --- | --- | --- | --- |"]
    for c in r["commands"]:
        me = ", ".join(_f(v, 2) for v in c.get("mean_vel_error") or [])
        lines.append(f"| {', '.join(f'{v:g}' for v in c['cmd'])} | {c['success']} | {_f(c['rms_vel_error'])} | "
                     f"{_f(c.get('rms_vel_error_cycle'))} | {me} | {_f(c['rms_roll'])} |")
    for c in r.get("fast_trot", []):
        me = ", ".join(_f(v, 2) for v in c.get("mean_vel_error") or [])
        lines.append(f"| {', '.join(f'{v:g}' for v in c['cmd'])} (trot {FAST_TROT[0]:g} / {FAST_TROT[1]:g} s) | "
                     f"{c['success']} | {_f(c['rms_vel_error'])} | {_f(c.get('rms_vel_error_cycle'))} | {me} | "
                     f"{_f(c['rms_roll'])} |")
    lines += ["", "| scenario | result |", "| --- | --- |"]
    for kind in ("rough", "stepped"):
        ev = [x["rms_vel_error"] for x in r[kind]["runs"] if x["rms_vel_error"] is not None]
        lines.append(f"| {kind} 5 cm, {seeds} seeds x 10 s at 0.5 m/s | success {100 * r[kind]['success_rate']:.0f} % "
                     f"(strict, no shin contact either: {100 * r[kind]['success_rate_strict']:.0f} %), "
                     f"median rms_vel_error {_f(float(np.median(ev)) if ev else None)} |")
    k = r["kf"]
    lines.append(f"| KF estimator, flat, 0.5 m/s | success {k['success']}, rms_vel_error {_f(k['rms_vel_error'])}, "
                 f"estimate velocity error {_f(k['est_vel_error'])} m/s |")
    p = r["payload"]
    lines.append(f"| 6 kg payload 0.25 m ahead, attached at 2 s, in place | success {p['success']}, fall at "
                 f"{_f(p['fall_time'], 2)} s, rms_pitch {_f(p.get('rms_pitch'))} |")
    return "\n".join(lines) + "\n"

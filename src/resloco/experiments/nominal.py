"""`resloco experiment nominal`: the acceptance figures of the nominal stack (vanilla-mpc), fixed seeds.

Writes ``nominal.json`` and ``nominal.md`` (tables used in the README):
- a command sweep on flat ground: forward, backward, sideways, turning, and the combined corners of
  the ±1.0 m/s, ±0.5 m/s, ±1 rad/s box, Table III's (1.0, 0, 1.0) among them;
- Table III's command on rough ground (h_env 0.1 m) over ``seeds`` seeds, vanilla-mpc and res-dyn;
- rough (h_env 5 cm) and stepped (5 cm) terrain at 0.5 m/s over ``seeds`` seeds;
- friction: 2·``seeds`` episodes with μ ~ U[0.4, 1.0] and commands drawn from the box above;
- the KF estimator at 0.5 m/s;
- the 6 kg head payload of the robustness scenario (no pushes), trotting in place, vanilla-mpc and
  res-dyn: drift is the mean planar speed from 0.5 s after the payload lands to the end.
"""

from __future__ import annotations

import os

import numpy as np

from resloco.control.controller import ControllerConfig
from resloco.experiments.episode import EpisodeConfig, run_episodes
from resloco.experiments.robustness import RobustnessScenario, planar_drift
from resloco.files import write_json
from resloco.sim.terrain import TerrainConfig
from resloco.sim.world import WorldConfig

FAST_TROT = (0.2, 0.2)
"""Stance / swing times (s) of the faster trot used beside the paper's 0.3 / 0.3 for 1.5 m/s: at 1.5 m/s a
0.3 s stance sweeps each foot ~0.5 m under the hip, past the Go1 knee's −0.89 rad limit at lift-off."""
FAST_COMMANDS = ((1.5, 0, 0), (1.0, 0, 0))
COMMANDS = ((0.5, 0, 0), (0, 0, 0), (1.0, 0, 0), (1.5, 0, 0), (-0.5, 0, 0), (-1.0, 0, 0), (0, 0.5, 0),
            (0, -0.5, 0), (0, 0, 1.0), (0, 0, -1.0), (0.5, 0, 0.5), (1.0, 0, 1.0), (1.0, 0, -1.0),
            (-1.0, 0, 1.0), (-1.0, 0, -1.0))
COMBINED = tuple((vx, vy, wz) for vx in (1.0, -1.0) for vy in (0.5, -0.5) for wz in (1.0, -1.0))
"""The corners of the command box ±1.0 m/s, ±0.5 m/s, ±1 rad/s."""
TABLE3_CMD = (1.0, 0.0, 1.0)
"""Table III's command: v_x = 1.0 m/s while turning at 1.0 rad/s."""
FRICTION_RANGE = (0.4, 1.0)
"""Table I's friction range."""


def _terrain_batch(kind: str, height: float, seeds: int, duration: float, cmd=(0.5, 0.0, 0.0),
                   controller: str = "vanilla-mpc"):
    eps = [EpisodeConfig(world=WorldConfig(terrain=TerrainConfig(kind=kind, height=height, seed=s)),
                         cmd=cmd, duration=duration, seed=s) for s in range(seeds)]
    rs = [r["summary"] for r in run_episodes(eps, controller=controller, progress=True)]
    return {"success_rate": float(np.mean([r["success"] for r in rs])),
            "success_rate_strict": float(np.mean([r["success_strict"] for r in rs])), "runs": rs}


def friction_episodes(n: int, duration: float, seed: int = 0) -> list[EpisodeConfig]:
    """n flat episodes, μ ~ U(FRICTION_RANGE) and the command uniform in the ±1, ±0.5, ±1 box."""
    rng = np.random.default_rng(seed)
    eps = []
    for i in range(n):
        mu = float(rng.uniform(*FRICTION_RANGE))
        cmd = tuple(float(c) for c in rng.uniform(-1.0, 1.0, 3) * np.array([1.0, 0.5, 1.0]))
        eps.append(EpisodeConfig(world=WorldConfig(friction=mu), cmd=cmd, duration=duration, seed=i))
    return eps


def _sweep(cmds, duration, ctrl_cfg=None):
    kw = {} if ctrl_cfg is None else {"ctrl_cfg": ctrl_cfg}
    eps = [EpisodeConfig(cmd=c, duration=duration) for c in cmds]
    return [dict(cmd=list(c), **r["summary"]) for c, r in zip(cmds, run_episodes(eps, progress=True, **kw))]


def nominal_experiment(out: str = "runs/nominal", duration: float = 10.0, seeds: int = 20) -> dict:
    from dataclasses import replace

    os.makedirs(out, exist_ok=True)
    report: dict = {"commands": _sweep(COMMANDS, duration), "combined": _sweep(COMBINED, duration)}
    c0 = ControllerConfig()
    fast = replace(c0, gait=replace(c0.gait, t_stance=FAST_TROT[0], t_swing=FAST_TROT[1]))
    report["fast_trot"] = _sweep(FAST_COMMANDS, duration, fast)
    report["table3_rough"] = {ctl: _terrain_batch("rough", 0.1, seeds, duration, TABLE3_CMD, ctl)
                              for ctl in ("vanilla-mpc", "res-dyn")}
    for kind in ("rough", "stepped"):
        report[kind] = _terrain_batch(kind, 0.05, seeds, duration)
    fr = [r["summary"] for r in run_episodes(friction_episodes(2 * seeds, duration), progress=True)]
    report["friction"] = {"success_rate": float(np.mean([r["success"] for r in fr])),
                          "success_rate_strict": float(np.mean([r["success_strict"] for r in fr])),
                          "episodes": len(fr), "runs": fr}
    kf = run_episodes([EpisodeConfig(duration=duration)], estimator="kf")[0]["summary"]
    report["kf"] = kf
    sc = RobustnessScenario()
    pay = replace(sc.world(), pushes=())
    report["payload"] = {}
    for ctl in ("vanilla-mpc", "res-dyn"):
        r = run_episodes([EpisodeConfig(world=pay, cmd=(0, 0, 0), duration=duration)], controller=ctl)[0]
        s = r["summary"]
        s["drift"] = None if s["fall_time"] is not None else planar_drift(r["trace"], sc.t_payload + 0.5)
        report["payload"][ctl] = s
    write_json(os.path.join(out, "nominal.json"), report)
    report["duration"] = duration
    md = _markdown(report, seeds)
    with open(os.path.join(out, "nominal.md"), "w") as f:
        f.write(md)
    print(md)
    return report


def _f(v, nd=3):
    return "-" if v is None else f"{v:.{nd}f}"


def _row(c: dict, note: str = "") -> str:
    me = ", ".join(_f(v, 3) for v in c.get("mean_vel_error") or [])
    return (f"| {', '.join(f'{v:g}' for v in c['cmd'])}{note} | {c['success']} | {_f(c['rms_vel_error'])} | "
            f"{_f(c.get('rms_vel_error_cycle'))} | {me} | {_f(c['rms_roll'])} |")


def _markdown(r: dict, seeds: int) -> str:
    d = f"{r.get('duration', 10.0):g} s"
    lines = ["| command v_x, v_y, ω_z | success | rms_vel_error | rms_vel_error, cycle-averaged | "
             "mean error (v_x, v_y, ω_z) | rms_roll |",
             "| --- | --- | --- | --- | --- | --- |"]
    lines += [_row(c) for c in r["commands"]]
    lines += [_row(c, " (corner)") for c in r.get("combined", [])]
    lines += [_row(c, f" (trot {FAST_TROT[0]:g} / {FAST_TROT[1]:g} s)") for c in r.get("fast_trot", [])]
    lines += ["", "| scenario | result |", "| --- | --- |"]
    for ctl, t3 in r.get("table3_rough", {}).items():
        falls = [x["fall_time"] for x in t3["runs"] if x["fall_time"] is not None]
        lines.append(f"| {ctl}, Table III command (1.0, 0, 1.0) on rough h_env 0.1 m, {seeds} seeds x {d} | "
                     f"success {100 * t3['success_rate']:.0f} % (strict {100 * t3['success_rate_strict']:.0f} %), "
                     f"median fall time {_f(float(np.median(falls)) if falls else None, 1)} s |")
    for kind in ("rough", "stepped"):
        ev = [x["rms_vel_error"] for x in r[kind]["runs"] if x["rms_vel_error"] is not None]
        lines.append(f"| {kind} 5 cm, {seeds} seeds x {d} at 0.5 m/s | success {100 * r[kind]['success_rate']:.0f} % "
                     f"(strict, no shin contact either: {100 * r[kind]['success_rate_strict']:.0f} %), "
                     f"median rms_vel_error {_f(float(np.median(ev)) if ev else None)} |")
    if "friction" in r:
        f = r["friction"]
        lines.append(f"| friction μ ~ U[{FRICTION_RANGE[0]:g}, {FRICTION_RANGE[1]:g}], commands in ±1 m/s, "
                     f"±0.5 m/s, ±1 rad/s, {f['episodes']} episodes x {d} | success "
                     f"{100 * f['success_rate']:.1f} % (strict {100 * f['success_rate_strict']:.1f} %) |")
    k = r["kf"]
    lines.append(f"| KF estimator, flat, 0.5 m/s | success {k['success']}, rms_vel_error {_f(k['rms_vel_error'])}, "
                 f"estimate velocity error {_f(k['est_vel_error'])} m/s |")
    for ctl, p in r["payload"].items():
        lines.append(f"| {ctl}, 6 kg payload on the head (0.25 m ahead), attached at 3 s, in place | success "
                     f"{p['success']}, fall at {_f(p['fall_time'], 2)} s, drift {_f(p.get('drift'))} m/s, "
                     f"rms_pitch {_f(p.get('rms_pitch'))} |")
    return "\n".join(lines) + "\n"

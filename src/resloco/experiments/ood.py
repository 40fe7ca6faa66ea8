"""``resloco experiment ood``: the paper's out-of-distribution test (Fig. 6, "Consistent Performance via
MPC"). The paper attaches "a 3 kg payload ... to both front and rear legs on the right side", a load no
training episode had (Table I's payload sits on the trunk), and compares velocity tracking with and
without it. The sentence does not say whether 3 kg is the total or each leg's, so the masses here sweep
both readings: 0, 1.5 and 3 kg on each of the right front and right rear thighs (0, 3, 6 kg in all),
fixed halfway down the thigh (``WorldConfig.leg_payloads``).

Episodes: flat ground, commands within |v_x| <= 1 m/s, |v_y| <= 0.5 m/s, |ω_z| <= 1 rad/s, the other
Table I factors (friction, CoM offset, initial attitude and height) drawn per episode but no trunk
payload, 10 s; the same draws at every mass, so the masses are paired. Reported per controller and mass:
success (fall rule and strict), RMS velocity error over the successful episodes and its change from the
unloaded cell (the degradation), RMS roll and pitch (the posture the robot is asked to keep).

Fig. 6 itself is a velocity trace: one more episode per controller and mass, on nominal ground (friction
0.8, no CoM offset, level start) under the fixed command ``TRACE_CMD``, its forward and lateral velocity
against the command (``fig6_traces.png``, ``ood_traces.npz``)."""

from __future__ import annotations

import os
from dataclasses import replace

import numpy as np

from resloco.experiments.episode import EpisodeConfig
from resloco.experiments.evaluate import EVAL_CMD_RAMP, paired_against, run_variants, variant_stats
from resloco.files import write_json, write_report
from resloco.sim.randomize import RandomizationRanges, sample_batch
from resloco.sim.world import WorldConfig

OOD_LEGS = ("FR", "RR")
OOD_MASSES = (0.0, 1.5, 3.0)
"""Mass (kg) on each of the ``OOD_LEGS`` thighs."""
OOD_SEED = 5000
TRACE_CMD = (0.6, 0.0, 0.3)
"""Command of the trace episodes (m/s, m/s, rad/s): walking forward while turning, as a posture test."""
OOD_CONTROLLERS = ("vanilla-mpc", "res-dyn", "res-const", "res-all")


def default_controllers() -> tuple[str, ...]:
    """:data:`OOD_CONTROLLERS`, and the paper's end-to-end comparison, baseline-RL, once its checkpoint is
    shipped."""
    from resloco.controllers import available_controllers

    return OOD_CONTROLLERS + tuple(c for c in ("baseline-RL",) if c in available_controllers())


def ood_set(mass: float, n: int = 20, seed: int = OOD_SEED, duration: float = 10.0) -> list[EpisodeConfig]:
    """The n episodes with ``mass`` kg on each right thigh (the same draws for every mass)."""
    ranges = replace(RandomizationRanges(), cmd_vel=((-1.0, 1.0), (-0.5, 0.5), (-1.0, 1.0)),
                     terrain_kinds=("flat",), terrain_probs=(1.0,))
    legs = tuple((leg, float(mass)) for leg in OOD_LEGS) if mass > 0 else ()
    eps = []
    for p in sample_batch(seed, n, ranges):
        world = WorldConfig(friction=float(p.friction), com_offset=tuple(float(v) for v in p.com_offset),
                            leg_payloads=legs)
        eps.append(EpisodeConfig(world=world, cmd=tuple(float(v) for v in p.cmd), duration=duration,
                                 init_rpy=tuple(float(v) for v in p.init_rpy), init_dz=float(p.init_dz),
                                 cmd_ramp=EVAL_CMD_RAMP))
    return eps


def _posture(summaries: list[dict]) -> tuple[float | None, float | None]:
    ok = [s for s in summaries if s["success"] and s.get("rms_roll") is not None]
    if not ok:
        return None, None
    return float(np.mean([s["rms_roll"] for s in ok])), float(np.mean([s["rms_pitch"] for s in ok]))


def ood_experiment(out: str = "runs/ood", controllers=None, masses=OOD_MASSES, episodes: int = 20,
                   policy: str | None = None, jobs: int = 2, duration: float = 10.0, verbose: bool = True,
                   ray: str | None = None) -> dict:
    """Every controller at every leg mass: ood.json, ood.md (the table) and fig6.png."""
    controllers = list(controllers or default_controllers())
    os.makedirs(out, exist_ok=True)
    cells, paired = {}, {}
    for mass in masses:
        eps = ood_set(mass, episodes, duration=duration)
        runs = run_variants(controllers, eps, policy=policy, jobs=jobs, ray=ray,
                            batch=max(1, -(-episodes // max(jobs, 1))))
        vx = np.array([abs(e.cmd[0]) for e in eps])
        stats = {}
        for c in controllers:
            s = variant_stats(runs[c], vx)
            s["rms_roll_success_mean"], s["rms_pitch_success_mean"] = _posture(runs[c])
            stats[c] = s
        cells[f"{mass:g}"] = stats
        if "res-all" in stats:
            paired[f"{mass:g}"] = paired_against(stats, "res-all")
    traces = trace_runs(controllers, masses, policy, duration)
    for c in controllers:
        base = cells[f"{masses[0]:g}"][c]["rms_vel_error_success_mean"]
        for m in masses:
            e = cells[f"{m:g}"][c]["rms_vel_error_success_mean"]
            cells[f"{m:g}"][c]["rms_vel_error_change"] = None if e is None or base is None else e - base
    np.savez_compressed(os.path.join(out, "ood_traces.npz"),
                        **{f"{c}|{m:g}|{k}": v for (c, m), tr in traces.items() for k, v in tr.items()})
    write_json(os.path.join(out, "ood.json"), {"cells": cells, "paired_vs_res_all": paired, "legs": OOD_LEGS,
                                               "episodes": episodes, "seed": OOD_SEED, "duration": duration,
                                               "trace_cmd": TRACE_CMD})
    write_report(os.path.join(out, "ood.md"), _ood_md(cells, controllers, episodes, duration, paired), verbose)
    _plot(cells, controllers, os.path.join(out, "fig6.png"))
    _plot_traces(traces, controllers, masses, os.path.join(out, "fig6_traces.png"))
    return cells


def trace_runs(controllers, masses, policy: str | None = None, duration: float = 10.0) -> dict:
    """Per (controller, mass): the trace episode's time, yaw-aligned velocity (v_x, v_y), yaw rate and
    command, and whether it fell (``fall``, NaN if not)."""
    from resloco.experiments.episode import run_episodes
    from resloco.experiments.evaluate import parse_variant

    eps = [EpisodeConfig(world=WorldConfig(leg_payloads=tuple((leg, float(m)) for leg in OOD_LEGS) if m > 0 else ()),
                         cmd=TRACE_CMD, duration=duration, cmd_ramp=EVAL_CMD_RAMP) for m in masses]
    out = {}
    for c in controllers:
        name, rd, est = parse_variant(c)
        for m, r in zip(masses, run_episodes(eps, controller=name, rd=rd, estimator=est, policy=policy)):
            tr = r["trace"]
            fall = r["summary"]["fall_time"]
            out[(c, float(m))] = {"t": tr["t"], "v": tr["v_h"][:, :2], "omega_z": tr["omega"][:, 2], "cmd": tr["cmd"],
                                  "fall": np.array(np.nan if fall is None else fall)}
    return out


def _fmt(v, spec: str) -> str:
    return "-" if v is None else format(v, spec)


def _ood_md(cells: dict, controllers, episodes: int, duration: float = 10.0, paired: dict | None = None) -> str:
    masses = list(cells)
    lines = [f"Out-of-distribution load (Fig. 6): the mass below on each of the right front and rear thighs, "
             f"flat ground, {episodes} episodes of {duration:g} s per cell (seed {OOD_SEED}), commands within ±1 m/s, "
             "±0.5 m/s, ±1 rad/s. Cells: RMS velocity error over the successful episodes, its change from 0 kg in "
             "brackets (success; strict success), then RMS roll / pitch (rad) over the successful episodes.", "",
             "| controller | " + " | ".join(f"{m} kg per leg" for m in masses) + " |",
             "| --- " * (1 + len(masses)) + "|"]
    for c in controllers:
        row = []
        for m in masses:
            s = cells[m][c]
            d = s.get("rms_vel_error_change")
            change = "" if m == masses[0] or d is None else f" ({d:+.3f})"
            row.append(f"{_fmt(s['rms_vel_error_success_mean'], '.3f')}{change} ({100 * s['success_rate']:.0f} %; "
                       f"{100 * s['success_rate_strict']:.0f} %), {_fmt(s['rms_roll_success_mean'], '.3f')} / "
                       f"{_fmt(s['rms_pitch_success_mean'], '.3f')}")
        lines.append(f"| {c} | " + " | ".join(row) + " |")
    if paired:
        lines += ["", "Paired against res-all on the same episodes: episodes only the controller survived / only "
                  "res-all survived, two-sided sign test p (strict in brackets); then, over the episodes both "
                  "survived, their number and the mean RMS velocity error of the controller / of res-all.", "",
                  "| controller | " + " | ".join(f"{m} kg per leg" for m in masses) + " |",
                  "| --- " * (1 + len(masses)) + "|"]
        for c in controllers:
            if c == "res-all":
                continue
            row = []
            for m in masses:
                p = paired[m][c]
                row.append(f"{p['only_this']} / {p['only_first']}, p = {p['p_sign_test']:.3f} "
                           f"({p['only_this_strict']} / {p['only_first_strict']}, {p['p_sign_test_strict']:.3f}); "
                           f"{p['both_success']} both: {_fmt(p['rms_this_both'], '.3f')} / "
                           f"{_fmt(p['rms_first_both'], '.3f')}")
            lines.append(f"| {c} | " + " | ".join(row) + " |")
    return "\n".join(lines) + "\n"


def _plot(cells: dict, controllers, path: str) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    masses = [float(m) for m in cells]
    fig, ax = plt.subplots(1, 2, figsize=(9, 3.4))
    for c in controllers:
        e = [cells[f"{m:g}"][c]["rms_vel_error_success_mean"] for m in masses]
        ok = [100 * cells[f"{m:g}"][c]["success_rate"] for m in masses]
        ax[0].plot(masses, [np.nan if v is None else v for v in e], "o-", label=c)
        ax[1].plot(masses, ok, "o-", label=c)
    ax[0].set(xlabel="mass on each right thigh (kg)", ylabel="RMS velocity error, successful (m/s, rad/s)")
    ax[1].set(xlabel="mass on each right thigh (kg)", ylabel="success (%)", ylim=(0, 105))
    ax[1].legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def _plot_traces(traces: dict, controllers, masses, path: str) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axs = plt.subplots(len(controllers), 2, figsize=(9, 2.0 * len(controllers) + 0.6), sharex=True,
                            squeeze=False)
    for row, c in zip(axs, controllers):
        for m in masses:
            tr = traces[(c, float(m))]
            fell = "" if np.isnan(tr["fall"]) else f", fell {float(tr['fall']):.1f} s"
            up = np.isnan(tr["fall"]) | (tr["t"] <= tr["fall"])  # a fallen world is no longer stepped
            for k, ax in enumerate(row):
                ax.plot(tr["t"][up], tr["v"][up, k], lw=1, label=f"{m:g} kg per leg{fell}")
        for k, ax in enumerate(row):
            tr = traces[(c, float(masses[0]))]
            ax.plot(tr["t"], tr["cmd"][:, k], "k--", lw=1, label="command")
            ax.set_ylabel(f"{c}\n{'v_x' if k == 0 else 'v_y'} (m/s)", fontsize=8)
        row[0].legend(fontsize=7)
    for ax in axs[-1]:
        ax.set_xlabel("time (s)")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)

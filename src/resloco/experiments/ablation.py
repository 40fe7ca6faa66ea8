"""The paper's comparison protocols: ``resloco experiment ablation`` (Table III, "Result of Comparative
Analysis") and ``resloco experiment weights`` (Fig. 5, "Robustness to Control Parameters").

Ablation: rough Perlin terrain with h_env = 0.2 m, command v_x = 1.0 m/s, ω_z = 1.0 rad/s, 10 s, the other
Table I factors randomised (friction, CoM offset, initial attitude and height), 100 seeded episodes per
payload cell. The paper's payload cells are M_p = 1.75M, 2M, 2.25M, with M undefined in the paper; its
training range M_p ∈ [0.9, 1.8]M sits where Table I's payload range [−1, 5] kg does when M is the trunk's
nominal mass (5.2 kg on the Go1 model). So M_p is read as the trunk's total mass: the cell k·M adds a
payload of (k − 1)·M at the trunk centre (``payload_for``; ``--trunk-mass`` changes M).

Weights: flat ground, the MPC's cost weights set per cell to w_p = w_φ ∈ {10, 20, 30} and
w_v = w_ω ∈ {0.1, 0.2, 0.3} (w_u = 1e-5, the per-axis factors of ``MPCConfig`` kept), the other Table I
factors randomised, 10 episodes of 10 s per cell.
"""

from __future__ import annotations

import os
from dataclasses import replace
from pathlib import Path

import numpy as np

from resloco.controllers import DEFAULT_POLICY, LEARNED_BASELINES, available_controllers, default_policy
from resloco.experiments.episode import EpisodeConfig
from resloco.experiments.evaluate import EVAL_CMD_RAMP, paired_against, parse_variant, run_variants, variant_stats
from resloco.files import write_json, write_report
from resloco.robots import go1
from resloco.sim.randomize import RandomizationRanges, sample_batch
from resloco.sim.terrain import TerrainConfig
from resloco.sim.world import WorldConfig

PAPER_TABLE_III = {
    "res-all": ("0.195 (76%)", "0.185 (74%)", "0.174 (58%)"),
    "fpos-phase-dynRL": ("0.200 (88%)", "0.207 (72%)", "0.196 (57%)"),
    "jpos-dynRL": ("0.185 (64%)", "0.189 (55%)", "0.194 (3%)"),
    "fpos-phase": ("0.201 (71%)", "0.220 (72%)", "- (0%)"),
    "phase": ("0.277 (39%)", "0.306 (11%)", "0.312 (1%)"),
    "baseline-RL": ("0.805 (59%)", "0.766 (40%)", "0.800 (28%)"),
    "vanilla-mpc": ("0.314 (41%)", "0.320 (25%)", "- (0%)"),
    "resdyn-window": ("0.309 (39%)", "0.293 (30%)", "0.282 (14%)"),
}
"""The paper's Table III cells, "RMS velocity error (success rate)", at M_p = 1.75M, 2M, 2.25M."""

TABLE_III_ROWS = ("res-all", "fpos-phase-dynRL", "jpos-dynRL", "fpos-phase", "phase", "baseline-RL",
                  "vanilla-mpc", "resdyn-window", "res-dyn", "res-const")
"""The rows in the paper's order, then our two references (res-dyn, res-const), which the paper has not."""
TABLE_III_RUNS = "checkpoints/learning"
"""Where the learned controllers trained on Table III's preset are: RUNS/NAME/seedK
(``benchmarks/train_learning.sh``)."""

PAYLOAD_CELLS = (1.75, 2.0, 2.25)
ABLATION_CMD = (1.0, 0.0, 1.0)
ABLATION_TERRAIN_HEIGHT = 0.2
WEIGHTS_POS_ROT = (10.0, 20.0, 30.0)
WEIGHTS_VEL_OMEGA = (0.1, 0.2, 0.3)
ABLATION_SEED, WEIGHTS_SEED = 3000, 4000
"""Seeds of the two protocols' episode sets (the eval uses 1000, validation 2000, training 0 on)."""



def trunk_mass() -> float:
    """The Go1 trunk's nominal mass in the model (kg): the M of the paper's M_p = k·M."""
    import mujoco

    m = mujoco.MjModel.from_xml_path(go1.mjcf_path())
    return float(m.body_mass[mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, "trunk")])


def table3_train_ranges(trunk: float | None = None) -> RandomizationRanges:
    """Table I with the ablation's training ranges, M_p ∈ [0.9, 1.8]M and h_env ∈ [0, 0.2] m
    (``resloco train --preset table3``)."""
    return RandomizationRanges(payload_mass=(payload_for(0.9, trunk), payload_for(1.8, trunk)),
                               bumpiness=(0.0, ABLATION_TERRAIN_HEIGHT))


def payload_for(k: float, trunk: float | None = None) -> float:
    """The payload (kg) that makes the trunk's total mass k·M."""
    return (k - 1.0) * (trunk_mass() if trunk is None else trunk)


def ablation_set(k: float, n: int = 100, seed: int = ABLATION_SEED, duration: float = 10.0,
                 trunk: float | None = None) -> list[EpisodeConfig]:
    """The n episodes of one payload cell: rough h_env 0.2 m, Table III's command, payload (k − 1)·M at
    the trunk centre; friction, CoM offset, initial attitude and height from Table I. The same draws for
    every cell (only the payload differs), so the cells are paired too."""
    payload = payload_for(k, trunk)
    eps = []
    for p in sample_batch(seed, n, RandomizationRanges()):
        terrain = TerrainConfig("rough", ABLATION_TERRAIN_HEIGHT, seed=p.terrain.seed)
        world = WorldConfig(terrain=terrain, friction=float(p.friction), payload_mass=payload,
                            com_offset=tuple(float(v) for v in p.com_offset))
        eps.append(EpisodeConfig(world=world, cmd=ABLATION_CMD, duration=duration,
                                 init_rpy=tuple(float(v) for v in p.init_rpy), init_dz=float(p.init_dz),
                                 cmd_ramp=EVAL_CMD_RAMP))
    return eps


def terrain_stats(height: float = ABLATION_TERRAIN_HEIGHT, seeds=range(5)) -> dict:
    """How steep the rough terrain is at h_env = ``height``: vertex spacing, slope percentiles (deg) over
    all heightfield cells, and the largest height step between neighbouring vertices (m), over ``seeds``."""
    slopes, steps = [], []
    for s in seeds:
        t = TerrainConfig("rough", height, seed=int(s), size=6.0)
        g = t.grid
        gy, gx = np.gradient(g, t.spacing)
        slopes.append(np.degrees(np.arctan(np.hypot(gx, gy))).ravel())
        steps.append(max(np.abs(np.diff(g, axis=0)).max(), np.abs(np.diff(g, axis=1)).max()))
    sl = np.concatenate(slopes)
    return {"h_env": height, "spacing": t.spacing, "slope_median_deg": float(np.median(sl)),
            "slope_p95_deg": float(np.percentile(sl, 95)), "slope_max_deg": float(sl.max()),
            "max_vertex_step": float(max(steps))}


def table3_policies(runs: str | None = TABLE_III_RUNS, seed: int = 0) -> dict[str, str]:
    """The policy of each learned controller trained on Table III's preset, ``RUNS/NAME/seedK/checkpoint.pt``
    (the run's last iteration: the same budget for every variant), for the names that have one. Not
    ``best.pt``: the validation saturates near 95 % within 2 M steps, so its first best is an early
    policy (res-all seed 0: iteration 99, 63 / 56 / 44 % on Table III against 89 / 86 / 74 % at its last,
    499)."""
    if not runs:
        return {}
    out = {}
    for name in ("res-all",) + LEARNED_BASELINES:
        path = os.path.join(runs, name, f"seed{seed}", "checkpoint.pt")
        if os.path.exists(path):
            out[name] = path
    return out


def table3_controllers(policies: dict[str, str]) -> list[str]:
    """Every controller that runs here, in Table III's row order: the model-based ones, and each learned
    one with a Table III-preset run (``policies``) or a shipped checkpoint."""
    have = set(available_controllers()) | set(policies)
    if "res-all" not in policies and not os.path.exists(DEFAULT_POLICY):
        have.discard("res-all")
    return [c for c in TABLE_III_ROWS if c in have]


def cell_text(r: dict) -> str:
    """A Table III cell from :func:`~resloco.experiments.evaluate.variant_stats`: "RMS over the successful
    episodes (success; strict success)"."""
    ok = r["success_rate"]
    e = r.get("rms_vel_error_success_mean")
    return f"{'-' if e is None else f'{e:.3f}'} ({100 * ok:.0f} %; strict {100 * r['success_rate_strict']:.0f} %)"


def ablation_experiment(out: str = "runs/ablation", controllers=None, episodes: int = 100,
                        cells=PAYLOAD_CELLS, policy: str | None = None, rd_checkpoint: str | None = None,
                        jobs: int = 2, trunk: float | None = None, duration: float = 10.0,
                        verbose: bool = True, ray: str | None = None, runs: str | None = TABLE_III_RUNS,
                        run_seed: int = 0) -> dict:
    """Table III: every controller at every payload cell (by default every one that runs here, in the
    paper's row order); cells "RMS over successful episodes (success; strict)", the paper's beside, and
    paired comparisons against res-all where it is among them. Each learned controller runs its policy
    trained on Table III's preset, ``runs/NAME/seed{run_seed}/checkpoint.pt``, where that run exists, else
    its shipped checkpoint (``policy``, if given, replaces res-all's); the report names each row's policy
    and its training iteration."""
    policies = table3_policies(runs, run_seed)
    if policy:
        policies["res-all"] = policy
    if controllers is None:
        controllers = table3_controllers(policies)
    controllers = list(controllers)
    os.makedirs(out, exist_ok=True)
    result = {}
    for k in cells:
        eps = ablation_set(k, episodes, duration=duration, trunk=trunk)
        done = run_variants(controllers, eps, policies=policies, rd_checkpoint=rd_checkpoint, jobs=jobs,
                            ray=ray, batch=max(1, -(-episodes // max(jobs, 1))))
        vx = np.array([abs(e.cmd[0]) for e in eps])
        stats = {c: variant_stats(done[c], vx) for c in controllers}
        base = "res-all" if "res-all" in stats else None
        result[f"{k:g}"] = {"payload_kg": payload_for(k, trunk), "stats": stats,
                            "paired_vs_res_all": paired_against(stats, base) if base else {}}
    ts = terrain_stats()
    used = {c: _policy_of(parse_variant(c)[0], policies) for c in controllers}
    write_json(os.path.join(out, "ablation.json"), {"cells": result, "terrain": ts, "episodes": episodes,
                                                    "seed": ABLATION_SEED, "policies": used})
    write_report(os.path.join(out, "table3.md"), _ablation_md(result, controllers, episodes, ts, used), verbose)
    return result


def _policy_of(name: str, policies: dict[str, str]) -> str | None:
    """The checkpoint a controller ran (None for the model-based ones)."""
    if name not in policies and name != "res-all" and name not in LEARNED_BASELINES:
        return None
    path = policies.get(name) or default_policy(name)
    root = str(Path(__file__).resolve().parents[3])
    return os.path.relpath(path, root) if os.path.isabs(path) and path.startswith(root) else path


def _iteration_note(path: str) -> str:
    """" (iteration N)" of a policy checkpoint, "" where it cannot be read."""
    try:
        import torch

        it = torch.load(path, map_location="cpu", weights_only=False).get("iter")
    except Exception:  # a missing or foreign file: the path alone names it
        return ""
    return "" if it is None else f" (iteration {it})"


def _ablation_md(result: dict, controllers, episodes: int, ts: dict, used: dict | None = None) -> str:
    cells = list(result)
    lines = [f"Table III protocol: rough terrain h_env {ABLATION_TERRAIN_HEIGHT:g} m, command v_x 1.0 m/s, "
             "ω_z 1.0 rad/s, "
             f"{episodes} episodes of 10 s per cell (seed {ABLATION_SEED}), friction, CoM offset and initial attitude "
             "from Table I, payload (k − 1)·M at the trunk centre for M_p = k·M (M the trunk's mass). Cells: RMS "
             "velocity error over the successful episodes (success; strict success); the paper's cells beside.", "",
             "| controller | " + " | ".join(f"M_p = {k}M ({result[k]['payload_kg']:.1f} kg)" for k in cells)
             + " | paper: " + " / ".join(f"{k}M" for k in cells) + " |", "| --- " * (2 + len(cells)) + "|"]
    for c in controllers:
        paper = " / ".join(PAPER_TABLE_III.get(c, ("-",) * 3))
        lines.append(f"| {c} | " + " | ".join(cell_text(result[k]["stats"][c]) for k in cells) + f" | {paper} |")
    if any(result[k]["paired_vs_res_all"] for k in cells):
        lines += ["", "Paired against res-all on the same episodes: episodes only the controller survived / only "
                  "res-all survived, two-sided sign test p (strict in brackets).", "",
                  "| controller | " + " | ".join(f"{k}M" for k in cells) + " |", "| --- " * (1 + len(cells)) + "|"]
        for c in controllers:
            if c == "res-all":
                continue
            cells_md = []
            for k in cells:
                p = result[k]["paired_vs_res_all"][c]
                cells_md.append(f"{p['only_this']} / {p['only_first']}, p = {p['p_sign_test']:.3f} "
                                f"({p['only_this_strict']} / {p['only_first_strict']}, {p['p_sign_test_strict']:.3f})")
            lines.append(f"| {c} | " + " | ".join(cells_md) + " |")
    learned = [(c, p) for c, p in (used or {}).items() if p]
    if learned:
        lines += ["", "Policies: " + "; ".join(f"{c} `{p}`" + _iteration_note(p) for c, p in learned) + "."]
    lines += ["", f"Terrain at h_env {ts['h_env']:g} m: vertex spacing {ts['spacing']:.3f} m, slope median "
              f"{ts['slope_median_deg']:.1f}°, 95th percentile {ts['slope_p95_deg']:.1f}°, "
              f"max {ts['slope_max_deg']:.1f}°; "
              f"largest step between neighbouring vertices {100 * ts['max_vertex_step']:.1f} cm (5 seeds)."]
    return "\n".join(lines) + "\n"


def weights_set(wp: float, wv: float, n: int = 10, seed: int = WEIGHTS_SEED, duration: float = 10.0
                ) -> list[EpisodeConfig]:
    """One cell of the weights grid: n Table I episodes on flat ground with the MPC weights w_p = w_φ = wp,
    w_v = w_ω = wv. The same draws in every cell."""
    flat = replace(RandomizationRanges(), terrain_kinds=("flat",), terrain_probs=(1.0,))
    eps = []
    for p in sample_batch(seed, n, flat):
        world = WorldConfig(friction=float(p.friction), payload_mass=float(p.payload_mass),
                            com_offset=tuple(float(v) for v in p.com_offset))
        eps.append(EpisodeConfig(world=world, cmd=tuple(float(v) for v in p.cmd), duration=duration,
                                 init_rpy=tuple(float(v) for v in p.init_rpy), init_dz=float(p.init_dz),
                                 cmd_ramp=EVAL_CMD_RAMP, mpc_weights=(wp, wp, wv, wv)))
    return eps


def weights_experiment(out: str = "runs/weights", controllers=("vanilla-mpc", "res-all"), episodes: int = 10,
                       policies: dict | None = None, jobs: int = 2, duration: float = 10.0,
                       verbose: bool = True, ray: str | None = None) -> dict:
    """Fig. 5: success and RMS velocity error per (w_p,φ, w_v,ω) cell, one panel per controller.
    ``policies`` maps extra panel names to π_RF checkpoints run as res-all (e.g. one trained without
    weight randomisation)."""
    panels = {c: (c, None) for c in controllers}
    for name, ck in (policies or {}).items():
        panels[name] = ("res-all", ck)
    os.makedirs(out, exist_ok=True)
    grid: dict = {name: {} for name in panels}
    for wp in WEIGHTS_POS_ROT:
        for wv in WEIGHTS_VEL_OMEGA:
            eps = weights_set(wp, wv, episodes, duration=duration)
            vx = np.array([abs(e.cmd[0]) for e in eps])
            for name, (ctl, ck) in panels.items():
                runs = run_variants([ctl], eps, policy=ck, jobs=jobs, batch=max(1, -(-episodes // jobs)), ray=ray)
                s = variant_stats(runs[ctl], vx)
                grid[name][f"{wp:g},{wv:g}"] = {"success_rate": s["success_rate"],
                                                "success_rate_strict": s["success_rate_strict"],
                                                "rms_vel_error_mean": s["rms_vel_error_mean"]}
    write_json(os.path.join(out, "weights.json"), {"grid": grid, "episodes": episodes, "seed": WEIGHTS_SEED})
    _plot_weights(grid, os.path.join(out, "fig5.png"))
    write_report(os.path.join(out, "fig5.md"), _weights_md(grid, episodes), verbose)
    return grid


def _weights_md(grid: dict, episodes: int) -> str:
    lines = [f"Fig. 5 protocol: flat ground, Table I otherwise, {episodes} episodes of 10 s per cell (seed "
             f"{WEIGHTS_SEED}); cells: success (strict) and mean RMS velocity error.", ""]
    for name, cells in grid.items():
        lines += [f"**{name}**", "", "| w_p,φ \\ w_v,ω | " + " | ".join(f"{v:g}" for v in WEIGHTS_VEL_OMEGA) + " |",
                  "| --- " * (1 + len(WEIGHTS_VEL_OMEGA)) + "|"]
        for wp in WEIGHTS_POS_ROT:
            row = []
            for wv in WEIGHTS_VEL_OMEGA:
                c = cells[f"{wp:g},{wv:g}"]
                e = c["rms_vel_error_mean"]
                row.append(f"{100 * c['success_rate']:.0f} % ({100 * c['success_rate_strict']:.0f} %), "
                           f"{'-' if e is None else f'{e:.3f}'}")
            lines.append(f"| {wp:g} | " + " | ".join(row) + " |")
        ok = [c["success_rate"] for c in cells.values()]
        lines += ["", f"success over the grid: min {100 * min(ok):.0f} %, max {100 * max(ok):.0f} %, spread "
                  f"{100 * (max(ok) - min(ok)):.0f} points.", ""]
    return "\n".join(lines)


def _plot_weights(grid: dict, path: str) -> str:
    """One heat map per controller: colour = success rate, text = success and RMS error."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axs = plt.subplots(1, len(grid), figsize=(4.2 * len(grid), 3.8), squeeze=False)
    for ax, (name, cells) in zip(axs[0], grid.items()):
        ok = np.array([[cells[f"{wp:g},{wv:g}"]["success_rate"] for wv in WEIGHTS_VEL_OMEGA] for wp in WEIGHTS_POS_ROT])
        im = ax.imshow(ok, vmin=0, vmax=1, cmap="viridis", origin="lower")
        for i, wp in enumerate(WEIGHTS_POS_ROT):
            for j, wv in enumerate(WEIGHTS_VEL_OMEGA):
                e = cells[f"{wp:g},{wv:g}"]["rms_vel_error_mean"]
                ax.text(j, i, f"{100 * ok[i, j]:.0f} %\n{'-' if e is None else f'{e:.2f}'}", ha="center",
                        va="center", color="w" if ok[i, j] < 0.6 else "k", fontsize=9)
        ax.set_xticks(range(3), [f"{v:g}" for v in WEIGHTS_VEL_OMEGA])
        ax.set_yticks(range(3), [f"{v:g}" for v in WEIGHTS_POS_ROT])
        ax.set_xlabel("w_v = w_ω")
        ax.set_ylabel("w_p = w_φ")
        ax.set_title(name)
    fig.colorbar(im, ax=axs[0].tolist(), label="success rate")
    fig.savefig(path, dpi=100)
    plt.close(fig)
    return path

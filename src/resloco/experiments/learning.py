"""``resloco experiment learning``: the paper's learning efficiency (Fig. 7, "our proposed method not only
achieves the highest tracking reward but also demonstrates the stable and fastest convergence").

For each learned variant, its training runs (one per seed, the same budget; ``curve.csv`` of ``resloco
train``) give, against environment steps:

- the deterministic validation every 50 iterations (``val_success``, ``val_rms_vel_error``): the same
  100 episodes for every variant and iteration, so the fair measure of what each has learned;
- the tracking reward of the training rollouts, the column ``tracking_reward``: the mean over the rollout
  of w_lin·exp(−‖v_xy − v*_xy‖²/σ_v) + w_ang·exp(−(ω_z − ω*_z)²/σ_ω) (per second, at most w_lin + w_ang =
  1.5, 0 on the step that fails), smoothed over ``SMOOTH`` iterations. The curriculum widens the training
  ranges from level 0.2 to 1 while the policy falls rarely, so this reward starts on easier tasks and
  falls as they harden; the level's curve and the steps until it reached 1 sit beside it.

Seeds are put on common step grids (up to the shortest seed; a seed still short of its budget is left out
while its variant has a finished one, and listed); the figure shows the mean over seeds and
the range. The table gives the final values and the steps to 90 % of each (the first grid step where the
mean reaches it).

Runs are found as ``ROOT/VARIANT/seedK`` (``resloco train --preset table3 --env.variant VARIANT --seed K
--out ROOT/VARIANT/seedK``). A run that started from another run's checkpoint (``resloco train --init-from``,
as baseline-RL's second stage does from its flat-ground first stage) is read with the runs before it: its
curve begins with theirs, its steps count theirs too, and its curriculum level and validation come from
itself alone. ``--quick`` trains two variants for three tiny iterations, two seeds each,
into the output folder and runs the same analysis (a check that the protocol runs, not a result).
"""

from __future__ import annotations

import json
import os

import numpy as np

from resloco.files import write_json, write_report
from resloco.learn.curves import load_config, read_curve

LEARNING_VARIANTS = ("res-all", "fpos-phase", "phase", "fpos-phase-dynRL", "jpos-dynRL", "baseline-RL")
SMOOTH = 10
"""Iterations of the moving average on each seed's tracking reward."""


def run_progress(run: str) -> tuple[int, int | None]:
    """(iterations in the run's curve, the iterations its ``config.json`` asks for; None without one)."""
    rows = read_curve(os.path.join(run, "curve.csv"))
    done = max((int(r["iteration"]) + 1 for r in rows), default=0)
    path = os.path.join(run, "config.json")
    if not os.path.exists(path):
        return done, None
    with open(path) as f:
        budget = json.load(f).get("train", {}).get("iterations")
    return done, (int(budget) if budget is not None else None)


def find_runs(root: str, variants=LEARNING_VARIANTS, in_training: dict | None = None) -> dict[str, list[str]]:
    """Run folders ``root/VARIANT/seed*`` that hold a curve, per variant (variants without any left out).

    A run still short of its budget is left out when the variant has a finished one, so that a seed in
    training does not cut the others' curves short (the means are taken up to the shortest seed); it is
    recorded in ``in_training`` (run -> (iterations done, budget)) when that dict is given."""
    out = {}
    for v in variants:
        d = os.path.join(root, v)
        if not os.path.isdir(d):
            continue
        runs = sorted(os.path.join(d, s) for s in os.listdir(d)
                      if s.startswith("seed") and os.path.exists(os.path.join(d, s, "curve.csv")))
        progress = {r: run_progress(r) for r in runs}
        finished = [r for r in runs if progress[r][1] is None or progress[r][0] >= progress[r][1]]
        if finished and len(finished) < len(runs):
            if in_training is not None:
                in_training.update({r: progress[r] for r in runs if r not in finished})
            runs = finished
        if runs:
            out[v] = runs
    return out


def run_stages(run: str) -> list[str]:
    """The run folders of one training, earliest first and ending with ``run``: while a run's config.json
    names an ``init_from`` checkpoint (``resloco train --init-from``) whose folder holds a curve, that
    folder is the stage before it. A path in config.json is taken as given (relative ones to the working
    directory, as ``resloco train`` was given them)."""
    chain = [run]
    while os.path.exists(os.path.join(chain[0], "config.json")):
        init = load_config(chain[0]).get("init_from")
        prev = os.path.dirname(init) if init else None
        if not prev or not os.path.exists(os.path.join(prev, "curve.csv")) or prev in chain:
            break
        chain.insert(0, prev)
    return chain


def stage_rows(run: str) -> tuple[list[dict], float, list[str]]:
    """The curve rows of ``run`` after those of the stages before it (:func:`run_stages`), every row's
    ``policy_steps`` counted from the first stage's start; the steps of the earlier stages; and their
    folders. Of the earlier stages' rows only the steps and the tracking reward (smoothed within each
    stage) are kept, so the curriculum level and the validation are the run's own."""
    rows, offset = [], 0.0
    stages = run_stages(run)
    for k, stage in enumerate(stages):
        own = read_curve(os.path.join(stage, "curve.csv"))
        x, y = _column(own, "tracking_reward")
        reward = dict(zip(x, smooth(y))) if len(y) else {}
        for r in own:
            steps = float(r["policy_steps"])
            row = dict(r) if k == len(stages) - 1 else {}
            row.update(policy_steps=offset + steps, tracking_reward_smooth=reward.get(steps, ""))
            rows.append(row)
        if k < len(stages) - 1:
            offset += max((float(r["policy_steps"]) for r in own), default=0.0)
    return rows, offset, stages[:-1]


def _column(rows: list[dict], key: str) -> tuple[np.ndarray, np.ndarray]:
    """(steps, values) of the rows where ``key`` has a value."""
    xs, ys = [], []
    for r in rows:
        v = r.get(key, "")
        if v not in ("", None) and np.isfinite(float(v)):
            xs.append(float(r["policy_steps"]))
            ys.append(float(v))
    return np.array(xs), np.array(ys)


def smooth(y: np.ndarray, n: int = SMOOTH) -> np.ndarray:
    """Trailing moving average over up to ``n`` points (the first points average what there is)."""
    c = np.cumsum(np.r_[0.0, y])
    k = np.arange(1, len(y) + 1)
    lo = np.maximum(k - n, 0)
    return (c[k] - c[lo]) / (k - lo)


def steps_to_fraction(steps: np.ndarray, y: np.ndarray, fraction: float = 0.9) -> float | None:
    """The first step at which ``y`` reaches ``fraction`` of its last value (None if the last value is not
    positive)."""
    if len(y) == 0 or y[-1] <= 0:
        return None
    hit = np.flatnonzero(y >= fraction * y[-1])
    return float(steps[hit[0]])


def _on_grid(series: list[tuple[np.ndarray, np.ndarray]], grid: np.ndarray) -> np.ndarray:
    return np.array([np.interp(grid, x, y) for x, y in series])


def variant_curves(runs: list[str], points: int = 200) -> dict:
    """One variant's seeds on common step grids: the smoothed training tracking reward and the curriculum
    level (mean and range), the steps at which each seed's level first reached 1, and the deterministic
    validation (success and RMS velocity error, mean and range over the seeds at the validation steps
    they share); the final values and the steps to 90 % of them."""
    curves, levels, vs, ve, reach, earlier = [], [], [], [], [], []
    for run in runs:
        rows, offset, stages = stage_rows(run)
        earlier.append({"stages": stages, "steps": offset})
        if not len(_column(rows, "tracking_reward")[0]):
            raise ValueError(f"{run}/curve.csv has no tracking_reward column; train it with this version")
        curves.append(_column(rows, "tracking_reward_smooth"))
        x = np.array([float(r["policy_steps"]) for r in rows if "iteration" in r])
        lx, ly = _column(rows, "level")
        levels.append((lx, ly) if len(lx) else (x, np.ones_like(x)))
        full = np.flatnonzero(levels[-1][1] >= 1.0)
        reach.append(float(levels[-1][0][full[0]]) if len(full) else None)
        vs.append(_column(rows, "val_success"))
        ve.append(_column(rows, "val_rms_vel_error"))
    end = min(x[-1] for x, _ in curves)
    start = max(x[0] for x, _ in curves)
    grid = np.linspace(start, end, points) if end > start else np.array([end])
    ys = _on_grid(curves, grid)
    # the level on the grid where each seed has one (not over the earlier stages, which have none)
    ls = np.array([np.where(grid >= lx[0], np.interp(grid, lx, ly), np.nan) for lx, ly in levels])
    level_mean = [None if np.isnan(v) else float(v) for v in ls.mean(axis=0)]
    mean = ys.mean(axis=0)
    out = {"steps": grid.tolist(), "mean": mean.tolist(), "low": ys.min(axis=0).tolist(),
           "high": ys.max(axis=0).tolist(), "seeds": len(runs), "final": float(mean[-1]),
           "final_low": float(ys[:, -1].min()), "final_high": float(ys[:, -1].max()),
           "steps_to_90": steps_to_fraction(grid, mean), "level_mean": level_mean,
           "steps_to_level_1": reach, "runs": list(runs), "earlier_stages": earlier,
           "val_success_end": [float(y[-1]) if len(y) else None for _, y in vs]}
    finite = [v for v in out["val_success_end"] if v is not None]
    out["val_success_end_mean"] = float(np.mean(finite)) if finite else None
    out["validation"] = None
    if all(len(x) for x, _ in vs):
        last = min(x[-1] for x, _ in vs)
        vgrid = vs[0][0][vs[0][0] <= last]
        succ = _on_grid(vs, vgrid)
        val = {"steps": vgrid.tolist(), "success_mean": succ.mean(axis=0).tolist(),
               "success_low": succ.min(axis=0).tolist(), "success_high": succ.max(axis=0).tolist(),
               "success_end_low": float(succ[:, -1].min()), "success_end_high": float(succ[:, -1].max()),
               "steps_to_90": steps_to_fraction(vgrid, succ.mean(axis=0))}
        if all(len(x) for x, _ in ve):
            err = _on_grid(ve, vgrid)
            val.update(rms_mean=err.mean(axis=0).tolist(), rms_low=err.min(axis=0).tolist(),
                       rms_high=err.max(axis=0).tolist())
        out["validation"] = val
    return out


def learning_experiment(out: str = "runs/learning", root: str = "checkpoints/learning", variants=None,
                        quick: bool = False, verbose: bool = True) -> dict:
    """Fig. 7 and its table from the runs under ``root`` (see the module docstring): learning.json,
    learning.md, fig7.png in ``out``."""
    os.makedirs(out, exist_ok=True)
    variants = tuple(variants) if variants else (("res-all", "phase") if quick else LEARNING_VARIANTS)
    if quick:
        root = os.path.join(out, "quick_runs")
        _quick_trainings(root, variants)
    in_training: dict = {}
    runs = find_runs(root, variants, in_training)
    if not runs:
        raise ValueError(f"no training runs under {root!r} (expected {root}/VARIANT/seedK/curve.csv for "
                         f"VARIANT in {', '.join(variants)})")
    res = {v: variant_curves(r) for v, r in runs.items()}
    pending = {r: {"iterations": d, "budget": b} for r, (d, b) in in_training.items()}
    write_json(os.path.join(out, "learning.json"), {"root": root, "variants": res, "smooth": SMOOTH,
                                                    "in_training": pending})
    write_report(os.path.join(out, "learning.md"), _learning_md(res, root, in_training), verbose)
    _plot(res, os.path.join(out, "fig7.png"))
    return res


def _quick_trainings(root: str, variants) -> None:
    from resloco.learn.config import EnvConfig, PPOConfig, TrainConfig
    from resloco.learn.train import train
    from resloco.sim.randomize import RandomizationRanges

    flat = RandomizationRanges(terrain_kinds=("flat",), terrain_probs=(1.0,))
    for v in variants:
        for seed in (0, 1):
            cfg = TrainConfig(env=EnvConfig(num_envs=2, seed=seed, ranges=flat, variant=v),
                              ppo=PPOConfig(num_steps_per_env=8, critic_warmup=0), iterations=3, workers=1,
                              save_every=3, val_every=0, seed=seed)
            train(cfg, os.path.join(root, v, f"seed{seed}"), progress=False)


def _stage_starts(r: dict) -> dict[float, list[str]]:
    """Where a variant's runs start after their earlier stages (steps), with those stages' folders."""
    out: dict[float, list[str]] = {}
    for e in r["earlier_stages"]:
        if e["stages"]:
            out.setdefault(e["steps"], []).extend(e["stages"])
    return dict(sorted(out.items()))


def _fmt_steps(s: float | None) -> str:
    return "-" if s is None else f"{s / 1e6:.2f} M"


def _learning_md(res: dict, root: str, in_training: dict | None = None) -> str:
    lines = [f"Learning efficiency (Fig. 7) from the training runs under `{root}`, mean over seeds and the "
             "range at the last step every seed reached.", "",
             "- **Validation** (the fair comparison): the deterministic policy on the same 100 episodes (seed "
             "2000, Table I) every 50 iterations; success, and RMS velocity error over all episodes.",
             f"- **Tracking reward** (as the paper plots it): per second of simulated time, at most 1.5, 0 on the "
             f"step that fails, smoothed over {SMOOTH} iterations. It is measured on the training episodes, whose "
             "ranges the curriculum widens from level 0.2 to 1, so its early points are on easier tasks, and a "
             "variant that falls more stays on easier ones: read it with the steps to level 1.", "",
             "| variant | seeds | steps | validation success at the end (range) | steps to 90 % of it | "
             "validation RMS error at the end | tracking reward at the end (range) | steps to 90 % of it | "
             "steps to curriculum level 1 |", "| --- " * 9 + "|"]
    for v, r in res.items():
        val = r.get("validation")
        if val:
            vcell = (f"{100 * val['success_mean'][-1]:.0f} % ({100 * val['success_end_low']:.0f}-"
                     f"{100 * val['success_end_high']:.0f} %)")
            v90 = _fmt_steps(val["steps_to_90"])
            rms = f"{val['rms_mean'][-1]:.3f}" if "rms_mean" in val else "-"
        else:
            vcell, v90, rms = "-", "-", "-"
        reach = r["steps_to_level_1"]
        lvl = ", ".join(_fmt_steps(s) if s is not None else "never" for s in reach)
        lines.append(f"| {v} | {r['seeds']} | {_fmt_steps(r['steps'][-1])} | {vcell} | {v90} | {rms} | "
                     f"{r['final']:.3f} ({r['final_low']:.3f}-{r['final_high']:.3f}) | "
                     f"{_fmt_steps(r['steps_to_90'])} | {lvl} |")
    for v, r in res.items():
        for steps, names in _stage_starts(r).items():
            lines += ["", f"{v}'s runs each start from an earlier run ({', '.join(f'`{n}`' for n in names)}; "
                      f"{_fmt_steps(steps)}): a run's steps count its earlier run's and its tracking reward "
                      "begins with that run's (the dotted line in the figure); its curriculum level and "
                      "validation are its own."]
    if in_training:
        runs = ", ".join(f"`{os.path.relpath(r, root)}` ({d}/{b} iterations)"
                         for r, (d, b) in sorted(in_training.items()))
        lines += ["", f"Left out while still in training (their variants' finished seeds are shown): {runs}."]
    return "\n".join(lines) + "\n"


def _plot(res: dict, path: str) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axs = plt.subplots(2, 2, figsize=(11, 6.6), sharex=True)
    (a_val, a_err), (a_rew, a_lvl) = axs
    for v, r in res.items():
        x = np.array(r["steps"]) / 1e6
        (line,) = a_rew.plot(x, r["mean"], label=f"{v} ({r['seeds']} seed{'' if r['seeds'] == 1 else 's'})")
        c = line.get_color()
        a_rew.fill_between(x, r["low"], r["high"], color=c, alpha=0.2, lw=0)
        a_lvl.plot(x, np.array(r["level_mean"], dtype=float), color=c)
        for start in _stage_starts(r):
            for a in axs.flat:  # where the run proper starts after its earlier stages
                a.axvline(start / 1e6, color=c, ls=":", lw=1)
            a_rew.annotate(f"{v}: earlier stage | own run", (start / 1e6, 0.98), xycoords=("data", "axes fraction"),
                           ha="center", va="top", fontsize=7, color=c, backgroundcolor="white")
        val = r.get("validation")
        if val:
            vx = np.array(val["steps"]) / 1e6
            a_val.plot(vx, 100 * np.array(val["success_mean"]), "o-", ms=3, color=c, label=v)
            a_val.fill_between(vx, 100 * np.array(val["success_low"]), 100 * np.array(val["success_high"]),
                               color=c, alpha=0.2, lw=0)
            if "rms_mean" in val:
                a_err.plot(vx, val["rms_mean"], "o-", ms=3, color=c)
                a_err.fill_between(vx, val["rms_low"], val["rms_high"], color=c, alpha=0.2, lw=0)
    a_val.set(ylabel="validation success (%)", title="deterministic validation (fixed episodes)")
    a_err.set(ylabel="validation RMS velocity error (m/s)", title="deterministic validation (fixed episodes)")
    a_rew.set(xlabel="environment steps (millions)", ylabel="tracking reward (per s)",
              title="training episodes (curriculum)")
    a_lvl.set(xlabel="environment steps (millions)", ylabel="curriculum level", title="training curriculum")
    a_rew.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)

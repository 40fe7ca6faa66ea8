"""``resloco experiment learning``: the paper's learning efficiency (Fig. 7, "our proposed method not only
achieves the highest tracking reward but also demonstrates the stable and fastest convergence").

For each learned variant, its training runs (one per seed, the same budget; ``curve.csv`` of ``resloco
train``) give the tracking reward per environment step: the column ``tracking_reward``, the mean over
the rollout of w_lin·exp(−‖v_xy − v*_xy‖²/σ_v) + w_ang·exp(−(ω_z − ω*_z)²/σ_ω) (per second, at most
w_lin + w_ang = 1.5, 0 on the step that fails). Each seed's curve is smoothed over ``SMOOTH`` iterations
and put on a common grid of environment steps (up to the shortest seed); the figure shows the mean over
seeds and the range, and the deterministic validation success beside it. The table gives, per variant,
the final value (the smoothed mean at the last step), the validation success at the end, and the steps
to 90 % of the final value (the first grid step where the mean curve reaches it).

Runs are found as ``ROOT/VARIANT/seedK`` (``resloco train --preset table3 --env.variant VARIANT --seed K
--out ROOT/VARIANT/seedK``); ``--quick`` trains two variants for three tiny iterations, two seeds each,
into the output folder and runs the same analysis (a check that the protocol runs, not a result).
"""

from __future__ import annotations

import os

import numpy as np

from resloco.files import write_json, write_report
from resloco.learn.curves import read_curve

LEARNING_VARIANTS = ("res-all", "fpos-phase", "phase", "fpos-phase-dynRL", "jpos-dynRL", "baseline-RL")
SMOOTH = 10
"""Iterations of the moving average on each seed's tracking reward."""


def find_runs(root: str, variants=LEARNING_VARIANTS) -> dict[str, list[str]]:
    """Run folders ``root/VARIANT/seed*`` that hold a curve, per variant (variants without any left out)."""
    out = {}
    for v in variants:
        d = os.path.join(root, v)
        if not os.path.isdir(d):
            continue
        runs = sorted(os.path.join(d, s) for s in os.listdir(d)
                      if s.startswith("seed") and os.path.exists(os.path.join(d, s, "curve.csv")))
        if runs:
            out[v] = runs
    return out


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


def variant_curves(runs: list[str], points: int = 200) -> dict:
    """Mean and range over the seeds' smoothed tracking reward on a common step grid, the validation
    success of each seed at its end, and the steps to 90 % of the mean's final value."""
    curves, vals = [], []
    for run in runs:
        rows = read_curve(os.path.join(run, "curve.csv"))
        x, y = _column(rows, "tracking_reward")
        if len(x) == 0:
            raise ValueError(f"{run}/curve.csv has no tracking_reward column; train it with this version")
        curves.append((x, smooth(y)))
        vx, vy = _column(rows, "val_success")
        vals.append(float(vy[-1]) if len(vy) else None)
    end = min(x[-1] for x, _ in curves)
    start = max(x[0] for x, _ in curves)
    grid = np.linspace(start, end, points) if end > start else np.array([end])
    ys = np.array([np.interp(grid, x, y) for x, y in curves])
    mean = ys.mean(axis=0)
    finite = [v for v in vals if v is not None]
    return {"steps": grid.tolist(), "mean": mean.tolist(), "low": ys.min(axis=0).tolist(),
            "high": ys.max(axis=0).tolist(), "seeds": len(runs), "final": float(mean[-1]),
            "final_low": float(ys[:, -1].min()), "final_high": float(ys[:, -1].max()),
            "steps_to_90": steps_to_fraction(grid, mean), "val_success_end": vals,
            "val_success_end_mean": float(np.mean(finite)) if finite else None, "runs": list(runs)}


def learning_experiment(out: str = "runs/learning", root: str = "checkpoints/learning", variants=None,
                        quick: bool = False, verbose: bool = True) -> dict:
    """Fig. 7 and its table from the runs under ``root`` (see the module docstring): learning.json,
    learning.md, fig7.png in ``out``."""
    os.makedirs(out, exist_ok=True)
    variants = tuple(variants) if variants else (("res-all", "phase") if quick else LEARNING_VARIANTS)
    if quick:
        root = os.path.join(out, "quick_runs")
        _quick_trainings(root, variants)
    runs = find_runs(root, variants)
    if not runs:
        raise ValueError(f"no training runs under {root!r} (expected {root}/VARIANT/seedK/curve.csv for "
                         f"VARIANT in {', '.join(variants)})")
    res = {v: variant_curves(r) for v, r in runs.items()}
    write_json(os.path.join(out, "learning.json"), {"root": root, "variants": res, "smooth": SMOOTH})
    write_report(os.path.join(out, "learning.md"), _learning_md(res, root), verbose)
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


def _fmt_steps(s: float | None) -> str:
    return "-" if s is None else f"{s / 1e6:.2f} M"


def _learning_md(res: dict, root: str) -> str:
    lines = [f"Learning efficiency (Fig. 7) from the training runs under `{root}`: tracking reward per second "
             f"of simulated time (at most 1.5), smoothed over {SMOOTH} iterations, mean over seeds and its range "
             "at the last step common to every seed.", "",
             "| variant | seeds | steps | final tracking reward (range) | steps to 90 % of it | "
             "validation success at the end |", "| --- | --- | --- | --- | --- | --- |"]
    for v, r in res.items():
        val = "-" if r["val_success_end_mean"] is None else f"{100 * r['val_success_end_mean']:.0f} %"
        lines.append(f"| {v} | {r['seeds']} | {_fmt_steps(r['steps'][-1])} | {r['final']:.3f} "
                     f"({r['final_low']:.3f}-{r['final_high']:.3f}) | {_fmt_steps(r['steps_to_90'])} | {val} |")
    return "\n".join(lines) + "\n"


def _plot(res: dict, path: str) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(7, 3.6))
    for v, r in res.items():
        x = np.array(r["steps"]) / 1e6
        (line,) = ax.plot(x, r["mean"], label=f"{v} ({r['seeds']} seeds)")
        ax.fill_between(x, r["low"], r["high"], color=line.get_color(), alpha=0.2, lw=0)
    ax.set(xlabel="environment steps (millions)", ylabel="tracking reward (per s)")
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)

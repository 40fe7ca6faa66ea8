"""A training run's files: ``curve.csv`` (one row per PPO iteration), ``curve.png``, ``config.json``."""

from __future__ import annotations

import csv
import json
import os

import numpy as np

from resloco.files import atomic_write, write_csv_rows


def write_curve(path: str, rows: list[dict]) -> None:
    write_csv_rows(path, rows)  # a resumed run may add columns: the header is their union


def read_curve(path: str) -> list[dict]:
    if not os.path.exists(path):
        return []
    with open(path) as f:
        return list(csv.DictReader(f))


def plot_curve(out: str) -> str | None:
    """curve.png beside curve.csv: mean episode return, failure rate and throughput per iteration."""
    rows = read_curve(os.path.join(out, "curve.csv"))
    if not rows:
        return None
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    steps = np.array([float(r["policy_steps"]) for r in rows]) / 1e6
    panels = [("mean_return", "mean episode return"), ("mean_episode_length", "mean episode length (ticks)"),
              ("fall_hazard", "falls per 1000 env steps"), ("level", "curriculum level"),
              ("kl", "KL per update"), ("val_success", "validation success (deterministic)"),
              ("val_table2_strict", "Table II variants survived (strict)")]
    panels = [(k, lab) for k, lab in panels if any(r.get(k, "") != "" for r in rows)]
    fig, axs = plt.subplots(len(panels), 1, figsize=(7, 2.2 * len(panels) + 0.5), sharex=True)
    for ax, (key, label) in zip(np.atleast_1d(axs), panels):
        y = np.array([float(r[key]) if r.get(key, "") != "" else np.nan for r in rows])
        ok = ~np.isnan(y)  # validation rows are sparse: join their points
        ax.plot(steps[ok], y[ok], lw=1, marker="o" if key.startswith("val_") else None, ms=3)
        ax.set_ylabel(label)
    axs[-1].set_xlabel("policy steps (millions)")
    axs[0].set_title(f"PPO for π_RF: {os.path.basename(os.path.abspath(out))}")
    fig.tight_layout()
    path = os.path.join(out, "curve.png")
    atomic_write(path, lambda tmp: fig.savefig(tmp, dpi=100, format="png"))
    plt.close(fig)
    return path


def load_config(out: str) -> dict:
    with open(os.path.join(out, "config.json")) as f:
        return json.load(f)

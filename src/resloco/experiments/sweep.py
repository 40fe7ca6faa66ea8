"""``resloco experiment sweep``: success over payload mass × position and over push impulse, per
controller, as tables and heat maps (the robot trots in place)."""

from __future__ import annotations

import os

import numpy as np

from resloco.experiments.episode import EpisodeConfig, run_episodes
from resloco.files import write_json
from resloco.sim.world import Push, WorldConfig

PAYLOAD_POSITIONS = {"front": (0.25, 0.0, 0.05), "centre": (0.0, 0.0, 0.05), "rear": (-0.25, 0.0, 0.05),
                     "left": (0.0, 0.12, 0.05), "right": (0.0, -0.12, 0.05)}
PAYLOAD_MASSES = (0.0, 1.0, 2.0, 3.0, 4.0, 5.0, 6.0, 8.0, 10.0)
PUSH_IMPULSES = (0.0, 4.0, 8.0, 12.0, 16.0, 20.0)
"""Push impulses (N s), applied over 0.1 s, laterally and sagittally."""


def sweep_experiment(out: str = "runs/sweep", controllers=("vanilla-mpc", "res-dyn"), duration: float = 10.0) -> dict:
    os.makedirs(out, exist_ok=True)
    cells = [(m, pos) for pos in PAYLOAD_POSITIONS for m in PAYLOAD_MASSES]
    pushes = [(imp, d) for d in ("lateral", "sagittal") for imp in PUSH_IMPULSES]
    result: dict = {"payload": {}, "push": {}}
    for name in controllers:
        eps = [EpisodeConfig(world=WorldConfig(payload_mass=m, payload_pos=PAYLOAD_POSITIONS[pos], payload_at=1.0),
                             cmd=(0.0, 0.0, 0.0), duration=duration) for m, pos in cells]
        rs = run_episodes(eps, controller=name, record=False, progress=True)
        result["payload"][name] = {f"{pos}:{m:g}": r["summary"]["success"] for (m, pos), r in zip(cells, rs)}
        eps = [EpisodeConfig(world=WorldConfig(pushes=(Push(2.0, (imp * 10.0, 0.0, 0.0) if d == "sagittal"
                                                           else (0.0, imp * 10.0, 0.0), 0.1),)),
                             cmd=(0.0, 0.0, 0.0), duration=4.0) for imp, d in pushes]
        rs = run_episodes(eps, controller=name, record=False, progress=True)
        result["push"][name] = {f"{d}:{imp:g}": r["summary"]["success"] for (imp, d), r in zip(pushes, rs)}
    write_json(os.path.join(out, "sweep.json"), result)
    md = _sweep_md(result, controllers)
    with open(os.path.join(out, "sweep.md"), "w") as f:
        f.write(md)
    _heatmap(result, controllers, os.path.join(out, "payload_heatmap.png"))
    print(md)
    return result


def _sweep_md(result: dict, controllers) -> str:
    lines = []
    for name in controllers:
        ok = result["payload"][name]
        lines += [f"**{name}**: payload cells survived {sum(ok.values())} / {len(ok)}", "",
                  "| position | " + " | ".join(f"{m:g} kg" for m in PAYLOAD_MASSES) + " |",
                  "| --- |" + " --- |" * len(PAYLOAD_MASSES)]
        for pos in PAYLOAD_POSITIONS:
            cells = " | ".join("ok" if ok[f"{pos}:{m:g}"] else "fall" for m in PAYLOAD_MASSES)
            lines.append(f"| {pos} | {cells} |")
        pk = result["push"][name]
        lines += ["", "| push | " + " | ".join(f"{i:g} N s" for i in PUSH_IMPULSES) + " |",
                  "| --- |" + " --- |" * len(PUSH_IMPULSES)]
        for d in ("lateral", "sagittal"):
            lines.append(f"| {d} | " + " | ".join("ok" if pk[f"{d}:{i:g}"] else "fall" for i in PUSH_IMPULSES) + " |")
        lines.append("")
    return "\n".join(lines) + "\n"


def _heatmap(result: dict, controllers, path: str) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axs = plt.subplots(1, len(controllers), figsize=(4.5 * len(controllers), 3.2), squeeze=False)
    for ax, name in zip(axs[0], controllers):
        ok = result["payload"][name]
        grid = np.array([[ok[f"{pos}:{m:g}"] for m in PAYLOAD_MASSES] for pos in PAYLOAD_POSITIONS], dtype=float)
        ax.imshow(grid, cmap="RdYlGn", vmin=0, vmax=1, aspect="auto")
        ax.set_xticks(range(len(PAYLOAD_MASSES)), [f"{m:g}" for m in PAYLOAD_MASSES])
        ax.set_yticks(range(len(PAYLOAD_POSITIONS)), list(PAYLOAD_POSITIONS))
        ax.set_xlabel("payload (kg)")
        ax.set_title(f"{name}: {int(grid.sum())}/{grid.size} survive")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)

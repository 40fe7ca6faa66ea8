"""Which of Table III's conditions a controller fails on: the 1.75M cell's episodes (the first N of
``resloco experiment ablation``'s draws, seed 3000) with one condition changed at a time.

    python benchmarks/table3_factors.py [--controllers res-all,baseline-RL] [--episodes 40] [--jobs 2] \
        > results/table3_factors/table3_factors.md

Every learned controller runs its Table III-preset run's last checkpoint (``checkpoints/learning/NAME/
seed0``, as the ablation does). Rows: Table III as it is; the ground friction at 0.8 instead of Table
I's draw; no CoM offset; a level start (no initial attitude or height offset); rough ground of 0.1 m
instead of 0.2 m; no payload; the command 1 m/s straight, or 0.5 m/s while turning 0.5 rad/s, instead of
1 m/s while turning 1 rad/s. The episodes of a row are the same for every controller, so each row is a
paired comparison too (only the controller survived / only res-all, sign test).
"""

from __future__ import annotations

import argparse
from dataclasses import replace

import numpy as np

from resloco.experiments.ablation import ablation_set, cell_text, table3_policies
from resloco.experiments.evaluate import paired_against, run_variants, variant_stats


def _world(eps, **kw):
    return [replace(e, world=replace(e.world, **kw)) for e in eps]


def factor_sets(n: int) -> dict[str, list]:
    """The rows: name -> the n episodes of the 1.75M cell with that one change."""
    base = ablation_set(1.75, n)
    return {
        "Table III (1.75M, h_env 0.2 m, 1 m/s + 1 rad/s)": base,
        "friction 0.8": _world(base, friction=0.8),
        "no CoM offset": _world(base, com_offset=(0.0, 0.0, 0.0)),
        "level start": [replace(e, init_rpy=(0.0, 0.0, 0.0), init_dz=0.0) for e in base],
        "h_env 0.1 m": [replace(e, world=replace(e.world, terrain=replace(e.world.terrain, height=0.1)))
                        for e in base],
        "no payload": _world(base, payload_mass=0.0),
        "command 1 m/s, no turn": [replace(e, cmd=(1.0, 0.0, 0.0)) for e in base],
        "command 0.5 m/s + 0.5 rad/s": [replace(e, cmd=(0.5, 0.0, 0.5)) for e in base],
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--controllers", default="res-all,baseline-RL")
    ap.add_argument("--episodes", type=int, default=40)
    ap.add_argument("--jobs", type=int, default=2)
    a = ap.parse_args()
    controllers = a.controllers.split(",")
    policies = table3_policies()
    rows = {}
    for name, eps in factor_sets(a.episodes).items():
        done = run_variants(controllers, eps, policies=policies, jobs=a.jobs, batch=max(1, -(-a.episodes // a.jobs)))
        vx = np.array([abs(e.cmd[0]) for e in eps])
        rows[name] = {c: variant_stats(done[c], vx) for c in controllers}
    paired = [c for c in controllers if c != "res-all"] if "res-all" in controllers else []
    print(f"Table III's 1.75M cell, one condition changed per row; {a.episodes} episodes (seed 3000). "
          "RMS velocity error over the successful episodes (success; strict success)"
          + ("; paired: episodes only the controller / only res-all survived, sign test p." if paired else "."))
    print()
    head = controllers + [f"{c} vs res-all" for c in paired]
    print("| condition | " + " | ".join(head) + " |")
    print("| --- " * (len(head) + 1) + "|")
    for name, stats in rows.items():
        pairs = paired_against(stats, "res-all") if paired else {}
        cells = [cell_text(stats[c]) for c in controllers]
        cells += [f"{pairs[c]['only_this']} / {pairs[c]['only_first']}, p = {pairs[c]['p_sign_test']:.3f}"
                  for c in paired]
        print(f"| {name} | " + " | ".join(cells) + " |")
    print()
    print("Policies: " + ", ".join(f"{c} `{policies.get(c, 'shipped')}`" for c in controllers) + ".")


if __name__ == "__main__":
    main()

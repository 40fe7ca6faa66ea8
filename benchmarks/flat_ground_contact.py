"""Does the ground's collision shape change what the robot feels on flat ground? The flat episodes of
the held-out eval set (seed 1000) run on MuJoCo's plane (as in the eval) and on a heightfield of the
same friction with 1 mm of rough relief: a foot on the plane makes one contact, on the heightfield
several (one per touched triangle).

    python benchmarks/flat_ground_contact.py [--controllers res-const,res-all] [--jobs 2]

A heightfield episode ends, as a success, when the trunk comes within 0.5 m of the field's edge; each
pair is compared over the same horizon, up to that time. Prints a markdown table with paired sign tests.
"""

from __future__ import annotations

import argparse
from dataclasses import replace

import numpy as np

from resloco.experiments.evaluate import eval_set, run_variants, sign_test_p
from resloco.sim.terrain import TerrainConfig


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--controllers", default="res-const,res-all")
    ap.add_argument("--jobs", type=int, default=2)
    ap.add_argument("--relief", type=float, default=0.001, help="height of the heightfield's relief (m)")
    a = ap.parse_args()
    ctls = tuple(a.controllers.split(","))
    eps = [e for e in eval_set(1000, 200, 10.0) if e.world.terrain.kind == "flat"]
    hf = [replace(e, world=replace(e.world, terrain=TerrainConfig(kind="rough", height=a.relief, seed=e.seed)))
          for e in eps]
    plane = run_variants(ctls, eps, jobs=a.jobs)
    field = run_variants(ctls, hf, jobs=a.jobs)
    print(f"The {len(eps)} flat episodes of the held-out set (seed 1000, 10 s), on MuJoCo's plane and on a "
          f"heightfield with {1000 * a.relief:g} mm of relief; outcomes over the same horizon (up to the "
          "heightfield run's exit from the field, if any).\n")
    print("| controller | plane: survived | heightfield: survived | only plane | only heightfield | p | "
          "heightfield runs that left the field |")
    print("| --- | --- | --- | --- | --- | --- | --- |")
    for c in ctls:
        ok_p, ok_h, left = [], [], 0
        for sp, sh in zip(plane[c], field[c]):
            cut = sh["left_terrain_time"] if sh["left_terrain_time"] is not None else np.inf
            left += sh["left_terrain_time"] is not None
            ok_p.append(sp["fall_time"] is None or sp["fall_time"] >= cut)
            ok_h.append(sh["fall_time"] is None)
        ok_p, ok_h = np.array(ok_p), np.array(ok_h)
        a_, b_ = int((ok_p & ~ok_h).sum()), int((ok_h & ~ok_p).sum())
        print(f"| {c} | {100 * ok_p.mean():.0f} % | {100 * ok_h.mean():.0f} % | {a_} | {b_} | "
              f"{sign_test_p(a_, b_):.3f} | {left} |")


if __name__ == "__main__":
    main()

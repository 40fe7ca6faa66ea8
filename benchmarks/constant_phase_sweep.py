"""The best constant residual footstep policy: res-all with a constant phase action (zero footholds)
on the validation episodes (seed 2000), the reference every trained π_RF must beat.

    python benchmarks/constant_phase_sweep.py [--episodes 100] [--jobs 2] > results/constant_phase_sweep.md

Phase action a (in [−1, 1]) adds a·δΦ_max per MPC tick to every leg's phase; 0 is res-dyn. Prints a
markdown table: success (strict and by the fall rule), mean RMS velocity error over the successful
episodes and over all, per speed band.
"""

from __future__ import annotations

import argparse
import os
import tempfile

from resloco.experiments.evaluate import evaluate
from resloco.residual.footstep import write_constant_policy

ACTIONS = (0.0, 0.25, 0.5, 0.75, 1.0)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--episodes", type=int, default=100)
    ap.add_argument("--seed", type=int, default=2000)
    ap.add_argument("--jobs", type=int, default=2)
    a = ap.parse_args()
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        for act in ACTIONS:
            pol = write_constant_policy(os.path.join(tmp, f"phase{act:g}.pt"), phase_action=act)
            r = evaluate(("res-all",), out=os.path.join(tmp, f"eval{act:g}"), seed=a.seed, n=a.episodes,
                         policy=pol, jobs=a.jobs, verbose=False)["res-all"]
            rows.append((act, r))
    print(f"res-all with a constant phase action and zero footholds, {a.episodes} validation episodes "
          f"(seed {a.seed}), Table I, 10 s.\n")
    print("| phase action | success, strict | success | rms_vel_error, successful | mean rms_vel_error | "
          + " | ".join(f"\\|v_x\\| {b}".replace("-inf", "+") for b in rows[0][1]["success_by_abs_vx"]) + " |")
    print("| --- " * (5 + len(rows[0][1]["success_by_abs_vx"])) + "|")
    for act, r in rows:
        bands = " | ".join("-" if v is None else f"{100 * v:.0f} %" for v in r["success_by_abs_vx"].values())
        print(f"| {act:g} | {100 * r['success_rate_strict']:.1f} % | {100 * r['success_rate']:.1f} % | "
              f"{r['rms_vel_error_success_mean']:.3f} | {r['rms_vel_error_mean']:.3f} | {bands} |")


if __name__ == "__main__":
    main()

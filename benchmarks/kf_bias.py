"""Bias of the KF's velocity estimate on flat ground, per command (README, nominal section).

Runs 6 s episodes of ``vanilla-mpc`` on the KF at fixed commands and prints the mean estimate error in the
heading frame (estimate minus truth, averaged from t = 2 s) beside the true mean velocity.
``--no-rolling`` turns off the KF's rolling-foot term, for comparison.

    python benchmarks/kf_bias.py [--no-rolling]
"""

from __future__ import annotations

import argparse
import functools

import numpy as np

from resloco.estimation import kalman
from resloco.experiments.episode import EpisodeConfig, run_episodes
from resloco.planning.footstep import yaw_rotation

COMMANDS = [(0.0, 0.0, 0.0), (0.5, 0.0, 0.0), (-0.5, 0.0, 0.0), (1.0, 0.0, 0.0), (-1.0, 0.0, 0.0),
            (0.0, 0.5, 0.0), (0.0, -0.5, 0.0)]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--no-rolling", action="store_true", help="LinearKF(foot_rolling=False)")
    args = ap.parse_args()
    if args.no_rolling:
        kalman.LinearKF.__init__ = functools.partialmethod(kalman.LinearKF.__init__, foot_rolling=False)
    res = run_episodes([EpisodeConfig(duration=6.0, cmd=c) for c in COMMANDS], "vanilla-mpc", estimator="kf")
    print("| command v_x, v_y, ω_z | estimate bias v_x, v_y, v_z (m/s) | true mean v_x, v_y (m/s) | fell |")
    print("| --- | --- | --- | --- |")
    for c, r in zip(COMMANDS, res):
        tr = r["trace"]
        sel = tr["t"] > 2.0
        v_h = np.einsum("nji,nj->ni", yaw_rotation(tr["rpy"][sel, 2]), tr["v_est"][sel])  # as the trace's v_h
        b = (v_h - tr["v_h"][sel]).mean(0)
        vt = tr["v_h"][sel].mean(0)
        print(f"| {c[0]:g}, {c[1]:g}, {c[2]:g} | {b[0]:+.3f}, {b[1]:+.3f}, {b[2]:+.3f} | {vt[0]:+.3f}, {vt[1]:+.3f} "
              f"| {r['summary']['fall_time'] is not None} |")


if __name__ == "__main__":
    main()

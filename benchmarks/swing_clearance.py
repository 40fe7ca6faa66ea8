"""Swing-foot clearance against tripping at speed: res-dyn and res-const on the validation episodes for
the swing apex height (``ControllerConfig.swing_height``) and the swing phase at which the foot starts to
move horizontally (``swing_xy_start``).

    python benchmarks/swing_clearance.py [--episodes 100] > results/swing_clearance.md

For each setting, success (fall rule, strict), success of the fast commands (|v_x| >= 1.2 m/s) forward
and backward, and the mean RMS velocity error over the slow episodes (|v_x| < 0.7 m/s) that every
setting survives (paired, so the tracking cost is not confounded by which episodes survive). One
process: the setting under test is this module's, set before each batch.
"""

from __future__ import annotations

import argparse
from dataclasses import replace

import numpy as np

import resloco.experiments.evaluate as evaluate_module
from resloco.control.controller import ControllerConfig
from resloco.experiments.evaluate import eval_set, run_variants, variant_stats

SETTINGS = ((0.08, 0.0), (0.10, 0.0), (0.08, 0.1), (0.10, 0.1), (0.12, 0.1), (0.10, 0.2))
CONTROLLERS = ("res-dyn", "res-const")
_CFG = ControllerConfig()
_run_episodes = evaluate_module.run_episodes


def _with_cfg(*a, **k):  # every episode of the batch runs the setting under test
    k.setdefault("ctrl_cfg", _CFG)
    return _run_episodes(*a, **k)


evaluate_module.run_episodes = _with_cfg


def main() -> None:
    global _CFG
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--episodes", type=int, default=100)
    ap.add_argument("--seed", type=int, default=2000)
    a = ap.parse_args()
    eps = eval_set(a.seed, a.episodes, 10.0)
    vx_signed = np.array([e.cmd[0] for e in eps])
    vx = np.abs(vx_signed)
    stats = {}
    for h, xs in SETTINGS:
        _CFG = replace(ControllerConfig(), swing_height=h, swing_xy_start=xs)
        runs = run_variants(CONTROLLERS, eps)
        stats[(h, xs)] = {c: variant_stats(runs[c], vx, vx_signed=vx_signed) for c in CONTROLLERS}
    default = (ControllerConfig().swing_height, ControllerConfig().swing_xy_start)
    print(f"res-dyn and res-const, {a.episodes} validation episodes (seed {a.seed}), Table I, 10 s, by swing "
          "apex height and the swing phase where the foot starts to move horizontally. Slow RMS: mean RMS "
          "velocity error over the episodes with |v_x| < 0.7 m/s that every setting survives.\n")
    print("| swing height (m) | xy start | controller | success (strict) | fast forward | fast backward | slow RMS |")
    print("| --- | --- | --- | --- | --- | --- | --- |")
    for c in CONTROLLERS:
        both = np.all([[s["success"] for s in st[c]["episodes"]] for st in stats.values()], axis=0) & (vx < 0.7)
        for (h, xs), st in stats.items():
            r = st[c]
            fast = r["success_fast_by_direction"]
            rms = np.mean([s["rms_vel_error"] for s, m in zip(r["episodes"], both) if m])
            tag = " (default)" if (h, xs) == default else ""
            ok = f"{100 * r['success_rate']:.0f} % ({100 * r['success_rate_strict']:.0f} %)"
            print(f"| {h:g}{tag} | {xs:g} | {c} | {ok} | {100 * fast['forward']:.0f} % | "
                  f"{100 * fast['backward']:.0f} % | {rms:.3f} ({int(both.sum())}) |")


if __name__ == "__main__":
    main()

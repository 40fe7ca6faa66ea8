"""Paired comparison of one controller across two Table III runs on the same episodes (e.g. two training
seeds of res-all): per cell, the episodes only each run survived and the sign test's p, by the lenient
and the strict rule.

    python benchmarks/paired_runs.py results/ablation_baselinerl_seed0 results/ablation_resall_seed1 res-all
"""

from __future__ import annotations

import json
import os
import sys

from resloco.experiments.evaluate import paired_against


def _cells(folder: str) -> dict:
    path = os.path.join(folder, "ablation.json")
    if not os.path.exists(path):
        raise SystemExit(f"error: {path} not found (a `resloco experiment ablation --out` folder is expected)")
    with open(path) as f:
        d = json.load(f)
    return d["cells"]


def main(argv: list[str]) -> int:
    if len(argv) != 3:
        raise SystemExit("usage: python benchmarks/paired_runs.py RUN_A RUN_B CONTROLLER")
    a, b, name = argv
    ca, cb = _cells(a), _cells(b)
    print(f"{name}: {a} (A) against {b} (B), episodes only A / only B survived (sign test p)")
    print("| M_p | success A | success B | only A / only B (p) | strict A | strict B | only A / only B (p) |")
    print("| --- | --- | --- | --- | --- | --- | --- |")
    for k in ca:
        if k not in cb or name not in ca[k]["stats"] or name not in cb[k]["stats"]:
            raise SystemExit(f"error: cell M_p = {k}M with {name!r} is not in both runs")
        sa, sb = ca[k]["stats"][name], cb[k]["stats"][name]
        if len(sa["episodes"]) != len(sb["episodes"]):
            raise SystemExit(f"error: the runs have different episode counts at M_p = {k}M")
        p = paired_against({"A": sa, "B": sb}, "B")["A"]
        print(f"| {k}M | {100 * sa['success_rate']:.0f} % | {100 * sb['success_rate']:.0f} % | "
              f"{p['only_this']} / {p['only_first']} ({p['p_sign_test']:.3g}) | "
              f"{100 * sa['success_rate_strict']:.0f} % | {100 * sb['success_rate_strict']:.0f} % | "
              f"{p['only_this_strict']} / {p['only_first_strict']} ({p['p_sign_test_strict']:.3g}) |")
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))

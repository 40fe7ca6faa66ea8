"""Probe: what daqp spends on the MPC's QPs in closed loop, split into its set-up (the LDP transform:
Cholesky of H, R⁻¹ and M = A R⁻¹) and its active-set iterations, by problem size.

    python benchmarks/qp_probe.py [--episodes 8] [--controller res-all]

Records every QP of a few seeded Table I episodes (the numpy MPC path, one qp.solve per world and
tick), then re-solves each one alone, cold and warm-started as the controller does, and reports daqp's
own setup_time and solve_time. It also times the same problems handed to daqp as LDPs, with the
transform done outside daqp where the pyramid rows' sparsity is used (2 non-zeros per row), and checks
that both give the same forces.
"""

from __future__ import annotations

import argparse
import dataclasses
import time

import numba
import numpy as np

from resloco.control import qp
from resloco.control.controller import ControllerConfig
from resloco.experiments.episode import run_episodes
from resloco.experiments.evaluate import eval_set


@numba.njit(cache=False)
def ldp_transform(H, f, A, lb, ub, lA, uA):
    """min ½xᵀHx + fᵀx, lb ≤ x ≤ ub, lA ≤ Ax ≤ uA  →  min ½‖v‖², dl ≤ M v ≤ du with x = R⁻¹(v − w):
    H = RᵀR, w = R⁻ᵀf, M = [R⁻¹; A R⁻¹] (A's rows used sparsely), d = b + M w."""
    n = H.shape[0]
    L = np.zeros((n, n))
    for j in range(n):
        s = H[j, j]
        for k in range(j):
            s -= L[j, k] * L[j, k]
        d = np.sqrt(s)
        L[j, j] = d
        for i in range(j + 1, n):
            s = H[i, j]
            for k in range(j):
                s -= L[i, k] * L[j, k]
            L[i, j] = s / d
    # Rinv = (Lᵀ)⁻¹ = (L⁻¹)ᵀ, upper triangular: invert L (lower) by forward substitution
    Li = np.zeros((n, n))
    for i in range(n):
        Li[i, i] = 1.0 / L[i, i]
        for j in range(i):
            s = 0.0
            for k in range(j, i):
                s -= L[i, k] * Li[k, j]
            Li[i, j] = s / L[i, i]
    Rinv = Li.T.copy()
    w = np.zeros(n)  # w = R⁻ᵀ f = L⁻¹ f
    for i in range(n):
        s = 0.0
        for k in range(i + 1):
            s += Li[i, k] * f[k]
        w[i] = s
    mA = A.shape[0]
    M = np.zeros((n + mA, n))
    M[:n] = Rinv
    for r in range(mA):
        for c in range(n):
            a = A[r, c]
            if a != 0.0:
                for k in range(c, n):
                    M[n + r, k] += a * Rinv[c, k]
    Mw = M @ w
    lo = np.concatenate((lb, lA))
    hi = np.concatenate((ub, uA))
    du = np.where(hi >= 1e20, 1e30, hi + Mw)
    dl = np.where(lo <= -1e20, -1e30, lo + Mw)
    return M, du, dl, Rinv, w


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--episodes", type=int, default=8)
    ap.add_argument("--controller", default="res-all")
    ap.add_argument("--duration", type=float, default=4.0)
    ap.add_argument("--max-problems", type=int, default=3000)
    a = ap.parse_args()
    import daqp

    rec = []
    solve0 = qp.solve

    def recording(solver, H, f, A, lb, ub, lA, uA, warm=None):
        out = solve0(solver, H, f, A, lb, ub, lA, uA, warm)
        rec.append((H.copy(), f.copy(), A, lb, ub, lA, uA, None if warm is None else warm.copy()))
        return out

    qp.solve = recording
    cfg = ControllerConfig()
    cfg = dataclasses.replace(cfg, mpc=dataclasses.replace(cfg.mpc, compiled=False))
    eps = [dataclasses.replace(e, duration=a.duration) for e in eval_set(seed=1000, n=a.episodes)]
    run_episodes(eps, a.controller, ctrl_cfg=cfg, record=False)
    qp.solve = solve0
    rng = np.random.default_rng(0)
    if len(rec) > a.max_problems:
        rec = [rec[i] for i in sorted(rng.choice(len(rec), a.max_problems, replace=False))]
    ldp_transform(*rec[0][:7])  # compile
    rows = []
    for H, f, A, lb, ub, lA, uA, warm in rec:
        bu, bl, sense = qp._daqp_bounds(lb, ub, lA, uA)
        kw = {} if warm is None else {"dual_start": warm}
        x, _, flag, info = daqp.solve(H, f, A, bu, bl, sense, **kw)
        t = time.perf_counter()
        M, du, dl, Rinv, w = ldp_transform(H, f, A, lb, ub, lA, uA)
        t_tr = time.perf_counter() - t
        v, _, flag2, info2 = daqp.solve(None, None, M, du, dl, np.zeros(len(du), dtype=np.intc), **kw)
        x2 = Rinv @ (v - w)
        err = np.max(np.abs(x2 - x)) / max(1.0, np.max(np.abs(x)))
        rows.append((H.shape[0], info["setup_time"], info["solve_time"], info["iterations"], t_tr,
                     info2["setup_time"], info2["solve_time"], err, flag, flag2))
    r = np.array(rows, dtype=float)
    print(f"{len(r)} QPs from {a.episodes} episodes of {a.controller}, {a.duration} s each")
    print("| variables | QPs | daqp setup µs | daqp solve µs | iterations | transform µs (numba) "
          "| LDP setup µs | LDP solve µs | max rel. diff |")
    print("| --- | --- | --- | --- | --- | --- | --- | --- | --- |")
    for lo, hi in ((0, 40), (40, 70), (70, 100), (100, 200)):
        s = (r[:, 0] >= lo) & (r[:, 0] < hi)
        if s.any():
            m = r[s].mean(axis=0)
            print(f"| {lo}-{hi} | {s.sum()} | {1e6 * m[1]:.1f} | {1e6 * m[2]:.1f} | {m[3]:.1f} | {1e6 * m[4]:.1f} "
                  f"| {1e6 * m[5]:.1f} | {1e6 * m[6]:.1f} | {r[s, 7].max():.1e} |")
    m = r.mean(axis=0)
    print(f"| all | {len(r)} | {1e6 * m[1]:.1f} | {1e6 * m[2]:.1f} | {m[3]:.1f} | {1e6 * m[4]:.1f} "
          f"| {1e6 * m[5]:.1f} | {1e6 * m[6]:.1f} | {r[:, 7].max():.1e} |")


if __name__ == "__main__":
    main()

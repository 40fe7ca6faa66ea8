"""Dense QP solver adapters, called directly (no qpsolvers layer on the hot path).

Problem:  minimise ½ xᵀHx + fᵀx  s.t.  lb ≤ x ≤ ub,  lA ≤ A x ≤ uA.
``solve`` returns (x, ok, lam): ``lam`` are the multipliers of [bounds; rows] (daqp only; None otherwise),
and ``warm`` may pass a guess of them back in (daqp's ``dual_start``: the sign of each multiplier picks the
upper or lower side of an initially active constraint).
"""

from __future__ import annotations

import ctypes
import os
import sys
from contextlib import contextmanager

import numpy as np

SOLVERS = ("daqp", "proxsuite", "osqp")
INF = 1e30


def check_solver(name: str) -> str:
    if name not in SOLVERS:
        raise ValueError(f"QP solver {name!r} is not known; allowed: {', '.join(SOLVERS)}")
    return name


_DAQP_BOUNDS: dict = {}


def _daqp_bounds(lb, ub, lA, uA):
    """daqp's stacked (upper, lower, sense) for these bound arrays, cached by their identity: the MPC
    passes the same cached arrays for every problem with the same number of stance forces. An entry holds
    its four arrays, so their ids cannot be reused while it is cached."""
    key = (id(lb), id(ub), id(lA), id(uA))
    hit = _DAQP_BOUNDS.get(key)
    if hit is None:
        bu = np.concatenate([ub, uA])
        hit = (lb, ub, lA, uA, bu, np.concatenate([lb, lA]), np.zeros(bu.shape[0], dtype=np.int32))
        if len(_DAQP_BOUNDS) > 256:
            _DAQP_BOUNDS.clear()
        _DAQP_BOUNDS[key] = hit
    return hit[4], hit[5], hit[6]


def solve_daqp(H, f, A, lb, ub, lA, uA, warm=None):
    import daqp

    bu, bl, sense = _daqp_bounds(lb, ub, lA, uA)
    if warm is not None and warm.shape == bu.shape:
        x, _, flag, info = daqp.solve(H, f, A, bu, bl, sense, dual_start=warm)
    else:
        x, _, flag, info = daqp.solve(H, f, A, bu, bl, sense)
    ok = flag >= 1
    return x, ok, (np.asarray(info["lam"]) if ok else None)


def solve_proxsuite(H, f, A, lb, ub, lA, uA, warm=None):
    import proxsuite

    n = H.shape[0]
    C = np.vstack([np.eye(n), A])
    lo = np.concatenate([lb, lA])
    hi = np.concatenate([ub, uA])
    res = proxsuite.proxqp.dense.solve(
        H, f, None, None, C, np.maximum(lo, -1e20), np.minimum(hi, 1e20), eps_abs=1e-7, verbose=False
    )
    ok = res.info.status == proxsuite.proxqp.QPSolverOutput.PROXQP_SOLVED
    return np.asarray(res.x), ok, None


@contextmanager
def _c_stdout_silenced():
    """File descriptor 1 points at /dev/null inside the block, C library buffers flushed before it is
    restored. osqp 1.x prints "Polishing not needed" on every solve that ends with no active constraint,
    whatever its ``verbose`` setting (osqp/osqp#785); a comparison over hundreds of QPs would print as
    many lines. Process-wide: another thread's output in the block is dropped too."""
    sys.stdout.flush()
    libc = ctypes.CDLL(None)
    saved, devnull = os.dup(1), os.open(os.devnull, os.O_WRONLY)
    try:
        os.dup2(devnull, 1)
        yield
    finally:
        libc.fflush(None)
        os.dup2(saved, 1)
        os.close(saved)
        os.close(devnull)


def solve_osqp(H, f, A, lb, ub, lA, uA, warm=None):
    import osqp
    import scipy.sparse as sp

    n = H.shape[0]
    C = sp.csc_matrix(np.vstack([np.eye(n), A]))
    lo = np.maximum(np.concatenate([lb, lA]), -INF)
    hi = np.minimum(np.concatenate([ub, uA]), INF)
    prob = osqp.OSQP()
    prob.setup(sp.csc_matrix(np.triu(H)), f, C, lo, hi, verbose=False, eps_abs=1e-5, eps_rel=1e-5,
               polishing=True)
    with _c_stdout_silenced():
        res = prob.solve(raise_error=False)
    ok = res.info.status_val in (1, 2)
    return np.asarray(res.x), ok, None


_DISPATCH = {"daqp": solve_daqp, "proxsuite": solve_proxsuite, "osqp": solve_osqp}


def solve(name: str, H, f, A, lb, ub, lA, uA, warm=None):
    """Dispatch to the named solver. Returns (x, ok, warm-start hint or None)."""
    return _DISPATCH[name](H, f, A, lb, ub, lA, uA, warm)

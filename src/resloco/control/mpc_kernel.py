"""The per-world part of the MPC tick in compiled code: assemble each world's stance-force QP from the
batched condensing products and solve it with daqp's C solver, called directly (numba, ctypes).

:meth:`resloco.control.mpc.ConvexMPC.solve` builds, for all worlds at once in numpy, the products
P_tu = M_tᵀ Q M_u and the condensed gradient; then each world needs the entries of its Hessian that
belong to its stance variables, its constraints (friction pyramids and bounds), a warm start from the
previous multipliers, and the solve. In numpy that is a Python loop over the worlds with a daqp call
each; here it is one compiled call for all of them (``MPCConfig.compiled``). The numpy loop stays the
reference: ``tests/test_mpc.py`` checks the two against each other.

daqp's ``daqp_quadprog`` and ``daqp_dual_init_active`` are called through their C symbols in the
extension module that the ``daqp`` package ships; the structs are passed as int64 buffers laid out as
daqp's ``DAQPProblem`` and ``DAQPResult``.

With ``ldp`` (``MPCConfig.ldp``) the kernel hands daqp the problem as the least-distance problem that
daqp's set-up would build from it: with H = RᵀR (LAPACK's Cholesky and triangular inverse, from SciPy's
bundled library), x = R⁻¹(v − w) and w = R⁻ᵀf, the QP becomes min ½‖v‖² subject to the bounds and the
pyramids written in v, M v with M = [R⁻¹; A R⁻¹]. Each pyramid row of A has two non-zeros, so its row of
M is a sum of two rows of R⁻¹ instead of a dense product; daqp's own set-up forms A R⁻¹ densely with
plain loops and is most of its time on these problems (``benchmarks/qp_probe.py``). Same constraints in
the same order, so the multipliers and the warm starts are the same; the forces agree to rounding.
"""

from __future__ import annotations

import ctypes
from functools import lru_cache

import numba
import numpy as np

# the 8 of the 16 (t, u) products that can be nonzero: the rows of M_0 (B₀) and M_1 (D) are v̇ / ω̇,
# those of M_2 (A_c B₀) and M_3 (A_c D) are ṗ / φ̇, so P_tu = M_tᵀ Q M_u vanishes across the two groups
LIVE_TU = np.array([0, 1, 4, 5, 10, 11, 14, 15], dtype=np.int64)


@lru_cache(maxsize=1)
def daqp_settings() -> np.ndarray:
    """daqp's default settings, written by ``daqp_default_settings`` into a buffer larger than the struct."""
    settings = np.zeros(256, dtype=np.uint8)
    _library().daqp_default_settings(settings.ctypes.data)
    return settings


@lru_cache(maxsize=1)
def _library():
    """daqp's extension module, with the C signatures of the three functions used here."""
    import daqp

    lib = ctypes.CDLL(daqp.__file__)
    for name, nargs in (("daqp_default_settings", 1), ("daqp_quadprog", 3), ("daqp_dual_init_active", 2)):
        f = getattr(lib, name)
        f.argtypes, f.restype = [ctypes.c_void_p] * nargs, None
    return lib


def live_products(M: np.ndarray, QM: np.ndarray) -> np.ndarray:
    """The live products P_tu = M_tᵀ Q M_u of :data:`LIVE_TU`, laid out (N, 12, 12, 8) so that the eight
    terms of one Hessian entry are adjacent in memory. M, QM: (N, 4, 12, 12), QM = Q M. Each product is
    the same 12×12 matmul as in the full (N, 16, 12, 12) table, so the values are equal bit for bit."""
    N = M.shape[0]
    # M_0, M_1 have rows only in v̇ / ω̇ (6:12), M_2, M_3 only in ṗ / φ̇ (0:6): the products need those rows
    lo = np.swapaxes(M[:, 0:2, 6:12], 2, 3)[:, :, None] @ QM[:, None, 0:2, 6:12]  # (t, u) in {0, 1}²
    hi = np.swapaxes(M[:, 2:4, 0:6], 2, 3)[:, :, None] @ QM[:, None, 2:4, 0:6]  # (t, u) in {2, 3}²
    out = np.empty((N, 12, 12, 8))
    out[..., 0:4] = lo.reshape(N, 4, 12, 12).transpose(0, 2, 3, 1)
    out[..., 4:8] = hi.reshape(N, 4, 12, 12).transpose(0, 2, 3, 1)
    return out


@numba.njit(cache=False, nogil=True)
def assemble(P, f_full, S2, H, n, a0, nf, J3, L3, f_nom, w_u, mu, f_min, f_max, scratch):
    """World n's QP over its nf stance forces (variables a0 … a0 + 3nf of the batch's index arrays):
    the Hessian entries 2 Σ_tu S_tu[j, j'] P_tu[l, l'] + 2 w_u I, the gradient, the friction pyramids
    (4 rows per force) and the bounds, in daqp's layout (bounds first, then rows). P is
    :func:`live_products`' (N, 12, 12, 8) table and S2 the (H·H, 8) matching columns of 2·S. The arrays
    are views into ``scratch`` (:func:`scratch_for`), which the caller keeps alive while daqp reads
    them."""
    nv = 3 * nf
    nc = 7 * nf
    Hb, fb, Ab, bub, blb = scratch[0], scratch[1], scratch[2], scratch[3], scratch[4]
    Hq = Hb[:nv * nv].reshape((nv, nv))
    for a in range(nv):
        ja, la = J3[a0 + a], L3[a0 + a]
        for b in range(a, nv):
            jb, lb = J3[a0 + b], L3[a0 + b]
            row = ja * H + jb
            s = 0.0
            for q in range(8):
                s += S2[row, q] * P[n, la, lb, q]
            Hq[a, b] = s
            Hq[b, a] = s
    for a in range(nv):
        Hq[a, a] += 2.0 * w_u
    fq = fb[:nv]
    for a in range(nv):
        fq[a] = f_full[n, 12 * J3[a0 + a] + L3[a0 + a]] + f_nom[a0 + a]
    A = Ab[:4 * nf * nv].reshape((4 * nf, nv))
    A[:, :] = 0.0
    bu = bub[:nc]
    bl = blb[:nc]
    fxy = mu * f_max
    for i in range(nf):
        bu[3 * i] = fxy
        bu[3 * i + 1] = fxy
        bu[3 * i + 2] = f_max
        bl[3 * i] = -fxy
        bl[3 * i + 1] = -fxy
        bl[3 * i + 2] = f_min
        r = 4 * i
        A[r, 3 * i] = 1.0
        A[r, 3 * i + 2] = -mu
        A[r + 1, 3 * i] = 1.0
        A[r + 1, 3 * i + 2] = mu
        A[r + 2, 3 * i + 1] = 1.0
        A[r + 2, 3 * i + 2] = -mu
        A[r + 3, 3 * i + 1] = 1.0
        A[r + 3, 3 * i + 2] = mu
        bu[nv + r] = 0.0
        bl[nv + r] = -1e30
        bu[nv + r + 1] = 1e30
        bl[nv + r + 1] = 0.0
        bu[nv + r + 2] = 0.0
        bl[nv + r + 2] = -1e30
        bu[nv + r + 3] = 1e30
        bl[nv + r + 3] = 0.0
    return Hq, fq, A, bu, bl


@lru_cache(maxsize=1)
def _lapack() -> tuple:
    """LAPACK's ``dpotrf`` and ``dtrtri`` from SciPy's bundled library (``scipy.linalg.cython_lapack``
    exports their addresses), as ctypes functions that compiled code can call."""
    import scipy.linalg.cython_lapack as cl

    api = ctypes.pythonapi
    api.PyCapsule_GetName.restype, api.PyCapsule_GetName.argtypes = ctypes.c_char_p, [ctypes.py_object]
    api.PyCapsule_GetPointer.restype = ctypes.c_void_p
    api.PyCapsule_GetPointer.argtypes = [ctypes.py_object, ctypes.c_char_p]
    out = []
    for name, nargs in (("dpotrf", 5), ("dtrtri", 6)):
        cap = cl.__pyx_capi__[name]
        out.append(ctypes.CFUNCTYPE(None, *[ctypes.c_void_p] * nargs)(
            api.PyCapsule_GetPointer(cap, api.PyCapsule_GetName(cap))))
    return tuple(out)


def ldp_scratch_for(horizon: int) -> tuple:
    """Work arrays of the LDP form (``ldp``): M w, M, w, v, the shifted bounds (upper, lower) and
    LAPACK's arguments (the characters 'U', 'N' and three ints)."""
    nv, nc = 12 * horizon, 28 * horizon
    return (np.zeros(nc), np.zeros(nc * nv), np.zeros(nv), np.zeros(nv), np.zeros(nc), np.zeros(nc),
            np.array([ord("U"), ord("N")], dtype=np.uint8), np.zeros(3, dtype=np.int32))


def scratch_for(horizon: int) -> tuple:
    """Work arrays for :func:`assemble` and the solve, sized for every leg in stance at every stage:
    H, f, A, b_upper, b_lower (float) and sense, x, λ, warm λ (the last three float, sense int32)."""
    nv, nc = 12 * horizon, 28 * horizon
    return (np.zeros(nv * nv), np.zeros(nv), np.zeros(4 * horizon * 4 * nv), np.zeros(nc), np.zeros(nc),
            np.zeros(nc, dtype=np.int32), np.zeros(nv), np.zeros(nc), np.zeros(nc))


@lru_cache(maxsize=1)
def kernel():
    """The compiled batch solve (built on first use, so importing this module costs nothing)."""
    lib = _library()
    quadprog, dual_init = lib.daqp_quadprog, lib.daqp_dual_init_active
    potrf, trtri = _lapack()

    @numba.njit(cache=False, nogil=True)
    def to_ldp(Hq, fq, A, bu, bl, nv, nc, w, ldp_scratch):
        """The LDP of one world's QP: M = [R⁻¹; A R⁻¹] (nc, nv), w = R⁻ᵀf and the bounds on M v,
        d = b + M w (infinite ones kept). Factors Hq in place: its lower triangle is left holding
        (R⁻¹)ᵀ. Returns (M, du, dl, ok), ok False where H is not positive definite."""
        mwb, Mb, _, _, dub, dlb, chars, ints = ldp_scratch
        M = Mb[:nc * nv].reshape((nc, nv))
        mw = mwb[:nc]
        du, dl = dub[:nc], dlb[:nc]
        # column-major LAPACK sees the C lower triangle as its upper one: dpotrf('U') leaves there
        # L = Rᵀ with H = L Lᵀ, and dtrtri('U') then leaves L⁻¹ = (R⁻¹)ᵀ in its place
        ints[0], ints[1], ints[2] = nv, nv, 0
        potrf(chars.ctypes.data, ints.ctypes.data, Hq.ctypes.data, ints[1:].ctypes.data, ints[2:].ctypes.data)
        if ints[2] != 0:
            return M, du, dl, False
        trtri(chars.ctypes.data, chars[1:].ctypes.data, ints.ctypes.data, Hq.ctypes.data, ints[1:].ctypes.data,
              ints[2:].ctypes.data)
        if ints[2] != 0:
            return M, du, dl, False
        for i in range(nv):  # w = R⁻ᵀ f
            s = 0.0
            for k in range(i + 1):
                s += Hq[i, k] * fq[k]
            w[i] = s
        for i in range(nv):  # the bounds' rows: R⁻¹, and their M w
            row = M[i]
            for j in range(i):
                row[j] = 0.0
            s = 0.0
            for j in range(i, nv):
                row[j] = Hq[j, i]
                s += row[j] * w[j]
            mw[i] = s
            du[i] = 1e30 if bu[i] >= 1e20 else bu[i] + s
            dl[i] = -1e30 if bl[i] <= -1e20 else bl[i] + s
        for r in range(nc - nv):  # a pyramid row: A's non-zeros times rows of R⁻¹
            row = M[nv + r]
            row[:] = 0.0
            s = 0.0
            for c in range(nv):
                a = A[r, c]
                if a != 0.0:
                    s += a * mw[c]
                    for k in range(c, nv):
                        row[k] += a * M[c, k]
            i = nv + r
            du[i] = 1e30 if bu[i] >= 1e20 else bu[i] + s
            dl[i] = -1e30 if bl[i] <= -1e20 else bl[i] + s
        return M, du, dl, True

    @numba.njit(cache=False, nogil=True)
    def solve_batch(P, f_full, S2, H, offs, J3, L3, f_nom, first_leg, nfs, slot_idx, warm_idx,
                    w_u, mu, f_min, f_max, warm_start, lam, last_u, out, ok, settings, work_prob, work_res,
                    scratch, sense_b, x_b, lam_b, warm_b, ldp, ldp_scratch):
        N = P.shape[0]
        for n in range(N):
            nf = nfs[n]
            a0 = offs[n]
            if nf == 0:
                out[n] = 0.0
                lam[n] = 0.0
                ok[n] = True
                continue
            nv = 3 * nf
            nc = 7 * nf
            Hq, fq, A, bu, bl = assemble(P, f_full, S2, H, n, a0, nf, J3, L3, f_nom, w_u, mu, f_min, f_max,
                                         scratch)
            sense = sense_b[:nc]
            sense[:] = 0
            x = x_b[:nv]
            x[:] = 0.0
            lam_new = lam_b[:nc]
            lam_new[:] = 0.0
            w0 = 7 * a0 // 3
            p32 = work_prob.view(np.int32)
            work_res[:] = 0
            work_res[1] = lam_new.ctypes.data
            factored = True
            w, v = ldp_scratch[2][:nv], ldp_scratch[3][:nv]
            if ldp:  # min ½‖v‖², dl ≤ M v ≤ du: every constraint a general row, no H, no f
                M, du, dl, factored = to_ldp(Hq, fq, A, bu, bl, nv, nc, w, ldp_scratch)
                v[:] = 0.0
                p32[0], p32[1], p32[2] = nv, nc, 0
                work_prob[2] = 0
                work_prob[3] = 0
                work_prob[4] = M.ctypes.data
                work_prob[5] = du.ctypes.data
                work_prob[6] = dl.ctypes.data
                work_res[0] = v.ctypes.data
            else:
                p32[0], p32[1], p32[2] = nv, nc, nv
                work_prob[2] = Hq.ctypes.data
                work_prob[3] = fq.ctypes.data
                work_prob[4] = A.ctypes.data
                work_prob[5] = bu.ctypes.data
                work_prob[6] = bl.ctypes.data
                work_res[0] = x.ctypes.data
            work_prob[7] = sense.ctypes.data
            work_prob[8] = 0
            p32[18], p32[19] = 0, 0
            if not factored:
                ok[n] = False
                lam[n] = 0.0
                out[n] = last_u[n]
                continue
            if warm_start:
                shifted = warm_b[:nc]
                anyw = False
                for c in range(nc):
                    shifted[c] = lam[n, warm_idx[w0 + c]]
                    if shifted[c] != 0.0:
                        anyw = True
                if anyw:
                    dual_init(work_prob.ctypes.data, shifted.ctypes.data)
            quadprog(work_res.ctypes.data, work_prob.ctypes.data, settings.ctypes.data)
            if ldp:  # x = R⁻¹(v − w), R⁻¹'s row i being Hq's column i from the diagonal down
                for i in range(nv):
                    s = 0.0
                    for j in range(i, nv):
                        s += Hq[j, i] * (v[j] - w[j])
                    x[i] = s
            flag = work_res.view(np.int32)[8]
            good = flag >= 1
            for a in range(nv):
                if not np.isfinite(x[a]):
                    good = False
            ok[n] = good
            if not good:
                lam[n] = 0.0
                out[n] = last_u[n]
                continue
            if warm_start:
                lam[n] = 0.0
                for c in range(nc):
                    lam[n, slot_idx[w0 + c]] = lam_new[c]
            for k in range(4):
                out[n, k, 0] = 0.0
                out[n, k, 1] = 0.0
                out[n, k, 2] = 0.0
            i0 = offs[n] // 3
            for q in range(nf):
                leg = first_leg[i0 + q]
                if leg >= 0:
                    out[n, leg, 0] = x[3 * q]
                    out[n, leg, 1] = x[3 * q + 1]
                    out[n, leg, 2] = x[3 * q + 2]

    return solve_batch

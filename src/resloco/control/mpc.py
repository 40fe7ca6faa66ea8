"""Convex single-rigid-body MPC (Di Carlo et al. 2018) with an additive residual term.

Discrete model (forward Euler, step dt, horizon H) for env n:
    x_{k+1} = A x_k + dt·B_k u_k + dt·(g + f̂_res),      A = I + dt·A_c,   A_c² = 0  ⇒  A^m = I + m·dt·A_c

f̂_res ∈ R¹² is held constant over the horizon (paper III.D). Swing-leg forces are eliminated: only the
stance legs of each step are decision variables. Condensing X = X_free + G U gives the dense QP

    min ½ Uᵀ [2(GᵀQ̄G + R̄)] U + [2 GᵀQ̄ (X_free − X_ref)]ᵀ U
    s.t. |f_x|, |f_y| ≤ μ f_z (pyramid, 4 rows per force), f_min ≤ f_z ≤ f_max.

Cost: Σ_k (x_k − x*_k)ᵀ diag(w_p, w_φ, w_v, w_ω) (x_k − x*_k) + w_u ‖u_k − ū_k‖², with ū_k the
gravity-compensating share m·g/n_k on each of the n_k stance feet (a refinement of the paper's w_u‖u‖²:
with w_u‖u‖² the optimum lets the body sag by the force it saves, 5-17 % of m·g here).
"""

from __future__ import annotations

import time
from collections import OrderedDict, deque
from dataclasses import dataclass, field

import numpy as np

from resloco.control import qp
from resloco.control.mpc_kernel import LIVE_TU, daqp_settings, kernel, ldp_scratch_for, live_products, scratch_for
from resloco.geometry import GRAVITY, GRAVITY_W, euler_rate_map, rotation_from_rpy, skew


@dataclass(frozen=True)
class MPCConfig:
    horizon: int = 10
    """Number of prediction steps N."""
    dt: float = 0.01
    """Prediction step (s); the MPC also runs at 1/dt (100 Hz)."""
    w_p: float = 10.0
    """Weight on CoM position error (scaled per axis by ``axis_p``)."""
    w_phi: float = 10.0
    """Weight on Euler-angle error (scaled per axis by ``axis_phi``)."""
    w_v: float = 0.3
    """Weight on CoM velocity error."""
    w_omega: float = 0.3
    """Weight on body angular-velocity error."""
    w_u: float = 1e-5
    """Weight on the ground forces."""
    axis_p: tuple[float, float, float] = (1.0, 1.0, 5.0)
    axis_phi: tuple[float, float, float] = (0.5, 0.5, 1.0)
    axis_v: tuple[float, float, float] = (1.0, 1.0, 1.0)
    axis_omega: tuple[float, float, float] = (0.3, 0.3, 1.0)
    mu: float = 0.3
    """Friction coefficient of the pyramid (the controller's belief, not the simulator's). A pyramid
    |f_x|, |f_y| ≤ μ f_z lets the tangential force reach √2·μ f_z, so with 0.3 it stays within 0.42 f_z,
    about the cone of Table I's lowest ground friction, 0.4."""
    f_min: float = 0.0
    """Lower bound on a stance foot's normal force (N)."""
    f_max: float = 150.0
    """Upper bound on a stance foot's normal force (N)."""
    solver: str = "daqp"
    """QP solver: daqp (default, dual active set, warm-started), proxsuite or osqp."""
    warm_start: bool = True
    """Start daqp from the previous solution's multipliers, shifted by one stage (the horizon recedes by
    exactly one step per call), so a changed contact pattern still gets a warm start."""
    compiled: bool = True
    """Assemble and solve every world's QP in one compiled call (:mod:`resloco.control.mpc_kernel`,
    daqp's C solver called directly) instead of the Python loop over worlds. The same problems and
    solver: forces equal to the loop's to rounding (``tests/test_mpc.py``). daqp only: the other solvers
    always run the loop, which also stays the reference (False)."""
    ldp: bool = False
    """With ``compiled``: hand daqp each QP as the least-distance problem its set-up would build, with
    the factorisation done by LAPACK and the friction pyramids' sparsity used
    (:mod:`resloco.control.mpc_kernel`). The same problems, constraints and warm starts; the forces
    equal to rounding (``tests/test_mpc.py``), so closed-loop episodes are not bit-identical to the
    default's."""

    def __post_init__(self):
        qp.check_solver(self.solver)
        for name in ("w_p", "w_phi", "w_v", "w_omega", "w_u"):
            if getattr(self, name) < 0:
                raise ValueError(f"MPC weight {name}={getattr(self, name)} must be >= 0")
        if self.mu <= 0:
            raise ValueError(f"MPC friction coefficient mu={self.mu} must be > 0")
        if not 0 <= self.f_min < self.f_max:
            raise ValueError(f"need 0 <= f_min < f_max, got f_min={self.f_min}, f_max={self.f_max}")

    def state_weights(self) -> np.ndarray:
        return np.concatenate([
            self.w_p * np.asarray(self.axis_p), self.w_phi * np.asarray(self.axis_phi),
            self.w_v * np.asarray(self.axis_v), self.w_omega * np.asarray(self.axis_omega),
        ])


@dataclass
class MPCStats:
    """Solve counts, and the per-QP build / solve times of the most recent ``keep`` solves (bounded, so
    long training runs do not accumulate them)."""

    solves: int = 0
    failures: int = 0
    call_s: float = 0.0
    """Total wall time inside :meth:`ConvexMPC.solve` (s), build and solver together."""
    solver_s: float = 0.0
    """Total wall time inside the QP solver calls (s)."""
    keep: int = 200_000
    build_s: deque = field(default_factory=deque)
    solve_s: deque = field(default_factory=deque)

    def record(self, build: float, solve: float, count: int = 1) -> None:
        """``count`` solves that took ``build`` and ``solve`` seconds each."""
        self.solves += count
        self.build_s.extend((build,) * count)
        self.solve_s.extend((solve,) * count)
        while len(self.build_s) > self.keep:
            self.build_s.popleft()
            self.solve_s.popleft()


class ConvexMPC:
    """Batched condensed MPC; one QP per env per call."""

    PATTERN_CACHE = 128
    """Contact patterns whose index sets and Hessian tables are kept (LRU)."""

    def __init__(self, num_envs: int, mass: float, inertia_b: np.ndarray, cfg: MPCConfig = MPCConfig()):
        self.cfg = cfg
        self.num_envs = num_envs
        self.mass = mass
        self.inertia_inv = np.linalg.inv(inertia_b)
        H = cfg.horizon
        self.Q = np.tile(cfg.state_weights(), (num_envs, 1))
        """Per env, the diagonal state weight of every horizon step (N, 12): ``cfg.state_weights()``
        unless :meth:`set_weights` changed it."""
        k = np.arange(H)
        lag = (k[:, None] - k[None, :]).astype(float)  # (H, H): row k (x_{k+1}), column j (u_j)
        self.a = cfg.dt * (lag >= 0)
        self.b = cfg.dt**2 * np.maximum(lag, 0.0)
        # G[k, j] = Σ_t C_t[k, j] M_t with C = [a, a·j, b, b·j] and M = [B₀, D, A_c B₀, A_c D], where
        # B_j = B₀ + j·D carries the lever arms about the CoM predicted at step j (see input_matrices)
        j = k[None, :].astype(float)
        C = np.stack([self.a, self.a * j, self.b, self.b * j])
        self.C = C
        self.Ct = np.ascontiguousarray(np.swapaxes(C, 1, 2))
        self.S = np.einsum("tkj,ukl->tujl", C, C).reshape(16, H, H)  # S[t,u] = C_tᵀ C_u
        # 2·S as a (H·H, 16) matrix: the full Hessian over all (stage, leg, xyz) is one matmul per env,
        # 2 Σ_t S_t ⊗ P_t = (S2 @ P.reshape(16, 144)) laid out as (j, j', 12, 12)
        self.S2 = np.ascontiguousarray(2.0 * self.S.reshape(16, H * H).T)
        self.S2_live = np.ascontiguousarray(self.S2[:, LIVE_TU])  # the columns the compiled tick reads
        self.last_u = np.zeros((num_envs, 4, 3))
        self.last_u[..., 2] = mass * GRAVITY / 4
        # multipliers of the last solution on the full (stage, leg, [3 bounds, 4 pyramid rows]) grid
        self._lam = np.zeros((num_envs, H * 4, 7))
        self._cons_cache: dict = {}
        self._pattern_cache: OrderedDict = OrderedDict()
        self._work = None
        self.stats = MPCStats()

    def set_weights(self, weights, mask: np.ndarray | None = None) -> None:
        """Cost weights (w_p, w_φ, w_v, w_ω) for the selected envs (all if ``mask`` is None), one row per
        selected env or one row for all; the per-axis factors of ``cfg`` stay. Shape: (n, 4) or (4,)."""
        from dataclasses import replace

        idx = np.arange(self.num_envs) if mask is None else np.flatnonzero(mask)
        w = np.broadcast_to(np.asarray(weights, dtype=float), (len(idx), 4))
        for i, (wp, wphi, wv, wom) in zip(idx, w):
            self.Q[i] = replace(self.cfg, w_p=float(wp), w_phi=float(wphi), w_v=float(wv),
                                w_omega=float(wom)).state_weights()

    def reset(self, mask: np.ndarray | None = None) -> None:
        idx = np.arange(self.num_envs) if mask is None else np.flatnonzero(mask)
        self._lam[idx] = 0.0
        for i in idx:
            self.last_u[i] = 0.0
            self.last_u[i, :, 2] = self.mass * GRAVITY / 4

    def _pattern(self, key: bytes, contact: np.ndarray):
        """Everything that depends only on the contact pattern (H, 4), cached: index sets of the stance
        variables, the gather index of their Hessian block, the constraints."""
        cache = self._pattern_cache
        if key in cache:
            cache.move_to_end(key)
            return cache[key]
        js, ls = np.nonzero(contact)
        nf = js.size
        if nf == 0:
            cache[key] = None
            return None
        J3 = np.repeat(js, 3)
        L3 = (3 * ls[:, None] + np.arange(3)).ravel()
        # gather index of the stance block of the full Hessian in its (j, j', 12, 12) layout
        H = self.cfg.horizon
        gather = (J3[:, None] * H + J3[None, :]) * 144 + L3[:, None] * 12 + L3[None, :]
        first = np.flatnonzero(js == 0)
        # regularise towards the gravity-compensating share, m·g / (#stance legs), not towards 0
        counts = contact.sum(axis=1)[js]
        u_nom = np.zeros((nf, 3))
        u_nom[:, 2] = self.mass * GRAVITY / counts
        f_nom = -2.0 * self.cfg.w_u * u_nom.ravel()
        # multiplier slots (stage·4 + leg) of the stance triples, and where each reads its warm start:
        # stage j now is stage j + 1 of the previous call; the new last stage repeats the old last one
        slot = js * 4 + ls
        warm_src = np.minimum(js + 1, H - 1) * 4 + ls
        # the same as flat indices into a (H·4, 7) multiplier row, in daqp's order [bounds; rows]: one
        # gather reads the warm start, one scatter stores the new multipliers
        warm_idx = np.concatenate([(7 * warm_src[:, None] + np.arange(3)).ravel(),
                                   (7 * warm_src[:, None] + 3 + np.arange(4)).ravel()])
        slot_idx = np.concatenate([(7 * slot[:, None] + np.arange(3)).ravel(),
                                   (7 * slot[:, None] + 3 + np.arange(4)).ravel()])
        leg0 = np.where(js == 0, ls, -1)  # the leg of each stance force at the first stage, else -1
        pat = (nf, first, ls[first], gather, 12 * J3 + L3, f_nom, self._constraints(nf), slot_idx, warm_idx,
               J3, L3, leg0)
        cache[key] = pat
        if len(cache) > self.PATTERN_CACHE:  # phase residuals make many patterns: keep the recent ones
            cache.popitem(last=False)
        return pat

    def _solve_compiled(self, P, f_full, contact, t0: float) -> np.ndarray:
        """The per-world QPs of :meth:`solve` assembled and solved in one compiled call (``cfg.compiled``)."""

        cfg, N = self.cfg, P.shape[0]
        pats = [self._pattern(contact[n].tobytes(), contact[n]) for n in range(N)]
        nfs = np.array([0 if p is None else p[0] for p in pats], dtype=np.int64)
        offs = np.zeros(N + 1, dtype=np.int64)
        offs[1:] = np.cumsum(3 * nfs)
        live = [p for p in pats if p is not None]

        def cat(i, dtype):
            return np.concatenate([p[i] for p in live]).astype(dtype, copy=False) if live else np.zeros(0, dtype)

        J3, L3, f_nom, leg0 = cat(9, np.int64), cat(10, np.int64), cat(5, float), cat(11, np.int64)
        slot_idx, warm_idx = cat(7, np.int64), cat(8, np.int64)
        out = self.last_u.copy()
        ok = np.ones(N, dtype=bool)
        lam = self._lam.reshape(N, -1)
        t1 = time.perf_counter()
        if self._work is None:  # daqp's problem and result structs, and the QP's arrays (kept alive here)
            sc = scratch_for(cfg.horizon)
            self._work = (np.zeros(16, dtype=np.int64), np.zeros(16, dtype=np.int64), sc[:5], *sc[5:],
                          cfg.ldp, ldp_scratch_for(cfg.horizon))
        kernel()(P, f_full, self.S2_live, cfg.horizon, offs, J3, L3, f_nom, leg0, nfs, slot_idx,
                 warm_idx, cfg.w_u, cfg.mu, cfg.f_min, cfg.f_max, cfg.warm_start, lam, self.last_u, out, ok,
                 daqp_settings(), *self._work)
        t2 = time.perf_counter()
        self.stats.failures += int((~ok).sum())
        self.stats.solver_s += t2 - t1
        self.stats.record((t1 - t0) / N, (t2 - t1) / N, count=N)
        self.last_u = out
        self.stats.call_s += t2 - t0
        return out

    def _constraints(self, nf: int):
        """Pyramid rows and bounds for nf force triples (cached by count)."""
        if nf not in self._cons_cache:
            mu, c = self.cfg.mu, self.cfg
            leg = np.array([[1, 0, -mu], [1, 0, mu], [0, 1, -mu], [0, 1, mu]], dtype=float)
            A = np.kron(np.eye(nf), leg)
            uA = np.tile([0.0, qp.INF, 0.0, qp.INF], nf)
            lA = np.tile([-qp.INF, 0.0, -qp.INF, 0.0], nf)
            fxy = mu * c.f_max
            ub = np.tile([fxy, fxy, c.f_max], nf)
            lb = np.tile([-fxy, -fxy, c.f_min], nf)
            self._cons_cache[nf] = (A, lb, ub, lA, uA)
        return self._cons_cache[nf]

    def input_matrices(self, x0: np.ndarray, feet_w: np.ndarray, v_ref_w: np.ndarray):
        """Input matrices for all four legs. x0 (N, 12); feet_w (N, 4, 3); v_ref_w (N, 3).

        The lever arms are taken about the CoM predicted along the reference, r_j = p_f − (p₀ + j·dt·v*),
        so B_j = B₀ + j·D with D = −dt·[0; I⁻¹Rᵀ[v*]×] (the same block for every leg).
        Returns M (N, 4, 12, 12) = [B₀, D, A_c B₀, A_c D] and M(φ₀) (N, 3, 3); the columns of each
        matrix are (leg, xyz) in leg order."""
        N = x0.shape[0]
        R = rotation_from_rpy(x0[:, 3:6])
        r = feet_w - x0[:, None, 0:3]  # (N, 4, 3)
        # ω̇_b = I⁻¹ Rᵀ (r × u) = I⁻¹ Rᵀ [r]× u
        IR = self.inertia_inv @ np.swapaxes(R, 1, 2)  # (N, 3, 3)
        M = np.zeros((N, 4, 12, 4, 3))
        M[:, 0, 6:9] = (np.eye(3) / self.mass)[None, :, None, :]
        M[:, 0, 9:12] = np.matmul(IR[:, None], skew(r)).transpose(0, 2, 1, 3)
        M[:, 1, 9:12] = (-self.cfg.dt * IR @ skew(v_ref_w))[:, :, None, :]
        Mphi = euler_rate_map(x0[:, 3:6])
        M[:, 2:4, 0:3] = M[:, 0:2, 6:9]  # A_c maps v̇ rows to ṗ rows and ω̇ rows (via M(φ)) to φ̇ rows
        M = M.reshape(N, 4, 12, 12)
        M[:, 2:4, 3:6] = np.matmul(Mphi[:, None], M[:, 0:2, 9:12])
        return M, Mphi

    def free_response(self, x0: np.ndarray, Mphi: np.ndarray, f_res: np.ndarray) -> np.ndarray:
        """X_free (N, H, 12): the state trajectory with u = 0 (gravity and residual only)."""
        dt, H = self.cfg.dt, self.cfg.horizon

        def Ac(v):
            out = np.zeros_like(v)
            out[..., 0:3] = v[..., 6:9]
            out[..., 3:6] = np.einsum("nij,nj->ni", Mphi, v[..., 9:12])
            return out

        d = dt * (np.concatenate([np.zeros(6), GRAVITY_W, np.zeros(3)])[None] + f_res)  # (N, 12)
        m = np.arange(1, H + 1)[None, :, None]  # step k+1 = 1..H
        # A^m x0 = x0 + m dt Ac x0;  Σ_{j<m} A^j d = m d + dt Ac d · m(m-1)/2
        return x0[:, None] + m * dt * Ac(x0)[:, None] + m * d[:, None] + (m * (m - 1) / 2) * dt * Ac(d)[:, None]

    def solve(self, x0, x_ref, feet_w, contact, f_res=None) -> np.ndarray:
        """Solve all envs. x0 (N,12); x_ref (N,H,12); feet_w (N,4,3) lever points (stance feet, planned
        footholds of legs that touch down inside the horizon); contact (N,H,4) bool; f_res (N,12) or
        None. Returns the first-step forces u_0, shape (N, 4, 3), world frame.

        Condensing uses the structure G[k, j] = a_kj·B_j + b_kj·A_c B_j with a_kj = dt·[j ≤ k],
        b_kj = dt²·max(k − j, 0) and B_j = B₀ + j·D, so GᵀQ̄G is assembled from sixteen 12×12 products
        per env and sixteen constant H×H tables instead of forming G.
        """
        cfg, H = self.cfg, self.cfg.horizon
        N = x0.shape[0]
        t0 = time.perf_counter()
        f_res = np.zeros((N, 12)) if f_res is None else f_res
        M, Mphi = self.input_matrices(x0, feet_w, x_ref[:, 0, 6:9])
        e = self.free_response(x0, Mphi, f_res) - x_ref  # (N, H, 12)
        QM = self.Q[:, None, :, None] * M  # (N, 4, 12, 12)
        E = np.matmul(self.Ct[None], e[:, None])  # (N, 4, H, 12): E_t = C_tᵀ e
        f_full = 2.0 * np.matmul(E, QM).sum(axis=1)
        f_full = f_full.reshape(N, 12 * H)
        if cfg.compiled and cfg.solver == "daqp":
            return self._solve_compiled(live_products(M, QM), f_full, contact, t0)
        P = np.matmul(np.swapaxes(M, 2, 3)[:, :, None], QM[:, None]).reshape(N, 16, 12, 12)  # M_tᵀ Q M_u
        HF = np.matmul(self.S2[None], P.reshape(N, 16, 144))  # (N, H·H, 144)
        build_s = (time.perf_counter() - t0) / N
        out = self.last_u.copy()
        for n in range(N):
            t1 = time.perf_counter()
            key = contact[n].tobytes()
            pat = self._pattern(key, contact[n])
            if pat is None:
                out[n] = 0.0
                self._lam[n] = 0.0
                continue
            nf, first_rows, first_legs, gather, fidx, f_nom, cons, slot_idx, warm_idx = pat[:9]
            Hqp = HF[n].ravel()[gather]
            Hqp.flat[:: 3 * nf + 1] += 2.0 * cfg.w_u
            fqp = f_full[n, fidx] + f_nom
            A, lb, ub, lA, uA = cons
            warm = None
            if cfg.warm_start:
                shifted = self._lam[n].ravel()[warm_idx]  # [3 bounds per force; 4 pyramid rows per force]
                if shifted.any():
                    warm = shifted
            t2 = time.perf_counter()
            u, ok, lam_new = qp.solve(cfg.solver, Hqp, fqp, A, lb, ub, lA, uA, warm)
            t3 = time.perf_counter()
            self.stats.solver_s += t3 - t2
            self.stats.record(build_s + (t2 - t1), t3 - t2)
            if not ok or not np.all(np.isfinite(u)):
                self.stats.failures += 1
                self._lam[n] = 0.0
                continue  # keep last good forces
            if cfg.warm_start:
                lam = self._lam[n]
                lam[:] = 0.0
                if lam_new is not None:
                    lam.ravel()[slot_idx] = lam_new
            u0 = np.zeros((4, 3))
            u0[first_legs] = u.reshape(nf, 3)[first_rows]
            out[n] = u0
        self.last_u = out
        self.stats.call_s += time.perf_counter() - t0
        return out

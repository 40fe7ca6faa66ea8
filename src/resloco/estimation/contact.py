"""Batched generalized-momentum contact detector (foot force estimation from joint torques).

Per leg (3 joints) the observer ``r = K (p(t) - p(0) - int(tau + C^T qd - g(q) + r) dt)`` with ``p = M(q) qd``
converges (first order, time constant 1/K) to the external joint torque ``tau_ext = J^T f``; the foot force is
``f_b = J^-T r`` (force of the ground on the foot, trunk frame; standing gives ``+z`` after ``R_wb``).

Leg model: the three links of each leg (hip, thigh, calf; masses, CoMs, inertias, armature and damping read
from the Go1 MJCF) in a fixed-base approximation, i.e. the trunk is treated as not rotating. The joint-space
block of the floating-base mass matrix is exactly this fixed-base ``M(q)`` and the fixed-base gravity torques
are exact too (both checked against MuJoCo in the tests); what is neglected is the trunk's angular
velocity/acceleration (and, unless ``acc_b`` is given, its linear acceleration), which for the light Go1 leg
(1.9 kg) costs < ~1 N m during trotting, against stance torques of 5-15 N m. ``C^T qd`` uses the exact
Lagrangian identity ``C^T qd = dT/dq`` with ``T = qd^T M(q) qd / 2``.

Implementation: every link Jacobian row of a leg (in the hip frame rotated by q0) is linear in the features
``phi = (1, sin q1, cos q1, sin(q1+q2), cos(q1+q2))``, so ``M``, ``dT/dq``, the gravity torques and the foot
Jacobian's cofactors are small constant matrices times products of ``phi``. They are fitted once (least
squares, exact to 1e-10) from an explicit link-by-link model, and each step is a handful of GEMMs over
(leg, env). A MuJoCo fixed-base copy would need one ``mj_forward`` per leg and env per step (a Python loop),
far too slow for 100 envs at 1 kHz. Unmodelled: joint friction loss (0.2 N m in the MJCF, ~1 N at the foot).
"""

from __future__ import annotations

from functools import lru_cache

import numpy as np

from resloco.geometry import GRAVITY
from resloco.robots import go1

_CALF_DROP = np.array([0.0, 0.0, -go1.THIGH_LENGTH])  # calf joint in the thigh frame


@lru_cache(maxsize=1)
def _leg_params() -> dict:
    """Per-leg link parameters from the MJCF. Links: hip, thigh, calf (body frames = joint frames)."""
    import mujoco

    m = mujoco.MjModel.from_xml_path(go1.mjcf_path())
    mass, com, lt = np.zeros((4, 3)), np.zeros((4, 3, 3)), np.zeros((4, 3, 3, 3))
    thigh_pos = np.zeros((4, 3))
    for i, leg in enumerate(go1.LEG_ORDER):
        for k, link in enumerate(("hip", "thigh", "calf")):
            b = m.body(f"{leg}_{link}")
            assert np.allclose(b.quat, [1, 0, 0, 0]), "leg bodies must be unrotated"
            rot = np.zeros(9)
            mujoco.mju_quat2Mat(rot, m.body_iquat[b.id])
            rot = rot.reshape(3, 3)
            inertia = rot @ np.diag(m.body_inertia[b.id]) @ rot.T
            mass[i, k], com[i, k] = m.body_mass[b.id], m.body_ipos[b.id]
            lt[i, k] = np.linalg.cholesky(inertia).T  # w^T I w = |L^T w|^2
        thigh_pos[i] = m.body(f"{leg}_thigh").pos
        assert np.allclose(m.body(f"{leg}_calf").pos, _CALF_DROP)
    dof = np.array([m.joint(j).dofadr[0] for j in go1.JOINT_NAMES])
    return dict(
        mass=mass,
        com=com,
        lt=lt,
        thigh_pos=thigh_pos,
        armature=m.dof_armature[dof].reshape(4, 3),
        damping=m.dof_damping[dof].reshape(4, 3),
    )


def _roty(s, c, v):
    """Ry(theta) v for per-leg constant vectors v (4, 3); s, c: (K, 4). Returns (K, 4, 3)."""
    return np.stack(
        [c * v[:, 0] + s * v[:, 2], np.broadcast_to(v[:, 1], s.shape), c * v[:, 2] - s * v[:, 0]], -1
    )


def _xcross(r):
    """x_hat x r. r: (..., 3)."""
    return np.stack([np.zeros_like(r[..., 0]), -r[..., 2], r[..., 1]], -1)


def _ycross(r):
    """y_hat x r. r: (..., 3)."""
    return np.stack([r[..., 2], np.zeros_like(r[..., 0]), -r[..., 0]], -1)


_I2, _J2 = np.triu_indices(5)  # 15 products phi_f phi_g, f <= g
_I3, _J3 = np.triu_indices(3)  # 6 products qd_i qd_j, i <= j
_SYM3 = np.array([[0, 1, 2], [1, 3, 4], [2, 4, 5]])  # 3x3 symmetric <- 6 unique entries


def _features(q1, q12):
    """phi = (1, sin q1, cos q1, sin q12, cos q12) and its derivatives wrt q1, q2. Shapes: (..., 5)."""
    z, one = np.zeros_like(q1), np.ones_like(q1)
    s1, c1, s12, c12 = np.sin(q1), np.cos(q1), np.sin(q12), np.cos(q12)
    phi = np.stack([one, s1, c1, s12, c12], -1)
    return phi, np.stack([z, c1, -s1, c12, -s12], -1), np.stack([z, z, z, c12, -s12], -1)


def _reference_rows(q1: np.ndarray, q2: np.ndarray) -> np.ndarray:
    """Leg "Jacobian rows" in the hip frame h (rotated by q0), for K samples of (q1, q2) of all legs.

    Rows 0-8: sqrt(m_k) J_v of the link CoMs (hip, thigh, calf); rows 9-17: L_k^T J_w in link axes
    (I_k = L_k L_k^T), so M = G^T G and T = |G qd|^2 / 2; rows 18-20: foot Jacobian. q1, q2: (K, 4).
    Returns Shape: (K, 4, 21, 3). Every entry is linear in ``_features`` (used to fit a constant basis)."""
    p = _leg_params()
    sm, lt, com, d = np.sqrt(p["mass"]), p["lt"], p["com"], p["thigh_pos"]
    s1, c1, s12, c12 = np.sin(q1), np.cos(q1), np.sin(q1 + q2), np.cos(q1 + q2)
    at, ac = _roty(s1, c1, com[:, 1]), _roty(s12, c12, com[:, 2])  # CoM - joint, thigh / calf
    o2 = d + np.stack([-go1.THIGH_LENGTH * s1, np.zeros_like(s1), -go1.THIGH_LENGTH * c1], -1)
    G = np.zeros(q1.shape + (21, 3))
    G[..., 0:3, 0] = sm[:, 0, None] * _xcross(com[:, 0])
    G[..., 3:6, 0] = sm[:, 1, None] * _xcross(d + at)
    G[..., 3:6, 1] = sm[:, 1, None] * _ycross(at)
    G[..., 6:9, 0] = sm[:, 2, None] * _xcross(o2 + ac)
    G[..., 6:9, 1] = sm[:, 2, None] * _ycross(o2 + ac - d)
    G[..., 6:9, 2] = sm[:, 2, None] * _ycross(ac)
    G[..., 9:12, 0] = lt[:, 0, :, 0]  # hip spins about x
    G[..., 12:15, 0] = c1[..., None] * lt[:, 1, :, 0] + s1[..., None] * lt[:, 1, :, 2]  # Ry(q1)^T x_hat
    G[..., 12:15, 1] = lt[:, 1, :, 1]
    G[..., 15:18, 0] = c12[..., None] * lt[:, 2, :, 0] + s12[..., None] * lt[:, 2, :, 2]
    G[..., 15:18, 1] = lt[:, 2, :, 1]
    G[..., 15:18, 2] = lt[:, 2, :, 1]
    q = np.stack([np.zeros_like(q1), q1, q2], -1)
    G[..., 18:21, :] = go1.foot_jacobian_b(q)  # at q0 = 0 the trunk frame is frame h
    return G


@lru_cache(maxsize=1)
def _fitted_basis(samples: int = 64) -> dict:
    """Constant matrices (per leg, shaped (4, out, features) for ``basis @ features``) fitted by least squares
    on random (q1, q2) from :func:`_reference_rows`; the fit is exact (checked)."""
    p = _leg_params()
    rng = np.random.default_rng(0)
    q1, q2 = rng.uniform(-3, 3, (samples, 4)), rng.uniform(-3, 3, (samples, 4))
    phi, d1, d2 = _features(q1, q1 + q2)
    psi = phi[..., _I2] * phi[..., _J2]  # (S, 4, 15)
    dpsi = [d[..., _I2] * phi[..., _J2] + phi[..., _I2] * d[..., _J2] for d in (d1, d2)]
    G = _reference_rows(q1, q2)
    G0, J = G[..., :18, :], G[..., 18:, :]
    M = np.swapaxes(G0, -1, -2) @ G0 + p["armature"][:, :, None] * np.eye(3)
    mjv = G0[..., :9, :].reshape(samples, 4, 3, 3, 3) * np.sqrt(p["mass"])[:, :, None, None]
    grav = -mjv.sum(2)  # (S, 4, x, joint): gravity torque_j = sum_x grav[x, j] g_h[x]
    cof = np.stack([np.cross(J[..., :, (k + 1) % 3], J[..., :, (k + 2) % 3]) for k in range(3)], -1)

    def fit(feat, target):  # per-leg least squares target ~ feat @ X; returns X^T (4, out, features)
        out = np.stack([np.linalg.lstsq(feat[:, i], target[:, i], rcond=None)[0] for i in range(4)])
        err = np.abs(np.einsum("sif,ift->sit", feat, out) - target).max()
        assert err < 1e-9 * max(1.0, np.abs(target).max()), f"basis fit failed ({err})"
        return np.ascontiguousarray(np.swapaxes(out, 1, 2))

    A = fit(psi, M.reshape(samples, 4, 9)).reshape(4, 3, 3, 15)
    A = 0.5 * (A + np.swapaxes(A, 1, 2))  # M_ij = A_ij . psi
    D = [fit(psi, dp) for dp in dpsi]  # dpsi/dq_j = D_j @ psi, (4, 15, 15)
    aq = A[:, _I3, _J3] * np.where(_I3 == _J3, 1.0, 2.0)[:, None]  # qd^T A qd = aq^T @ qq6, (4, 6, 15)
    aqd = np.concatenate([np.swapaxes(aq @ Dj, 1, 2) for Dj in D], 1)  # (4, 30, 6): rows (j, psi index)
    wg = np.stack([fit(phi, grav[..., x, :]) for x in range(3)], 1)  # (4, 3 x, 3 joints, 5)
    return dict(
        A=np.ascontiguousarray(A.reshape(4, 9, 15)),
        Aqd=np.ascontiguousarray(aqd),
        Wg=np.ascontiguousarray(wg.reshape(4, 9, 5)),
        Bc=fit(psi, cof.reshape(samples, 4, 9)),
        Bj0=fit(phi, J[..., :, 0]),
        damping=p["damping"][:, :, None],
    )


class LegDynamics:
    """Fixed-base dynamics of the four Go1 legs, batched with layout (leg, component, env) (see module doc).

    ``terms(q, qd, g_b)`` with q, qd: (4, 3, N) and trunk-frame gravity g_b: (N, 3) returns the momentum
    ``M qd`` (4, 3, N) incl. armature, ``C^T qd`` (4, 3, N), gravity torques (4, 3, N) and the foot
    Jacobian in the hip frame as cofactor matrix cof[:, x, k] (4, 3, 3, N) and determinant (4, N), and
    sin/cos of q0 (4, N)."""

    def __init__(self):
        self.__dict__.update(_fitted_basis())

    def terms(self, q: np.ndarray, qd: np.ndarray, g_b: np.ndarray):
        """See class docstring. q, qd: (4, 3, N); g_b: (N, 3)."""
        n = q.shape[-1]
        ang = q.copy()
        ang[:, 2] += q[:, 1]  # (q0, q1, q1 + q2)
        sn, cs = np.sin(ang), np.cos(ang)
        phi = np.empty((4, 5, n))
        phi[:, 0], phi[:, 1::2], phi[:, 2::2] = 1.0, sn[:, 1:], cs[:, 1:]
        psi = phi[:, _I2] * phi[:, _J2]  # (4, 15, N)
        mom = ((self.A @ psi).reshape(4, 3, 3, n) * qd[:, None]).sum(2)
        qq = qd[:, _I3] * qd[:, _J3]  # (4, 6, N)
        dT = 0.5 * ((self.Aqd @ qq).reshape(4, 2, 15, n) * psi[:, None]).sum(2)
        ctqd = np.concatenate([np.zeros((4, 1, n)), dT], 1)
        s0, c0 = sn[:, 0], cs[:, 0]
        g_h = np.empty((4, 3, n))  # Rx(q0)^T g_b
        g_h[:, 0] = g_b[:, 0]
        g_h[:, 1] = c0 * g_b[:, 1] + s0 * g_b[:, 2]
        g_h[:, 2] = c0 * g_b[:, 2] - s0 * g_b[:, 1]
        grav = ((self.Wg @ phi).reshape(4, 3, 3, n) * g_h[:, :, None]).sum(1)
        cof = (self.Bc @ psi).reshape(4, 3, 3, n)
        det = ((self.Bj0 @ phi) * cof[:, :, 0]).sum(1)
        return mom, ctqd, grav, cof, det, s0, c0


class MomentumContactDetector:
    """Batched momentum-observer contact detector.

    Args:
        num_envs: number of robots N.
        dt: update period (s).
        gain: observer gain K (1/s); the torque estimate is a first-order lag with time constant 1/K.
        threshold: world-vertical foot force (N) at which the force-based contact probability is 0.5
            (Go1 standing ~31 N per foot, trot stance ~60 N). The A/B behind 25 N against 15 N is in
            ``docs/design.md``.
        force_width: logistic width (N) of the force-based probability.
        plan_weight: weight of the planned contact in the fused probability (0 ignores the plan).
        hysteresis: contact switches on above 0.5 + hysteresis and off below 0.5 - hysteresis.
    """

    def __init__(self, num_envs: int, dt: float = 0.001, gain: float = 100.0, threshold: float = 25.0,
                 force_width: float = 4.0, plan_weight: float = 0.3, hysteresis: float = 0.1):
        self.num_envs, self.dt, self.gain = num_envs, float(dt), float(gain)
        self.threshold, self.force_width = float(threshold), float(force_width)
        self.plan_weight, self.hysteresis = float(plan_weight), float(hysteresis)
        self.dyn = LegDynamics()
        self._p0 = np.zeros((4, 3, num_envs))  # internal layout (leg, joint, env)
        self._integral = np.zeros((4, 3, num_envs))
        self._r = np.zeros((4, 3, num_envs))
        self.force_w = np.zeros((num_envs, 4, 3))
        """Estimated ground force on each foot (world frame). Shape: (N, 4, 3)."""
        self.contact_prob = np.zeros((num_envs, 4))
        """Fused contact probability. Shape: (N, 4)."""
        self.contact = np.zeros((num_envs, 4), bool)
        self._fresh = np.ones(num_envs, bool)

    def reset(self, mask: np.ndarray | None = None) -> None:
        """Restart the observer of the selected envs (mask (N,) bool or None = all) at the next update."""
        m = slice(None) if mask is None else np.asarray(mask, bool)
        self._fresh[m] = True
        self._integral[..., m] = 0.0
        self._r[..., m] = 0.0
        self.force_w[m] = 0.0
        self.contact_prob[m] = 0.0
        self.contact[m] = False

    @property
    def tau_ext(self) -> np.ndarray:
        """Observer output r: external joint torque estimate. Shape: (N, 4, 3)."""
        return self._r.transpose(2, 0, 1).copy()

    def update(self, q, qd, tau, R_wb, planned_contact=None, acc_b=None) -> tuple[np.ndarray, np.ndarray]:
        """One observer step.

        q, qd: (N, 12) joint positions/velocities now; tau: (N, 12) motor torques applied over the last
        step (what was sent with the previous command); R_wb: (N, 3, 3); planned_contact: (N, 4) bool, or
        float planned-contact probability (e.g. from the gait phase), or None; acc_b: optional (N, 3)
        accelerometer specific force, used as effective gravity (-acc_b) to include the trunk's linear
        acceleration. Returns (contact (N, 4) bool, force_w (N, 4, 3)); see also ``contact_prob``."""
        n, dt = self.num_envs, self.dt
        ql, qdl = (np.ascontiguousarray(x.reshape(n, 4, 3).transpose(1, 2, 0)) for x in (q, qd))
        if acc_b is None:
            g_b = -GRAVITY * R_wb[:, 2, :]  # R^T (0, 0, -g)
        else:
            g_b = -np.asarray(acc_b)
        mom, ctqd, grav, cof, det, s0, c0 = self.dyn.terms(ql, qdl, g_b)
        beta = tau.reshape(n, 4, 3).transpose(1, 2, 0) - self.dyn.damping * qdl + ctqd - grav
        self._integral += (beta + self._r) * dt
        if self._fresh.any():  # (re)start: p(0) = p(now), empty integral
            f = self._fresh
            self._p0[..., f], self._integral[..., f] = mom[..., f], 0.0
            self._fresh[:] = False
        self._r = self.gain * (mom - self._p0 - self._integral)
        # J_h^T f_h = r  ->  f_h = cof(J_h) r / det(J_h); then f_b = Rx(q0) f_h and f_w = R_wb f_b
        det = np.where(np.abs(det) < 1e-6, np.copysign(1e-6, det), det)  # singular (straight) leg guard
        f_h = (cof * self._r[:, None]).sum(2) / det[:, None]
        f_b = np.stack([f_h[:, 0], c0 * f_h[:, 1] - s0 * f_h[:, 2], s0 * f_h[:, 1] + c0 * f_h[:, 2]], 1)
        self.force_w = np.swapaxes(R_wb @ f_b.transpose(2, 1, 0), 1, 2)  # (N, 4, 3)
        x = np.clip((self.force_w[..., 2] - self.threshold) / self.force_width, -50.0, 50.0)
        prob = 1.0 / (1.0 + np.exp(-x))
        if planned_contact is not None:
            prob = (1.0 - self.plan_weight) * prob + self.plan_weight * np.asarray(planned_contact, float)
        self.contact_prob = prob
        self.contact = np.where(self.contact, prob > 0.5 - self.hysteresis, prob > 0.5 + self.hysteresis)
        return self.contact.copy(), self.force_w.copy()

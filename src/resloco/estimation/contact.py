"""Batched generalized-momentum contact detector (foot force estimation from joint torques).

Per leg (3 joints) the observer ``r = K (p(t) - p(0) - int(tau + C^T qd - g(q) + r) dt)`` with ``p = M(q) qd``
converges (first order, time constant 1/K) to the external joint torque ``tau_ext = J^T f``; the foot force is
``f_b = J^-T r`` (force of the ground on the foot, trunk frame; standing gives ``+z`` after ``R_wb``).

Leg model: the three links of each leg (hip, thigh, calf; masses, CoMs, inertias, armature and damping read
from the Go1 MJCF) in a fixed-base approximation, i.e. the trunk is treated as not rotating. The joint-space
block of the floating-base mass matrix is exactly this fixed-base ``M(q)`` and the fixed-base gravity torques
are exact too; what is neglected is the trunk's angular velocity/acceleration (and, unless ``acc_b`` is
given, its linear acceleration), which for the light Go1 leg (1.9 kg) costs < ~1 N m during trotting,
against stance torques of 5-15 N m. ``M``, ``g`` and ``C^T qd = dT/dq`` (``T = qd^T M qd / 2``, exact
identity for the Lagrangian) are computed analytically and vectorised in numpy; ``dT/dq`` by a forward
difference of the analytic ``T`` (error ~1e-6 relative). A MuJoCo fixed-base copy would need one
``mj_forward`` per leg and env per step (Python loop), which is far slower for 100 envs.
Unmodelled: joint friction loss (0.2 N m in the MJCF, ~1 N at the foot) and rolling friction.
"""

from __future__ import annotations

from functools import lru_cache

import numpy as np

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
    return np.stack([c * v[:, 0] + s * v[:, 2], np.broadcast_to(v[:, 1], s.shape), c * v[:, 2] - s * v[:, 0]], -1)


def _xcross(r):
    """x_hat x r. r: (..., 3)."""
    return np.stack([np.zeros_like(r[..., 0]), -r[..., 2], r[..., 1]], -1)


def _ycross(r):
    """y_hat x r. r: (..., 3)."""
    return np.stack([r[..., 2], np.zeros_like(r[..., 0]), -r[..., 0]], -1)


def _features(q1, q12):
    """Trigonometric features phi = (1, sin q1, cos q1, sin q12, cos q12). Shape: (..., 5)."""
    return np.stack([np.ones_like(q1), np.sin(q1), np.cos(q1), np.sin(q12), np.cos(q12)], -1)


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


class LegDynamics:
    """Analytic fixed-base dynamics of the four Go1 legs, batched, via a constant trigonometric basis.

    All rows of :func:`_reference_rows` are linear in phi(q) = (1, s1, c1, s12, c12), so with a basis B fitted
    once: ``M = sum_fg phi_f phi_g A_fg`` (+ armature), ``T = phi^T a(qd) phi / 2`` and the exact
    ``C^T qd = dT/dq = dphi/dq^T a phi``; gravity and the foot Jacobian are linear in phi. Gravity acts in
    the abduction-rotated frame h, so q0 only enters through ``g_h = Rx(q0)^T g_b``.
    """

    def __init__(self):
        p = _leg_params()
        self.damping = p["damping"]
        rng = np.random.default_rng(0)
        q1, q2 = rng.uniform(-3, 3, (16, 4)), rng.uniform(-3, 3, (16, 4))
        phi, rows = _features(q1, q1 + q2), _reference_rows(q1, q2).reshape(16, 4, 63)
        basis = np.stack([np.linalg.lstsq(phi[:, i], rows[:, i], rcond=None)[0] for i in range(4)])
        fit = np.einsum("kif,ifr->kir", phi, basis)
        assert np.abs(fit - rows).max() < 1e-10, "leg rows are not linear in the features"
        B = basis.reshape(4, 5, 21, 3)
        A = np.einsum("lfri,lgrj->lfgij", B[:, :, :18], B[:, :, :18])  # G_f^T G_g
        A[:, 0, 0] += p["armature"][:, :, None] * np.eye(3)
        self._A = A.reshape(4, 25, 9)  # M = phiphi @ A
        self._Aq = np.ascontiguousarray(A.transpose(0, 3, 4, 1, 2).reshape(4, 9, 25))  # a = qdqd @ Aq
        sqrt_m = np.sqrt(p["mass"])[:, None, :, None, None]  # (4, 1, 3, 1, 1)
        lin = (B[:, :, :9].reshape(4, 5, 3, 3, 3) * sqrt_m).reshape(4, 5, 9, 3)  # m_k J_v,k rows
        self._Bg = np.ascontiguousarray(lin.transpose(0, 2, 1, 3).reshape(4, 9, 15))
        self._Bj = np.ascontiguousarray(B[:, :, 18:].reshape(4, 5, 9))

    def terms(self, q: np.ndarray, qd: np.ndarray, g_b: np.ndarray):
        """q, qd: (N, 4, 3); g_b: trunk-frame gravity (N, 3). Returns M (N, 4, 3, 3) incl. armature,
        C^T qd (N, 4, 3), gravity torques (N, 4, 3) and the hip-frame foot Jacobian J_h (N, 4, 3, 3)."""
        n = q.shape[0]
        q1, q12 = q[..., 1], q[..., 1] + q[..., 2]
        phi = _features(q1, q12)  # (N, 4, 5)
        phi_l = phi.transpose(1, 0, 2)  # (4, N, 5): per-leg GEMMs below
        M = (((phi_l[:, :, :, None] * phi_l[:, :, None, :]).reshape(4, n, 25)) @ self._A).transpose(1, 0, 2)
        qq = (qd[..., :, None] * qd[..., None, :]).reshape(n, 4, 9).transpose(1, 0, 2)
        u = ((qq @ self._Aq).transpose(1, 0, 2).reshape(n, 4, 5, 5) * phi[..., None, :]).sum(-1)  # a phi
        s1, c1, s12, c12 = phi[..., 1], phi[..., 2], phi[..., 3], phi[..., 4]
        d12 = c12 * u[..., 3] - s12 * u[..., 4]
        ctqd = np.stack([np.zeros_like(s1), c1 * u[..., 1] - s1 * u[..., 2] + d12, d12], -1)
        s0, c0 = np.sin(q[..., 0]), np.cos(q[..., 0])
        gy, gz = g_b[:, None, 1], g_b[:, None, 2]
        g_h = np.stack([np.broadcast_to(g_b[:, None, 0], s0.shape), c0 * gy + s0 * gz, c0 * gz - s0 * gy], -1)
        g_l = np.tile(g_h.transpose(1, 0, 2), 3)  # (4, N, 9): g_h for each link
        grav = -((g_l @ self._Bg).transpose(1, 0, 2).reshape(n, 4, 5, 3) * phi[..., None]).sum(-2)
        J_h = (phi_l @ self._Bj).transpose(1, 0, 2).reshape(n, 4, 3, 3)
        return M.reshape(n, 4, 3, 3), ctqd, grav, J_h


class MomentumContactDetector:
    """Batched momentum-observer contact detector.

    Args:
        num_envs: number of robots N.
        dt: update period (s).
        gain: observer gain K (1/s); the torque estimate is a first-order lag with time constant 1/K.
        threshold: world-vertical foot force (N) at which the force-based contact probability is 0.5
            (Go1 standing ~31 N per foot, trot stance ~60 N).
        force_width: logistic width (N) of the force-based probability.
        plan_weight: weight of the planned contact in the fused probability (0 ignores the plan).
        hysteresis: contact switches on above 0.5 + hysteresis and off below 0.5 - hysteresis.
    """

    def __init__(
        self,
        num_envs: int,
        dt: float = 0.001,
        gain: float = 100.0,
        threshold: float = 15.0,
        force_width: float = 4.0,
        plan_weight: float = 0.3,
        hysteresis: float = 0.1,
    ):
        self.num_envs, self.dt, self.gain = num_envs, float(dt), float(gain)
        self.threshold, self.force_width = float(threshold), float(force_width)
        self.plan_weight, self.hysteresis = float(plan_weight), float(hysteresis)
        self.dyn = LegDynamics()
        self._p0 = np.zeros((num_envs, 4, 3))
        self._integral = np.zeros((num_envs, 4, 3))
        self.tau_ext = np.zeros((num_envs, 4, 3))
        """Observer output r: external joint torque estimate. Shape: (N, 4, 3)."""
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
        self._integral[m] = 0.0
        self.tau_ext[m] = 0.0
        self.force_w[m] = 0.0
        self.contact_prob[m] = 0.0
        self.contact[m] = False

    def update(self, q, qd, tau, R_wb, planned_contact=None, acc_b=None) -> tuple[np.ndarray, np.ndarray]:
        """One observer step.

        q, qd: (N, 12) joint positions/velocities now; tau: (N, 12) motor torques applied over the last
        step (what was sent with the previous command); R_wb: (N, 3, 3); planned_contact: (N, 4) bool, or
        float planned-contact probability (e.g. from the gait phase), or None; acc_b: optional (N, 3)
        accelerometer specific force, used as effective gravity (-acc_b) to include the trunk's linear
        acceleration. Returns (contact (N, 4) bool, force_w (N, 4, 3)); see also ``contact_prob``."""
        n, dt = self.num_envs, self.dt
        qb, qdb, taub = q.reshape(n, 4, 3), qd.reshape(n, 4, 3), tau.reshape(n, 4, 3)
        if acc_b is None:
            g_b = (np.swapaxes(R_wb, 1, 2) @ np.array([0.0, 0.0, -9.81]))  # R^T g
        else:
            g_b = -np.asarray(acc_b)
        M, ctqd, grav, J = self.dyn.terms(qb, qdb, g_b)
        mom = (M * qdb[..., None, :]).sum(-1)
        if self._fresh.any():
            f = self._fresh
            self._p0[f], self._integral[f], self.tau_ext[f] = mom[f], 0.0, 0.0
            self._fresh[:] = False
        beta = taub - self.dyn.damping * qdb + ctqd - grav
        self._integral += (beta + self.tau_ext) * dt
        self.tau_ext = self.gain * (mom - self._p0 - self._integral)
        # f_h = J_h^-T r via the adjugate (columns j0, j1, j2 of J_h; J_h^T f_h = r), then f_b = Rx(q0) f_h
        a, b = J[..., :, [1, 2, 0]], J[..., :, [2, 0, 1]]
        cof = a[..., [1, 2, 0], :] * b[..., [2, 0, 1], :] - a[..., [2, 0, 1], :] * b[..., [1, 2, 0], :]
        det = (J[..., :, 0] * cof[..., :, 0]).sum(-1)
        det = np.where(np.abs(det) < 1e-6, 1e-6, det)
        f_h = (cof * self.tau_ext[..., None, :]).sum(-1) / det[..., None]
        s0, c0 = np.sin(qb[..., 0]), np.cos(qb[..., 0])
        f_b = np.stack([f_h[..., 0], c0 * f_h[..., 1] - s0 * f_h[..., 2], s0 * f_h[..., 1] + c0 * f_h[..., 2]])
        self.force_w = np.swapaxes(R_wb @ f_b.transpose(1, 0, 2), 1, 2)  # (N, 4, 3)
        prob = 1.0 / (1.0 + np.exp(-(self.force_w[..., 2] - self.threshold) / self.force_width))
        if planned_contact is not None:
            prob = (1.0 - self.plan_weight) * prob + self.plan_weight * np.asarray(planned_contact, float)
        self.contact_prob = prob
        self.contact = np.where(self.contact, prob > 0.5 - self.hysteresis, prob > 0.5 + self.hysteresis)
        return self.contact.copy(), self.force_w.copy()

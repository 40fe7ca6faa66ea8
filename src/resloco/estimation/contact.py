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

_EPS = 1e-6  # finite-difference step for dT/dq (rad)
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
    """Ry(theta) v for per-leg constant vectors v (4, 3); s, c: (N, 4, K). Returns (N, 4, K, 3)."""
    vx, vy, vz = v[:, None, 0], v[:, None, 1], v[:, None, 2]
    return np.stack([c * vx + s * vz, np.broadcast_to(vy, s.shape), c * vz - s * vx], -1)


def _xcross(r):
    """x_hat x r. r: (..., 3)."""
    return np.stack([np.zeros_like(r[..., 0]), -r[..., 2], r[..., 1]], -1)


def _ycross(r):
    """y_hat x r. r: (..., 3)."""
    return np.stack([r[..., 2], np.zeros_like(r[..., 0]), -r[..., 0]], -1)


class LegDynamics:
    """Analytic fixed-base dynamics of the four Go1 legs, batched. Frame ``h``: hip joint, rotated by q0.

    ``terms(q, qd, g_b)`` returns ``M`` (N, 4, 3, 3) incl. armature, ``C^T qd`` (N, 4, 3) and the gravity
    torques ``g`` (N, 4, 3) for a trunk-frame gravity vector ``g_b`` (N, 3)."""

    def __init__(self, num_envs: int):
        p = _leg_params()
        self.p = p
        self._sm = np.sqrt(p["mass"])  # (4, 3)
        # G stacks sqrt(m) J_v (rows 0-8) and L^T J_w (rows 9-17) per link: M = G^T G, T = |G qd|^2 / 2.
        G = np.zeros((num_envs, 4, 3, 18, 3))
        G[..., 0:3, 0] = (self._sm[:, 0, None] * _xcross(p["com"][:, 0]))[:, None]  # hip link, constant
        G[..., 9:12, 0] = p["lt"][:, 0, :, 0][:, None]
        G[..., 12:15, 1] = p["lt"][:, 1, :, 1][:, None]
        G[..., 15:18, 1] = p["lt"][:, 2, :, 1][:, None]
        G[..., 15:18, 2] = p["lt"][:, 2, :, 1][:, None]
        self._G = G

    def terms(self, q: np.ndarray, qd: np.ndarray, g_b: np.ndarray):
        """q, qd: (N, 4, 3); g_b: (N, 3). Returns (M (N,4,3,3), Ctqd (N,4,3), grav (N,4,3))."""
        p, sm, G = self.p, self._sm, self._G
        a1 = q[..., 1, None] + np.array([0.0, _EPS, 0.0])  # configs: nominal, +eps q1, +eps q2
        a12 = a1 + q[..., 2, None] + np.array([0.0, 0.0, _EPS])
        s1, c1, s12, c12 = np.sin(a1), np.cos(a1), np.sin(a12), np.cos(a12)
        d = p["thigh_pos"][:, None]  # (4, 1, 3)
        at = _roty(s1, c1, p["com"][:, 1])  # thigh CoM - thigh joint
        ac = _roty(s12, c12, p["com"][:, 2])  # calf CoM - calf joint
        o2 = d + np.stack([-go1.THIGH_LENGTH * s1, np.zeros_like(s1), -go1.THIGH_LENGTH * c1], -1)
        ct, cc = d + at, o2 + ac
        G[..., 3:6, 0] = sm[:, 1, None, None] * _xcross(ct)
        G[..., 3:6, 1] = sm[:, 1, None, None] * _ycross(at)
        G[..., 6:9, 0] = sm[:, 2, None, None] * _xcross(cc)
        G[..., 6:9, 1] = sm[:, 2, None, None] * _ycross(cc - d)
        G[..., 6:9, 2] = sm[:, 2, None, None] * _ycross(ac)
        lt1, lt2 = p["lt"][:, 1, None], p["lt"][:, 2, None]  # (4, 1, 3, 3)
        G[..., 12:15, 0] = c1[..., None] * lt1[..., 0] + s1[..., None] * lt1[..., 2]
        G[..., 15:18, 0] = c12[..., None] * lt2[..., 0] + s12[..., None] * lt2[..., 2]
        G0 = G[:, :, 0]
        M = np.swapaxes(G0, -1, -2) @ G0 + p["armature"][..., None] * np.eye(3)
        energy = 0.5 * ((G @ qd[:, :, None, :, None])[..., 0] ** 2).sum(-1)  # (N, 4, 3 configs)
        ctqd = np.zeros(q.shape)
        ctqd[..., 1:] = (energy[..., 1:] - energy[..., :1]) / _EPS
        # gravity torques -sum m J_v^T g_h with g_h = Rx(q0)^T g_b
        s0, c0 = np.sin(q[..., 0]), np.cos(q[..., 0])
        gy, gz = g_b[:, None, 1], g_b[:, None, 2]
        g_h = np.stack([np.broadcast_to(g_b[:, None, 0], s0.shape), c0 * gy + s0 * gz, c0 * gz - s0 * gy], -1)
        sg = (sm[..., None] * g_h[:, :, None, :]).reshape(q.shape[0], 4, 9)  # sqrt(m_k) g_h per link
        grav = -(np.swapaxes(G0[..., 0:9, :], -1, -2) @ sg[..., None])[..., 0]
        return M, ctqd, grav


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
        self.dyn = LegDynamics(num_envs)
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
        M, ctqd, grav = self.dyn.terms(qb, qdb, g_b)
        mom = (M @ qdb[..., None])[..., 0]
        if self._fresh.any():
            f = self._fresh
            self._p0[f], self._integral[f], self.tau_ext[f] = mom[f], 0.0, 0.0
            self._fresh[:] = False
        beta = taub - self.dyn.p["damping"] * qdb + ctqd - grav
        self._integral += (beta + self.tau_ext) * dt
        self.tau_ext = self.gain * (mom - self._p0 - self._integral)
        # f_b = J^-T r via the adjugate: columns j0, j1, j2 of J; J^T f = r
        J = go1.foot_jacobian_b(qb)
        a, b = J[..., :, [1, 2, 0]], J[..., :, [2, 0, 1]]
        cof = a[..., [1, 2, 0], :] * b[..., [2, 0, 1], :] - a[..., [2, 0, 1], :] * b[..., [1, 2, 0], :]
        det = (J[..., :, 0] * cof[..., :, 0]).sum(-1)
        det = np.where(np.abs(det) < 1e-6, 1e-6, det)
        f_b = (cof @ self.tau_ext[..., None])[..., 0] / det[..., None]
        self.force_w = np.swapaxes(R_wb @ np.swapaxes(f_b, 1, 2), 1, 2)
        prob = 1.0 / (1.0 + np.exp(-(self.force_w[..., 2] - self.threshold) / self.force_width))
        if planned_contact is not None:
            prob = (1.0 - self.plan_weight) * prob + self.plan_weight * np.asarray(planned_contact, float)
        self.contact_prob = prob
        self.contact = np.where(self.contact, prob > 0.5 - self.hysteresis, prob > 0.5 + self.hysteresis)
        return self.contact.copy(), self.force_w.copy()

"""Batched linear Kalman filter for the base position and velocity (MIT-Cheetah style).

State per env (18): base position ``p_w`` (3), base velocity ``v_w`` (3) and the four foot-sphere centres
``foot_w`` (4 x 3), all in the world frame. The IMU orientation ``R_wb`` and angular rate are known inputs,
which makes the model linear with constant ``F`` and ``H``:

* predict: ``p += v dt + a dt^2 / 2``, ``v += a dt``, ``a_w = R_wb @ acc_b + g``; feet are random walks.
* measure, per leg ``i``: ``foot_i - p = R_wb @ foot_position_b(q_i)`` (IMU at the trunk origin),
  ``v = -R_wb (J_i qd_i + w_b x p_b_i) + w_foot_i x (r e_z)`` and ``foot_i.z = foot_radius`` (flat ground).
  The last velocity term (``foot_rolling``) is the stance foot rolling without slip: its sphere's lowest
  point is still, so its centre moves at ``w_foot x (r e_z)``, with ``w_foot`` the calf's angular
  velocity (trunk rate plus the abduction, hip and knee rates).

Swing legs: variances are scaled by ``swing_scale ** (1 - trust)``: a leg with trust 0 has a ``swing_scale``
times larger foot random walk and velocity/height measurement variance, so trust blends smoothly; its
relative-position measurement keeps the foot state on the kinematic foot, ready for touchdown.

Speed: with isotropic noise, ``F`` and ``H`` act identically on x, y and z, so the 18-state filter splits
exactly into three 6-state filters (per axis ``[p, v, f1..f4]``); x and y even share one covariance, z adds
the height measurements. ``gain_mode="exact"`` runs this exact time-varying Riccati recursion per env (two
6x6 SPD inversions per env and step, information form). ``gain_mode="scheduled"`` (default, ~3x cheaper for
100 envs) uses the steady-state gains of that same filter, precomputed for the 16 stance/swing patterns and
blended multilinearly in the trust values: the exact filter's gains reach these ~50-100 ms after a contact
switch, so "scheduled" is only slightly suboptimal in those transients.
"""

from __future__ import annotations

from functools import lru_cache

import numpy as np

from resloco.geometry import GRAVITY_W
from resloco.robots import go1

_DIAG = np.arange(6)
_AXIS_GROUP = np.array([0, 0, 1])  # x, y share covariance group 0; z is group 1 (with height measurements)
_R1, _R2 = np.array([1, 2, 0]), np.array([2, 0, 1])  # a x b = a[R1] b[R2] - a[R2] b[R1]
_L1, _L2 = go1.THIGH_LENGTH, go1.CALF_LENGTH
_HIP_B = go1.HIP_OFFSETS_B.T[:, None]  # (3, 1, 4)
_VY = go1.LEG_SIDE * go1.ABAD_LINK  # (4,)


def _measurement_matrix() -> np.ndarray:
    """Per-axis H, shape (12, 6): rows [foot_i - p (4), v (4, one per leg), foot_i height (4)]."""
    H = np.zeros((12, 6))
    for i in range(4):
        H[i, 0], H[i, 2 + i] = -1.0, 1.0
        H[4 + i, 1] = 1.0
        H[8 + i, 2 + i] = 1.0
    return H


_H = _measurement_matrix()
_H_OUTER = np.einsum("ki,kj->kij", _H, _H).reshape(12, 36)


def _spd_inv(A: np.ndarray) -> np.ndarray:
    """Inverse of a batch of SPD matrices. Shape: (..., n, n). LAPACK for small batches, else a vectorised
    pivot-free Gauss-Jordan (stable for SPD), which avoids numpy's per-matrix LAPACK overhead."""
    lead = A.shape[:-2]
    if int(np.prod(lead)) <= 64:
        return np.linalg.inv(A)
    n = A.shape[-1]
    X = np.moveaxis(A.reshape(-1, n, n), 0, -1).copy()  # (n, n, B): batch last -> contiguous vector ops
    for k in range(n):
        col = X[:, k].copy()
        piv = 1.0 / col[k]
        row = X[k] * piv
        X -= col[:, None] * row[None]
        X[k] = row
        X[:, k] = -col * piv
        X[k, k] = piv
    return np.moveaxis(X, -1, 0).reshape(A.shape)


def _leg_kinematics(q: np.ndarray, qd: np.ndarray, out: np.ndarray) -> None:
    """Fused ``go1.foot_position_b`` and ``foot_jacobian_b(q) @ qd`` (same model, fewer numpy calls).

    q, qd: (N, 4, 3). Writes out[:, :, 0:4] = foot_b and out[:, :, 4:8] = J qd as (xyz, leg), and, if
    out has 14 columns, out[:, :, 10:14] = the calf's angular velocity relative to the trunk (abduction
    rate about x, hip + knee rate about the abducted y axis). out: (N, 3, >= 8)."""
    a = q.copy()
    a[..., 2] += a[..., 1]  # (q0, q1, q1 + q2)
    s, c = np.sin(a), np.cos(a)
    s0, c0 = s[..., 0], c[..., 0]
    vx = -_L1 * s[..., 1] - _L2 * s[..., 2]
    vz = -_L1 * c[..., 1] - _L2 * c[..., 2]
    y, zz = c0 * _VY - s0 * vz, s0 * _VY + c0 * vz  # hip-relative foot y, z
    out[:, 0, 0:4] = vx
    out[:, 1, 0:4] = y
    out[:, 2, 0:4] = zz
    out[:, :, 0:4] += _HIP_B[:, 0]
    w1, w12 = qd[..., 1], qd[..., 1] + qd[..., 2]
    dvz = _L1 * s[..., 1] * w1 + _L2 * s[..., 2] * w12
    out[:, 0, 4:8] = -_L1 * c[..., 1] * w1 - _L2 * c[..., 2] * w12
    out[:, 1, 4:8] = -qd[..., 0] * zz - s0 * dvz
    out[:, 2, 4:8] = qd[..., 0] * y + c0 * dvz
    if out.shape[2] >= 14:  # the calf's (foot sphere's) angular velocity relative to the trunk, trunk frame
        out[:, 0, 10:14] = qd[..., 0]
        out[:, 1, 10:14] = w12 * c0
        out[:, 2, 10:14] = w12 * s0


def _riccati_step(P: np.ndarray, q_diag: np.ndarray, w: np.ndarray, dt: float):
    """One predict + correct of the per-axis covariance in information form.

    P: posterior covariance, Shape: (..., 6, 6); q_diag: process noise variances per step, (..., 6);
    w: measurement information (inverse variances), (..., 12). Returns (P_new, gain K (..., 6, 12))."""
    P = P.copy()
    P[..., 0, :] += dt * P[..., 1, :]  # F P F^T with F = I + dt e_p e_v^T
    P[..., :, 0] += dt * P[..., :, 1]
    P[..., _DIAG, _DIAG] += q_diag
    lam = _spd_inv(P) + (w @ _H_OUTER).reshape(w.shape[:-1] + (6, 6))
    P = _spd_inv(lam)
    P = 0.5 * (P + np.swapaxes(P, -1, -2))
    return P, (P @ _H.T) * w[..., None, :]


def _noise(c: np.ndarray, dt: float, params: tuple) -> tuple[np.ndarray, np.ndarray]:
    """Process noise (..., 1, 6) and measurement information (..., 2, 12) for trust c (..., 4)."""
    s_p, s_v, s_f, r_p, r_v, r_h, swing_scale = params
    scale = swing_scale ** (1.0 - c)  # (..., 4)
    q = np.concatenate([np.broadcast_to([s_p**2, s_v**2], c.shape[:-1] + (2,)), s_f**2 * scale], -1) * dt
    w = np.zeros(c.shape[:-1] + (2, 12))
    w[..., :, 0:4] = 1.0 / r_p**2
    w[..., :, 4:8] = (1.0 / (r_v**2 * scale))[..., None, :]
    w[..., 1, 8:12] = 1.0 / (r_h**2 * scale)
    return q[..., None, :], w


def _initial_cov(shape: tuple) -> np.ndarray:
    """Initial per-axis covariance: 0.01 m position, 1 m/s velocity, 0.02 m feet (std)."""
    return np.broadcast_to(np.diag([0.01**2, 1.0, *[0.02**2] * 4]), shape + (6, 6)).copy()


@lru_cache(maxsize=16)
def _steady_gains(dt: float, params: tuple, tol: float = 1e-9, max_iter: int = 5000) -> np.ndarray:
    """Steady-state gains for the 16 stance(1)/swing(0) patterns; pattern index = sum_i bit_i 2^(3 - i).
    Iterates the Riccati recursion until the gains of the patterns with >= 1 stance leg change by < tol per
    100 steps (~500 steps, ~0.15 s once per parameter set). The all-swing (flight) gain converges only over
    ~10 s of flight, so it is taken where the others stop: it is tiny (inertial dead reckoning) anyway.
    Returns Shape: (16, 3 * 6 * 12) (per axis x, y, z)."""
    bits = ((np.arange(16)[:, None] >> (3 - np.arange(4))) & 1).astype(float)
    q, w = _noise(bits, dt, params)
    P, K_old = _initial_cov((16, 2)), None
    for it in range(max_iter):
        P, K = _riccati_step(P, q, w, dt)
        if it % 100 == 0:
            if K_old is not None and np.abs(K[1:] - K_old[1:]).max() < tol:
                break
            K_old = K
    table = np.ascontiguousarray(K[:, _AXIS_GROUP].reshape(16, -1))
    table.setflags(write=False)  # shared between instances through the cache
    return table


class LinearKF:
    """Batched base position/velocity Kalman filter. See the module docstring for the model.

    Args:
        num_envs: number of robots N.
        dt: update period (s).
        process_noise_pos: base-position random walk not explained by integrating v (m / sqrt(s)).
        process_noise_vel: accelerometer / model acceleration noise density (m/s / sqrt(s)).
        process_noise_foot: stance-foot slip random walk (m / sqrt(s)); times swing_scale in swing.
        meas_noise_pos: std of the kinematic foot-relative-position measurement (m).
        meas_noise_vel: std of the per-leg kinematic base-velocity measurement (m/s).
        meas_noise_height: std of the stance foot height measurement (m).
        foot_radius: height of the foot-sphere centre on flat ground (m).
        swing_scale: variance multiplier for a leg with trust 0 (applied as swing_scale ** (1 - trust)).
        gain_mode: "scheduled" (precomputed steady-state gains, default) or "exact" (per-env Riccati).
        slip_gate: slip rejection (m/s; None or 0 turns it off). A stance leg whose kinematic velocity
            measurement is ``d`` away from the predicted base velocity has its trust scaled by
            ``1 / (1 + (d / slip_gate)**2)``: a slipping foot stops dragging the estimate. The default,
            0.3 m/s, is three times ``meas_noise_vel`` (the A/B behind it: ``docs/design.md``).
        foot_rolling: add the rolling foot sphere's centre velocity to the per-leg velocity measurement
            (module docstring). A still sphere centre, without it, is biased: the centre of a 23 mm sphere
            on a leg that sweeps through stance moves at several cm/s (the A/B: ``docs/design.md``).
    """

    def __init__(self, num_envs: int, dt: float = 0.001, process_noise_pos: float = 0.01,
                 process_noise_vel: float = 0.1, process_noise_foot: float = 0.01, meas_noise_pos: float = 0.005,
                 meas_noise_vel: float = 0.1, meas_noise_height: float = 0.005, foot_radius: float = go1.FOOT_RADIUS,
                 swing_scale: float = 1e4, gain_mode: str = "scheduled", slip_gate: float | None = 0.3,
                 foot_rolling: bool = True):
        if gain_mode not in ("scheduled", "exact"):
            raise ValueError(f"unknown gain_mode {gain_mode!r}")
        if slip_gate is not None and not slip_gate >= 0:
            raise ValueError(f"slip_gate {slip_gate} must be >= 0 (m/s) or None")
        self.slip_gate = float(slip_gate) if slip_gate else None
        self.num_envs, self.dt, self.gain_mode = num_envs, float(dt), gain_mode
        self._params = tuple(
            float(v)
            for v in (
                process_noise_pos,
                process_noise_vel,
                process_noise_foot,
                meas_noise_pos,
                meas_noise_vel,
                meas_noise_height,
                swing_scale,
            )
        )
        self._x = np.zeros((num_envs, 3, 6))  # [env, axis, (p, v, f1..f4)]
        self._x[:, 2, 2:] = foot_radius
        self._z = np.zeros((num_envs, 3, 12))  # measurement buffer; height slots stay constant
        self.foot_rolling, self.foot_radius = bool(foot_rolling), float(foot_radius)
        self._buf = np.zeros((num_envs, 3, 14 if self.foot_rolling else 10))
        self._z[:, 2, 8:12] = foot_radius
        if gain_mode == "exact":
            self._P = _initial_cov((num_envs, 2))
        else:
            self._table = _steady_gains(self.dt, self._params)

    def reset(self, p_w: np.ndarray, v_w: np.ndarray, foot_w: np.ndarray, mask: np.ndarray | None = None):
        """Reset the selected envs. p_w, v_w: (N, 3); foot_w: (N, 4, 3); mask: (N,) bool or None (all)."""
        m = slice(None) if mask is None else np.asarray(mask, bool)
        self._x[m, :, 0] = np.asarray(p_w)[m]
        self._x[m, :, 1] = np.asarray(v_w)[m]
        self._x[m, :, 2:] = np.swapaxes(np.asarray(foot_w), 1, 2)[m]
        if self.gain_mode == "exact":
            self._P[m] = _initial_cov((2,))

    def update(self, R_wb, gyro_b, acc_b, q, qd, contact) -> tuple[np.ndarray, np.ndarray]:
        """One predict + correct step.

        R_wb: (N, 3, 3) trunk orientation; gyro_b: (N, 3) trunk angular velocity (trunk frame);
        acc_b: (N, 3) accelerometer specific force (trunk frame, +9.81 z at rest); q, qd: (N, 12) joints;
        contact: (N, 4) stance trust in [0, 1]. Returns copies of (p_w (N, 3), v_w (N, 3))."""
        n, dt, x, buf = self.num_envs, self.dt, self._x, self._buf
        _leg_kinematics(q.reshape(n, 4, 3), qd.reshape(n, 4, 3), buf)
        buf[:, :, 8] = gyro_b
        buf[:, :, 9] = acc_b
        rot = R_wb @ buf  # (N, 3, 10): [R p_b (4), R J qd (4), w_w, R acc_b]
        rel_w, w_w = rot[:, :, 0:4], rot[:, :, 8]
        z = self._z
        z[:, :, 0:4] = rel_w
        # stance foot still: v = -(R J qd + w_w x (R p_b))
        z[:, :, 4:8] = -rot[:, :, 4:8] - (
            w_w[:, _R1, None] * rel_w[:, _R2] - w_w[:, _R2, None] * rel_w[:, _R1]
        )
        if self.foot_rolling:  # the sphere's centre moves at w_foot x (r e_z) when it rolls without slip
            w_f = w_w[:, 0:2, None] + rot[:, 0:2, 10:14]  # x, y rows: w x e_z has no z part
            z[:, 0, 4:8] += self.foot_radius * w_f[:, 1]
            z[:, 1, 4:8] -= self.foot_radius * w_f[:, 0]
        a_w = rot[:, :, 9] + GRAVITY_W
        x[:, :, 0] += dt * x[:, :, 1] + (0.5 * dt * dt) * a_w
        x[:, :, 1] += dt * a_w
        c = np.clip(contact, 0.0, 1.0)
        if self.slip_gate is not None:  # (N, 4): each leg's velocity measurement against the prediction
            dev2 = ((z[:, :, 4:8] - x[:, :, 1, None]) ** 2).sum(axis=1)
            c = c / (1.0 + dev2 / self.slip_gate**2)
        if self.gain_mode == "exact":
            q_diag, w = _noise(c, dt, self._params)
            self._P, K = _riccati_step(self._P, q_diag, w, dt)
            K = K[:, _AXIS_GROUP]
        else:  # multilinear weights of the 16 stance/swing patterns, leg 0 = most significant bit
            cc = np.stack([1.0 - c, c], -1)
            w01 = (cc[:, 0, :, None] * cc[:, 1, None, :]).reshape(n, 4, 1)
            w23 = (cc[:, 2, :, None] * cc[:, 3, None, :]).reshape(n, 1, 4)
            K = ((w01 * w23).reshape(n, 16) @ self._table).reshape(n, 3, 6, 12)
        innov = z - (x.reshape(-1, 6) @ _H.T).reshape(n, 3, 12)
        x += np.einsum("nasj,naj->nas", K, innov)
        return self.p_w, self.v_w

    @property
    def p_w(self) -> np.ndarray:
        """Base (trunk-origin) position estimate. Shape: (N, 3)."""
        return self._x[:, :, 0].copy()

    @property
    def v_w(self) -> np.ndarray:
        """Base linear velocity estimate (world frame). Shape: (N, 3)."""
        return self._x[:, :, 1].copy()

    @property
    def foot_w(self) -> np.ndarray:
        """Foot-sphere centre estimates. Shape: (N, 4, 3)."""
        return np.swapaxes(self._x[:, :, 2:], 1, 2).copy()

"""Geometry under every layer: gravity, rotations (Z-Y-X Euler angles, quaternions, matrices) and the
small batched vector products the controller and estimators share. All functions are batched over
leading axes."""

from __future__ import annotations

import numpy as np

GRAVITY = 9.81
"""Gravitational acceleration (m/s²), as in the MuJoCo model."""
GRAVITY_W = np.array([0.0, 0.0, -GRAVITY])
"""Gravity in the world frame."""


def rpy_from_matrix(R: np.ndarray) -> np.ndarray:
    """Z-Y-X Euler angles (roll, pitch, yaw) of R_wb. (N, 3, 3) -> (N, 3)."""
    roll = np.arctan2(R[..., 2, 1], R[..., 2, 2])
    pitch = np.arcsin(np.clip(-R[..., 2, 0], -1.0, 1.0))
    yaw = np.arctan2(R[..., 1, 0], R[..., 0, 0])
    return np.stack([roll, pitch, yaw], axis=-1)


def matrix_from_quat(q: np.ndarray) -> np.ndarray:
    """Rotation matrices from unit quaternions (w, x, y, z). (N, 4) -> (N, 3, 3)."""
    w, x, y, z = q[..., 0], q[..., 1], q[..., 2], q[..., 3]
    R = np.empty(q.shape[:-1] + (3, 3))
    R[..., 0, 0] = 1 - 2 * (y * y + z * z)
    R[..., 0, 1] = 2 * (x * y - w * z)
    R[..., 0, 2] = 2 * (x * z + w * y)
    R[..., 1, 0] = 2 * (x * y + w * z)
    R[..., 1, 1] = 1 - 2 * (x * x + z * z)
    R[..., 1, 2] = 2 * (y * z - w * x)
    R[..., 2, 0] = 2 * (x * z - w * y)
    R[..., 2, 1] = 2 * (y * z + w * x)
    R[..., 2, 2] = 1 - 2 * (x * x + y * y)
    return R


def euler_rate_map(rpy: np.ndarray) -> np.ndarray:
    """M(φ): body angular velocity -> Z-Y-X Euler-angle rates. (N, 3) -> (N, 3, 3)."""
    r, p = rpy[..., 0], np.clip(rpy[..., 1], -1.4, 1.4)
    sr, cr, tp, cp = np.sin(r), np.cos(r), np.tan(p), np.cos(p)
    M = np.zeros(rpy.shape[:-1] + (3, 3))
    M[..., 0, 0] = 1.0
    M[..., 0, 1] = sr * tp
    M[..., 0, 2] = cr * tp
    M[..., 1, 1] = cr
    M[..., 1, 2] = -sr
    M[..., 2, 1] = sr / cp
    M[..., 2, 2] = cr / cp
    return M


def cross(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """a × b over the last axis with broadcasting (cheaper than np.cross for small batched arrays)."""
    a0, a1, a2 = a[..., 0], a[..., 1], a[..., 2]
    b0, b1, b2 = b[..., 0], b[..., 1], b[..., 2]
    return np.stack([a1 * b2 - a2 * b1, a2 * b0 - a0 * b2, a0 * b1 - a1 * b0], axis=-1)


def rotate(R: np.ndarray, v: np.ndarray) -> np.ndarray:
    """R·v for R (N, 3, 3) and v (N, 3) or (N, L, 3)."""
    if v.ndim == 2:
        return np.matmul(R, v[..., None])[..., 0]
    return np.matmul(v, np.swapaxes(R, -1, -2))


def rotate_t(R: np.ndarray, v: np.ndarray) -> np.ndarray:
    """Rᵀ·v for R (N, 3, 3) and v (N, 3) or (N, L, 3)."""
    if v.ndim == 2:
        return np.matmul(v[:, None, :], R)[:, 0]
    return np.matmul(v, R)


def skew(v: np.ndarray) -> np.ndarray:
    """[v]× for v (..., 3) -> (..., 3, 3)."""
    S = np.zeros(v.shape + (3,))
    S[..., 0, 1] = -v[..., 2]
    S[..., 0, 2] = v[..., 1]
    S[..., 1, 0] = v[..., 2]
    S[..., 1, 2] = -v[..., 0]
    S[..., 2, 0] = -v[..., 1]
    S[..., 2, 1] = v[..., 0]
    return S


def rotation_from_rpy(rpy: np.ndarray) -> np.ndarray:
    """R_wb from Z-Y-X Euler angles (roll, pitch, yaw). (N, 3) -> (N, 3, 3)."""
    r, p, y = rpy[..., 0], rpy[..., 1], rpy[..., 2]
    cr, sr, cp, sp, cy, sy = np.cos(r), np.sin(r), np.cos(p), np.sin(p), np.cos(y), np.sin(y)
    R = np.empty(rpy.shape[:-1] + (3, 3))
    R[..., 0, 0] = cy * cp
    R[..., 0, 1] = cy * sp * sr - sy * cr
    R[..., 0, 2] = cy * sp * cr + sy * sr
    R[..., 1, 0] = sy * cp
    R[..., 1, 1] = sy * sp * sr + cy * cr
    R[..., 1, 2] = sy * sp * cr - cy * sr
    R[..., 2, 0] = -sp
    R[..., 2, 1] = cp * sr
    R[..., 2, 2] = cp * cr
    return R

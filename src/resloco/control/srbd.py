"""Single-rigid-body model (paper eq. nominal-dynamics), linearised about the current attitude.

State x = [p_w (CoM position), φ (roll, pitch, yaw; Z-Y-X Euler), v_w (CoM velocity), ω_b (body rate)].

    ṗ = v,   φ̇ = M(φ₀) ω_b,   v̇ = Σ uᵢ / M + g,   ω̇_b = I_B⁻¹ R(φ₀)ᵀ Σ rᵢ × uᵢ

with uᵢ the ground force on foot i (world), rᵢ = p_f,i − p the lever arm. The paper writes I_W⁻¹ for the
last row; with ω expressed in the body frame the consistent form is I_B⁻¹ Rᵀ (identical at R = I).
All functions are batched over a leading env axis.
"""

from __future__ import annotations

import numpy as np

from resloco.geometry import GRAVITY_W, cross, euler_rate_map, rotate_t, rotation_from_rpy


def nominal_derivative(
    x: np.ndarray, u_w: np.ndarray, feet_w: np.ndarray, mass: float, inertia_b: np.ndarray,
    inertia_inv: np.ndarray | None = None,
) -> np.ndarray:
    """f_n(x, u): the nominal continuous dynamics evaluated at x (not linearised).

    x (N, 12); u_w (N, 4, 3) ground forces; feet_w (N, 4, 3) contact points. Returns ẋ (N, 12).
    ``inertia_inv`` (I_B⁻¹) may be passed by callers that evaluate this every step.
    Used by the analytic residual-dynamics module.
    """
    R = rotation_from_rpy(x[:, 3:6])
    r = feet_w - x[:, None, 0:3]
    torque_w = cross(r, u_w).sum(axis=1)
    xd = np.empty_like(x)
    xd[:, 0:3] = x[:, 6:9]
    xd[:, 3:6] = np.matmul(euler_rate_map(x[:, 3:6]), x[:, 9:12, None])[..., 0]
    xd[:, 6:9] = u_w.sum(axis=1) / mass + GRAVITY_W
    inv = np.linalg.inv(inertia_b) if inertia_inv is None else inertia_inv
    xd[:, 9:12] = rotate_t(R, torque_w) @ inv.T
    return xd

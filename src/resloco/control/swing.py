"""Swing-foot trajectory from lift-off to touchdown.

Horizontal motion follows the smooth step b(s) = 3s² − 2s³ from p0 to p1 (zero velocity at both ends),
optionally over a window [xy_start, xy_end] of the swing phase.
Height rises over the first half to apex = max(z0, z1) + h and descends over the second half with the
same curve. s ∈ [0, 1] is the swing phase Φ; velocities are d/dt = (d/ds) / T_swing.
"""

from __future__ import annotations

import numpy as np


def _smoothstep(s: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    s = np.clip(s, 0.0, 1.0)
    return s * s * (3.0 - 2.0 * s), 6.0 * s * (1.0 - s)


def swing_reference(
    p0: np.ndarray, p1: np.ndarray, s: np.ndarray, height: float | np.ndarray, t_swing: float,
    xy_end: float = 1.0, xy_start: float = 0.0,
) -> tuple[np.ndarray, np.ndarray]:
    """Desired foot position and velocity (world frame).

    p0, p1: (..., 3) lift-off and touchdown points; s: (...) swing phase in [0, 1];
    height: swing apex above the higher end point (m); the horizontal motion runs over the phase window
    [xy_start, xy_end]: lifting first keeps the toe off the ground, and ending early lets a lagging foot
    settle above its foothold before it touches down.
    Returns (pos (..., 3), vel (..., 3)).
    """
    w = xy_end - xy_start
    sx = (s - xy_start) / w
    b, db = _smoothstep(sx)
    pos = p0 + (p1 - p0) * b[..., None]
    vel = (p1 - p0) * (db * ((sx > 0) & (sx < 1)) / (t_swing * w))[..., None]
    apex = np.maximum(p0[..., 2], p1[..., 2]) + height
    first = s < 0.5
    b2, db2 = _smoothstep(np.where(first, 2.0 * s, 2.0 * s - 1.0))
    z_from = np.where(first, p0[..., 2], apex)
    z_to = np.where(first, apex, p1[..., 2])
    pos[..., 2] = z_from + (z_to - z_from) * b2
    vel[..., 2] = (z_to - z_from) * db2 * 2.0 / t_swing
    return pos, vel

"""Heuristic footstep planner (neutral point + capture-point feedback, Pratt 2006; Di Carlo et al. 2018).

Touchdown position of a swing leg, world frame (``_w``), for a leg touching down in ``t_left`` s:
    p_td = p_base + v_des·t_left + R_z(ψ + ω_z*·T_st/2) · p_hip,h
           + v·τ + k_cp·(v − v_des) + (z/2g)·(v × ω_des) + δp_res

with τ = tanh(ω T_st/2)/ω, ω = √(g/z), the neutral point of the linear inverted pendulum (Raibert's
τ = T_st/2 with ``lip_neutral=False``; optionally the oscillating lateral part damped, see
``raibert_lateral``), v and v_des in the yaw-aligned frame rotated to world, and the last cross term the
centrifugal correction for turning. The feedback part (everything after the hip term) is clipped to
±``max_offset``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from resloco.geometry import GRAVITY
from resloco.robots import go1


@dataclass(frozen=True)
class FootstepConfig:
    k_cp: float = 0.05
    """Capture-point feedback gain on the sagittal (v − v_des) (s). 0.05 lets the footholds follow a
    load that pulls the robot forward (res-dyn holds a 6 kg head payload at 0.05, not at 0.03);
    √(z/g) ≈ 0.17 over-corrects."""
    k_cp_lateral: float = 0.03
    """Capture-point gain on the lateral (v − v_des) (s)."""
    raibert_lateral: float = 1.0
    """Factor c of the lateral neutral-point term τ·(v̄_y + c·(v_y − v̄_y)), v̄_y the velocity averaged
    over about a gait cycle: c < 1 damps the term on the trot's sway about the mean. With Raibert's τ
    the full term sustained the sway (c = 0.6 was used); the pendulum's τ needs no damping (c = 1)."""
    max_offset: float = 0.3
    """Clip of the horizontal heuristic offset from the hip (m)."""
    hip_width_extra: float = -0.02
    """Extra lateral offset of the nominal foothold beyond the thigh joint (m); negative is narrower (a
    narrower diagonal support line sways less)."""
    lip_neutral: bool = True
    """Neutral-point term from the linear inverted pendulum: v·tanh(ω T_st/2)/ω, ω = √(g/z) (the CoM
    crosses the support line at mid-stance), instead of Raibert's v·T_st/2."""
    predict_with_measured: bool = False
    """Predict where the hip will be at touchdown with the measured velocity (True) or the command.
    With the command, a robot slower than commanded places its feet too far ahead and brakes itself."""


def nominal_footprint_b(extra_width: float = 0.0) -> np.ndarray:
    """Nominal foot positions under the thigh joints in the trunk frame (z = 0). Shape: (4, 3)."""
    p = go1.HIP_OFFSETS_B.copy()
    p[:, 1] += go1.LEG_SIDE * (go1.ABAD_LINK + extra_width)
    return p


def yaw_rotation(yaw: np.ndarray) -> np.ndarray:
    """R_z(yaw). yaw: (N,) -> (N, 3, 3)."""
    c, s = np.cos(yaw), np.sin(yaw)
    R = np.zeros(yaw.shape + (3, 3))
    R[..., 0, 0] = c
    R[..., 0, 1] = -s
    R[..., 1, 0] = s
    R[..., 1, 1] = c
    R[..., 2, 2] = 1.0
    return R


def plan_footholds(
    p_base_w: np.ndarray,
    yaw: np.ndarray,
    v_w: np.ndarray,
    cmd: np.ndarray,
    t_left: np.ndarray,
    t_stance: float | np.ndarray,
    ground_z: np.ndarray,
    cfg: FootstepConfig = FootstepConfig(),
    residual_w: np.ndarray | None = None,
    v_mean_w: np.ndarray | None = None,
) -> np.ndarray:
    """Heuristic touchdown positions of all four legs.

    p_base_w (N, 3) trunk position; yaw (N,); v_w (N, 3) base velocity; cmd (N, 3) [v_x, v_y, ω_z] in
    the yaw-aligned frame; t_left (N, 4) time to touchdown; ground_z (N, 4) ground height expected at the
    foothold; residual_w (N, 4, 3) optional δp_res. Returns foot-centre targets, shape (N, 4, 3).
    """
    N = p_base_w.shape[0]
    t_st = np.broadcast_to(np.asarray(t_stance, dtype=float), (N, 4))  # per leg: the residual may shorten it
    Rz = yaw_rotation(yaw)
    v_des_h = np.zeros((N, 3))
    v_des_h[:, :2] = cmd[:, :2]
    v_des_w = np.einsum("nij,nj->ni", Rz, v_des_h)
    wz = cmd[:, 2]
    # hip position at touchdown, rotated by the yaw expected halfway through the next stance
    Rz_td = yaw_rotation(yaw[:, None] + wz[:, None] * (t_left + 0.5 * t_st))  # (N, 4, 3, 3)
    hip = np.einsum("nlij,lj->nli", Rz_td, nominal_footprint_b(cfg.hip_width_extra))
    v_pred = v_w.copy() if cfg.predict_with_measured else v_des_w
    v_pred[:, 2] = 0.0
    p = p_base_w[:, None, :] + v_pred[:, None, :] * t_left[..., None] + hip
    v = v_w.copy()
    v[:, 2] = 0.0
    height = np.clip(p_base_w[:, 2] - ground_z.mean(axis=1), 0.1, 0.5)
    omega_des = np.zeros((N, 3))
    omega_des[:, 2] = wz
    centrifugal = 0.5 * (height / GRAVITY)[:, None] * np.cross(v, omega_des)
    # in the yaw-aligned frame: Raibert term (lateral part scaled) and capture-point feedback, per leg
    v_h = np.einsum("nji,nj->ni", Rz, v)
    e_h = v_h - np.einsum("nji,nj->ni", Rz, v_des_w)
    if cfg.lip_neutral:
        w = np.sqrt(GRAVITY / height)[:, None]
        half = np.tanh(w * 0.5 * t_st) / w
    else:
        half = 0.5 * t_st
    off_h = half[..., None] * v_h[:, None, :]
    # lateral: full Raibert term on the gait-cycle mean velocity (drift, lateral walking), damped on the
    # oscillation about it (the trot's own sway)
    vy_mean = v_h[:, 1] if v_mean_w is None else np.einsum("nji,nj->ni", Rz, v_mean_w)[:, 1]
    off_h[..., 1] = half * (vy_mean + cfg.raibert_lateral * (v_h[:, 1] - vy_mean))[:, None]
    off_h[..., 0] += cfg.k_cp * e_h[:, None, 0]
    off_h[..., 1] += cfg.k_cp_lateral * e_h[:, None, 1]
    offset = np.einsum("nij,nlj->nli", Rz, off_h) + centrifugal[:, None, :]
    offset = np.clip(offset, -cfg.max_offset, cfg.max_offset)
    p = p + offset
    if residual_w is not None:
        p = p + residual_w
    p[..., 2] = ground_z + go1.FOOT_RADIUS
    return p

"""The robot state the controller sees (estimated or ground truth), batched."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from resloco.geometry import matrix_from_quat, rpy_from_matrix


@dataclass
class RobotState:
    """Shapes: p_w (N,3) trunk-origin position; R_wb (N,3,3); rpy (N,3); v_w (N,3) trunk-origin
    velocity; omega_b (N,3); q, qd (N,12) joints in go1.JOINT_NAMES order; leg_bias (N,12) gravity +
    Coriolis torques of the legs (the controller's model of its own legs)."""

    p_w: np.ndarray
    R_wb: np.ndarray
    rpy: np.ndarray
    v_w: np.ndarray
    omega_b: np.ndarray
    q: np.ndarray
    qd: np.ndarray
    leg_bias: np.ndarray
    acc_b: np.ndarray | None = None
    """(N, 3) the accelerometer's specific force (trunk frame, m/s²) low-passed at 10 Hz
    (:class:`resloco.residual.learned.AccelerometerFilter`); only π_RD reads it, None elsewhere."""

    @classmethod
    def from_mujoco(cls, qpos: np.ndarray, qvel: np.ndarray, leg_bias: np.ndarray) -> RobotState:
        """Ground-truth state from stacked qpos (N,19) / qvel (N,18)."""
        R = matrix_from_quat(qpos[:, 3:7])
        return cls(
            p_w=qpos[:, 0:3].copy(), R_wb=R, rpy=rpy_from_matrix(R), v_w=qvel[:, 0:3].copy(),
            omega_b=qvel[:, 3:6].copy(), q=qpos[:, 7:].copy(), qd=qvel[:, 6:].copy(),
            leg_bias=leg_bias.copy(),
        )

"""baseline-RL's low level: an end-to-end policy's joint-position targets tracked by joint PD at 1 kHz.

The paper's end-to-end baseline (after Ji et al. 2022, "concurrent" training of a policy and a state
estimator) has no model: a policy at ``policy_period`` (50 Hz) sets joint
targets q* = q₀ + ``action_scale``·a around the standing pose q₀ (``go1.HOME_JOINTS``), a bounded by
``action_clip``, and every 1 kHz tick applies τ = k_p (q* − q) − k_d q̇, clipped to the motor limits.
The policy's observation (:class:`EndToEndObservation`) is proprioception only: command, gravity in the
trunk frame, gyro, the joint history of π_RF's observation, and the previous action; the body velocity
and the foot contacts, which a robot cannot measure, come from the estimator network inside the policy
(:mod:`resloco.learn.estimator`).

:class:`EndToEndController` has the attributes the episode runner, the training env and the closed loop
read from :class:`~resloco.control.controller.Controller`; those of a model-based controller that it does
not have (footholds, MPC forces, residual dynamics) are NaN or zero, and its gait phase is NaN.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np

from resloco.batch import world_mask, zero_rows
from resloco.control.controller import ControllerConfig
from resloco.control.mpc import MPCStats
from resloco.control.state import RobotState
from resloco.geometry import rotate
from resloco.residual.footstep import ObservationBuilder
from resloco.robots import go1

NUM_E2E_ACTIONS = 12
"""Joint-position targets, one per joint, in [−``action_clip``, ``action_clip``] before ``action_scale``."""
NUM_E2E_OBS = 93
"""The end-to-end policy's observation (:class:`EndToEndObservation`)."""


@dataclass(frozen=True)
class EndToEndConfig:
    """The joint-space interface of baseline-RL (legged_gym's A1 values for the gains and the scale; it has
    no Go1 task)."""

    kp: float = 20.0
    """Joint stiffness (N m/rad) of the PD that tracks the policy's targets."""
    kd: float = 0.5
    """Joint damping (N m s/rad)."""
    action_scale: float = 0.25
    """Joint-target offset from the standing pose per unit action (rad)."""
    policy_period: float = 0.02
    """Seconds between two policy actions: 50 Hz, legged_gym's rate for its A1 (its targets held
    over four 5 ms steps). The PD still ticks at 1 kHz; the episode runner and the training env step the
    policy at this period (``EndToEndController.cfg.mpc_period``)."""
    action_clip: float = 4.0
    """Bound on each action before ``action_scale``: targets within ±1 rad of the standing pose at the
    defaults. Under the trunk's weight alone the PD at k_p 20 holds the joints up to 0.45 rad below q₀
    (trunk 0.21 m high instead of 0.29 m), so actions bounded to ±1 (±0.25 rad) cannot even hold the
    standing height, let alone carry a payload; legged_gym does not bound them."""

    def __post_init__(self):
        for name, v, lo, hi in (("kp", self.kp, 0.0, 200.0), ("kd", self.kd, 0.0, 20.0),
                                ("action_scale", self.action_scale, 0.0, 1.0),
                                ("action_clip", self.action_clip, 0.0, 20.0),
                                ("policy_period", self.policy_period, 0.0, 0.1)):
            if not lo < v <= hi:
                raise ValueError(f"end-to-end {name}={v!r} out of range; allowed: {lo:g} < {name} <= {hi:g}")


class _Gait:
    """What the runner and the env read of a gait: no schedule, so the phase is NaN; ``stance`` is the
    estimator's contact (probability > 0.5) as the policy last saw it; ``hold`` the settling time left."""

    def __init__(self, num_envs: int):
        self.stance = np.ones((num_envs, 4), dtype=bool)
        self.phase = np.full((num_envs, 4), np.nan)
        self.hold = np.zeros(num_envs)


class _NoMPC:
    """The MPC attributes the runner and the env touch: empty statistics, no weights."""

    def __init__(self, num_envs: int):
        self.stats = MPCStats()
        self.Q = np.zeros((num_envs, 12))

    def set_weights(self, weights, mask=None) -> None:  # no MPC: the weights of an episode do nothing
        pass


class EndToEndController:
    """Joint PD on the policy's targets (module docstring). ``cfg`` supplies the periods and the
    settling time (a fresh episode starts with ``cfg.gait.settle_time`` of standing before the command
    ramps in, as for the model-based controllers); ``e2e`` the gains."""

    end_to_end = True

    def __init__(self, num_envs: int, cfg: ControllerConfig = ControllerConfig(),
                 e2e: EndToEndConfig = EndToEndConfig()):
        N = self.num_envs = num_envs
        self.cfg, self.e2e = replace(cfg, mpc_period=e2e.policy_period), e2e  # its period is the policy's
        self.gait = _Gait(N)
        self.mpc = _NoMPC(N)
        self.rd = None
        self.footstep_policy = None
        self.joint_residual = False
        self.action = np.zeros((N, NUM_E2E_ACTIONS))
        """The last action (N, 12) in [−1, 1]: part of the next observation."""
        self.q_target = np.tile(go1.HOME_JOINTS, (N, 1))
        self.walk_time = np.zeros(N)
        self._time = np.zeros(N)
        self.tick = 0
        """1 kHz ticks run (the compiled loop keeps the MPC-period boundaries by it)."""
        self.last_tau = np.zeros((N, 12))
        self._state: RobotState | None = None
        nan3 = np.full((N, 4, 3), np.nan)
        self.foothold_w, self.heuristic_w = nan3, nan3.copy()
        self.u_w = np.full((N, 12), np.nan)
        self.f_res = np.zeros((N, 12))
        self.dp_res_h = np.zeros((N, 4, 3))
        self.dphi_res = np.zeros((N, 4))
        self.terrains = None
        self.map_offset = None

    def set_joint_targets(self, a: np.ndarray) -> None:
        """The policy's action (N, 12), clipped to ±``action_clip``: targets q₀ + ``action_scale``·a from
        the next tick on."""
        b = self.e2e.action_clip
        a = np.clip(np.asarray(a, dtype=float), -b, b)
        self.action = a.copy()
        self.q_target = go1.HOME_JOINTS + self.e2e.action_scale * a

    def reset(self, state: RobotState, mask: np.ndarray | None = None) -> None:
        mask = world_mask(mask, self.num_envs)
        zero_rows(mask, self.action, self._time, self.walk_time, self.last_tau)
        self.q_target[mask] = go1.HOME_JOINTS
        self.gait.stance[mask] = True
        self.gait.hold[mask] = self.cfg.gait.settle_time
        self._state = state

    @property
    def feet_w(self) -> np.ndarray:
        """(N, 4, 3) foot positions in the world at the last tick's state (computed when read: the runner
        records them at 100 Hz, the PD runs at 1 kHz)."""
        st = self._state
        if st is None:
            return np.zeros((self.num_envs, 4, 3))
        return st.p_w[:, None, :] + rotate(st.R_wb, go1.foot_position_b(st.q.reshape(-1, 4, 3)))

    def step(self, state: RobotState, cmd: np.ndarray) -> np.ndarray:
        """One 1 kHz tick: the PD torques (N, 12) toward the current targets; ``cmd`` only times the
        settling (the policy reads the command)."""
        e, dt = self.e2e, self.cfg.dt
        tau = e.kp * (self.q_target - state.q) - e.kd * state.qd
        tau = np.clip(tau, -go1.TORQUE_LIMITS, go1.TORQUE_LIMITS)
        self._time += dt
        self.timed()
        self._state = state
        self.last_tau = tau
        self.tick += 1
        return tau

    def timed(self) -> None:
        """The settling hold left and the walking time, from the controller's clock (after each tick; the
        compiled loop, :mod:`resloco.control.fused`, advances the clock in its ticks and calls this)."""
        self.gait.hold = np.maximum(self.cfg.gait.settle_time - self._time, 0.0)
        self.walk_time = np.maximum(self._time - self.cfg.gait.settle_time, 0.0)


class EndToEndObservation:
    """baseline-RL's observation (N, 93): command (3), gravity in the trunk frame (3), body rate (3), the
    joint positions (relative to the standing pose) and velocities at k, k−1, k−2 (72, π_RF's joint
    history), the previous action (12). The same interface as π_RF's
    :class:`~resloco.residual.footstep.ObservationBuilder`, whose joint history it keeps."""

    def __init__(self, num_envs: int):
        self.hist = ObservationBuilder(num_envs)

    def reset(self, q: np.ndarray, qd: np.ndarray, mask: np.ndarray | None = None) -> None:
        self.hist.reset(q, qd, mask)

    def push(self, q: np.ndarray, qd: np.ndarray) -> None:
        self.hist.push(q, qd)

    def build(self, cmd: np.ndarray, state: RobotState, ctl, tau: np.ndarray | None = None) -> np.ndarray:
        N = cmd.shape[0]
        g_b = -state.R_wb[:, 2, :]  # world −z in the trunk frame: Rᵀ (0, 0, −1)
        q0 = np.r_[go1.HOME_JOINTS, np.zeros(12)]
        joints = (self.hist.q_hist - q0).reshape(N, 72)
        return np.concatenate([cmd, g_b, state.omega_b, joints, ctl.action], axis=1).astype(np.float32)

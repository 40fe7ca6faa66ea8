"""The nominal controller: gait scheduler + heuristic footholds + convex MPC (100 Hz) + leg control (1 kHz).

Residual modules plug in through two small protocols and never reach into the controller's internals:
:class:`ResidualDynamics` (an additive f̂_res for the MPC) and the footstep residual set by
:meth:`Controller.set_footstep_residual` (δp in the yaw-aligned frame, δΦ per leg).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Protocol

import numpy as np

from resloco.batch import world_mask, zero_rows
from resloco.control.mpc import ConvexMPC, MPCConfig
from resloco.control.state import RobotState
from resloco.control.swing import swing_reference
from resloco.geometry import cross, rotate, rotate_t
from resloco.planning.foothold_map import FootholdMapConfig, select_footholds
from resloco.planning.footstep import FootstepConfig, plan_footholds, yaw_rotation
from resloco.planning.gait import GaitConfig, GaitScheduler
from resloco.robots import go1

PHASE_RESIDUAL_MODES = ("shared", "per_leg")


def _wrap(a: np.ndarray) -> np.ndarray:
    """Angle wrapped to [-π, π)."""
    return (a + np.pi) % (2 * np.pi) - np.pi


class ResidualDynamics(Protocol):
    """Supplies f̂_res (N, 12), constant over the MPC horizon. ``observe`` is called at 1 kHz."""

    def reset(self, mask: np.ndarray | None = None) -> None: ...

    def observe(self, x: np.ndarray, u_w: np.ndarray, feet_w: np.ndarray, state: RobotState) -> None: ...

    def value(self) -> np.ndarray: ...


@dataclass(frozen=True)
class ControllerConfig:
    mpc: MPCConfig = field(default_factory=MPCConfig)
    gait: GaitConfig = field(default_factory=GaitConfig)
    footstep: FootstepConfig = field(default_factory=FootstepConfig)
    foothold_map: FootholdMapConfig | None = field(default_factory=FootholdMapConfig)
    """Move footholds to flat ground on the height map and set them on it (None: blind footholds at the
    height where each leg's foot stood at its last lift-off). Used when :attr:`Controller.terrains` is set."""
    body_height: float = go1.NOMINAL_HEIGHT
    """Trunk-origin height above the mean ground height under the feet (m)."""
    swing_height: float = 0.10
    """Apex of the swing foot above the higher of lift-off / touchdown (m). With 0.08 and the foot moving
    from lift-off, a gait run faster than nominal (res-const) tripped at speed, backward above all (22 %
    of backward commands of 1.2 m/s or more survived on the validation set); with 0.10 and
    ``swing_xy_start`` 0.1, 100 % (``docs/design.md``)."""
    velocity_average_time: float = 0.6
    """Time constant (s) of the base-velocity average the foothold planner uses (about a gait cycle)."""
    swing_xy_start: float = 0.1
    """Swing phase at which the foot's horizontal motion starts: the foot lifts first, so it does not
    drag its first centimetres along the ground (see ``swing_height``)."""
    swing_xy_end: float = 0.7
    """Swing phase at which the foot's horizontal motion is complete."""
    kp_swing: tuple[float, float, float] = (1500.0, 1500.0, 1500.0)
    """Cartesian swing stiffness (N/m), trunk frame. A foot that lags its swing curve lands short and
    its stance sweeps into the knee limit (the A/B behind the value: ``docs/design.md``)."""
    kd_swing: tuple[float, float, float] = (40.0, 40.0, 40.0)
    """Cartesian swing damping (N s/m)."""
    dt: float = 0.001
    """Leg-control period (s)."""
    mpc_period: float = 0.01
    """MPC update period (s): 100 Hz. Independent of the prediction step ``mpc.dt``."""
    max_position_error: float = 0.15
    """The desired xy position integrates the command; it is kept within this distance of the robot (m)."""
    max_yaw_error: float = 0.1
    """The desired yaw integrates the commanded yaw rate; it is kept within this angle of the robot's (rad)."""
    stance_bias: bool = True
    """Also add the leg bias torques on stance legs (else swing legs only)."""
    compensate_legs: bool = True
    """Add the legs' gravity/Coriolis torques and joint damping to the commanded torques."""
    settle_kp: float = 60.0
    """While settling after a reset, a joint PD towards the home posture is added to the MPC's stance
    torques (Nm/rad): force control alone lets the legs splay while a tilted or dropped robot lands
    (``docs/design.md``)."""
    settle_kd: float = 2.0
    """Joint damping of the settling PD (Nm s/rad)."""
    phase_residual_in_planner: bool = True
    """The planners use the phase rate the residual footstep module sets: time to touchdown, the MPC's
    contact plan, the Raibert term's stance time and the swing trajectory's duration all follow the
    shortened (or stretched) segments. Without it a phase residual moves the contact switches while
    every plan still assumes the nominal 0.3 s (``benchmarks/speed_probe.py`` measures the difference)."""
    hold_foothold_residual: bool = True
    """A leg's foothold residual is the one set at the last MPC tick before it lifts off, held through
    its swing (the paper updates p_f⁺ at the contact switch). False: the residual set at every MPC tick
    moves the swing target."""
    phase_residual: str = "shared"
    """How the four phase residuals advance the legs: ``shared``, their mean advances every leg, so the
    gait keeps one clock and the diagonal pairs stay in sync; ``per_leg``, each leg's own (the paper's
    literal interface; noise or any asymmetry then drifts the pairs apart)."""
    hold_phase_residual: bool = True
    """The phase residual is taken at each contact switch (and while settling) and held for the whole
    segment, so one decision sets one stance / swing duration. False: the residual of every MPC tick."""

    def __post_init__(self):
        if self.phase_residual not in PHASE_RESIDUAL_MODES:
            raise ValueError(f"phase_residual {self.phase_residual!r} is not known; allowed: "
                             f"{', '.join(PHASE_RESIDUAL_MODES)}")

    @property
    def decimation(self) -> int:
        return int(round(self.mpc_period / self.dt))


class Controller:
    """Batched over N envs. Call :meth:`step` every ``cfg.dt`` with the current state and command."""

    def __init__(self, num_envs: int, cfg: ControllerConfig = ControllerConfig(),
                 residual_dynamics: ResidualDynamics | None = None):
        self.cfg = cfg
        self.num_envs = N = num_envs
        self.mass, self.inertia_b, self.com_b = go1.default_inertia()
        self.gait = GaitScheduler(N, cfg.gait)
        self.mpc = ConvexMPC(N, self.mass, self.inertia_b, cfg.mpc)
        self.rd = residual_dynamics
        self.kp = np.asarray(cfg.kp_swing)
        self.kd = np.asarray(cfg.kd_swing)
        self.dp_res_h = np.zeros((N, 4, 3))
        """The foothold residual in force per leg (yaw-aligned frame, m): see ``hold_foothold_residual``."""
        self.dphi_res = np.zeros((N, 4))
        """The phase residual in force per leg and control tick: see ``phase_residual``."""
        self.dq_res = np.zeros((N, 12))
        """Joint-position residuals (rad) in force: ``joint_kp``·δq joins the leg torques (set by
        :meth:`set_joint_residual`; used by the jpos-dynRL variant)."""
        self.joint_kp = 0.0
        self.joint_residual = False
        """Whether joint-position residuals are in use (the compiled leg loop does not carry them)."""
        self._dp_cmd = np.zeros((N, 4, 3))
        self._dphi_cmd = np.zeros((N, 4))
        self._seg_latched = np.ones((N, 4), dtype=bool)
        self.tick = 0
        self.u_w = np.zeros((N, 4, 3))
        self.f_res = np.zeros((N, 12))
        self.liftoff_w = np.zeros((N, 4, 3))
        self.foothold_w = np.zeros((N, 4, 3))
        self.heuristic_w = np.zeros((N, 4, 3))
        self.feet_w = np.zeros((N, 4, 3))
        self.x = np.zeros((N, 12))
        self.x_ref = np.zeros((N, 12))
        self.p_des_xy = np.zeros((N, 2))
        self.yaw_des = np.zeros(N)
        self.v_mean_w = np.zeros((N, 3))
        self.last_tau = np.zeros((N, 12))
        self.walk_time = np.zeros(N)
        """Time since settling ended (s), per env: commands ramp in from there."""
        self._holding = np.zeros(N, dtype=bool)
        self.terrains: list | None = None
        """Per env, the :class:`~resloco.sim.terrain.TerrainConfig` whose heightfield is the height map
        (set by the episode runner and the training env), or None."""
        self.map_offset: np.ndarray | None = None
        """(N, 3) position of the controller's state frame in the terrain's (true minus estimated position;
        None: the state is the truth), so that the height map is aligned with the robot as a robot-centric
        map would be."""

    # ------------------------------------------------------------------ residual interface
    def set_footstep_residual(self, dp_h: np.ndarray | None = None, dphi: np.ndarray | None = None) -> None:
        """δp_res (N, 4, 3) in the yaw-aligned frame, added to the heuristic footholds; δΦ_res (N, 4)
        added to the phases at every MPC tick. Both take effect at the next MPC tick, as
        ``hold_foothold_residual``, ``phase_residual`` and ``hold_phase_residual`` say."""
        if dp_h is not None:
            self._dp_cmd = np.array(dp_h, dtype=float)
        if dphi is not None:
            self._dphi_cmd = np.array(dphi, dtype=float)

    def set_joint_residual(self, dq: np.ndarray, kp: float) -> None:
        """Joint-position residuals δq (N, 12, rad) added to the leg controller's targets with stiffness
        ``kp`` (N m/rad): from the next tick on, every leg's torque gets kp·δq."""
        self.dq_res = np.asarray(dq, dtype=float).copy()
        self.joint_kp = float(kp)
        self.joint_residual = True

    def _take_footstep_residual(self) -> None:
        """At an MPC tick, before the gait advances: the residuals set by :meth:`set_footstep_residual`
        come into force (:attr:`dp_res_h`, :attr:`dphi_res`, the gait's planning rate)."""
        cfg, gait = self.cfg, self.gait
        if cfg.hold_foothold_residual:  # legs on the ground take the new residual, swinging legs keep theirs
            on_ground = gait.stance
            self.dp_res_h = np.where(on_ground[..., None], self._dp_cmd, self.dp_res_h)
        else:
            self.dp_res_h = self._dp_cmd.copy()
        d = self._dphi_cmd
        if cfg.phase_residual == "shared":
            d = np.repeat(d.mean(axis=1, keepdims=True), 4, axis=1)
        if cfg.hold_phase_residual:  # a new segment (or settling) takes the new residual
            take = (gait.segment_stance != self._seg_latched).any(axis=1) | (gait.hold > 1e-9)
            self._seg_latched = gait.segment_stance.copy()
            if not take.any():
                return
            d = np.where(take[:, None], d, self.dphi_res)
        if not np.array_equal(d, self.dphi_res):
            self.dphi_res = d
            if cfg.phase_residual_in_planner:
                gait.rate_residual = d / cfg.mpc_period

    def reset(self, state: RobotState, mask: np.ndarray | None = None) -> None:
        mask = world_mask(mask, self.num_envs)
        self.gait.reset(mask)
        self.mpc.reset(mask)
        if self.rd is not None:
            self.rd.reset(mask)
        zero_rows(mask, self.dp_res_h, self.dphi_res, self._dp_cmd, self._dphi_cmd, self.dq_res)
        self._seg_latched[mask] = self.gait.segment_stance[mask]
        feet = self._feet_world(state)
        self.liftoff_w[mask] = feet[mask]
        self.foothold_w[mask] = feet[mask]
        self.heuristic_w[mask] = feet[mask]
        x = self.srb_state(state)
        self.p_des_xy[mask] = x[mask, 0:2]
        self.yaw_des[mask] = x[mask, 5]
        self.v_mean_w[mask] = state.v_w[mask]
        self.walk_time[mask] = 0.0
        self.tick = 0

    # ------------------------------------------------------------------ helpers
    def _feet_world(self, state: RobotState) -> np.ndarray:
        pb = go1.foot_position_b(state.q.reshape(-1, 4, 3))
        return state.p_w[:, None, :] + rotate(state.R_wb, pb)

    @property
    def ground_z(self) -> np.ndarray:
        """(N, 4) ground height under each leg: where its foot stood at its last lift-off (or while
        settling). Not the scheduled touchdown: the foot may still be in the air then (a late or blocked
        step), and taking its height would raise the next swing's target, step after step."""
        return self.liftoff_w[..., 2] - go1.FOOT_RADIUS

    def srb_state(self, state: RobotState) -> np.ndarray:
        """x = [p_CoM, rpy, v_CoM, ω_b] of the nominal model (its CoM, not the payload-shifted one)."""
        com_w = state.R_wb @ self.com_b
        v_com = state.v_w + rotate(state.R_wb, cross(state.omega_b, self.com_b))
        return np.concatenate([state.p_w + com_w, state.rpy, v_com, state.omega_b], axis=1)

    def _reference(self, x0: np.ndarray, cmd: np.ndarray) -> np.ndarray:
        """The reference over the horizon: the commanded arc from the desired pose (p_des, ψ_des), the
        velocity turning with the yaw the command predicts at each step (so the MPC plans the
        centripetal acceleration of a turn), the height above the ground under the feet."""
        H, dt = self.cfg.mpc.horizon, self.cfg.mpc.dt
        N = x0.shape[0]
        t = (np.arange(H) + 1.0) * dt
        yaw = self.yaw_des[:, None] + cmd[:, None, 2] * t[None, :]  # (N, H)
        c, s = np.cos(yaw), np.sin(yaw)
        vx = c * cmd[:, None, 0] - s * cmd[:, None, 1]
        vy = s * cmd[:, None, 0] + c * cmd[:, None, 1]
        ref = np.zeros((N, H, 12))
        ref[:, :, 0] = self.p_des_xy[:, None, 0] + np.cumsum(vx, axis=1) * dt
        ref[:, :, 1] = self.p_des_xy[:, None, 1] + np.cumsum(vy, axis=1) * dt
        ref[:, :, 2] = (self.ground_z.mean(axis=1) + self.cfg.body_height + self.com_b[2])[:, None]
        ref[:, :, 5] = yaw
        ref[:, :, 6] = vx
        ref[:, :, 7] = vy
        ref[:, :, 11] = cmd[:, None, 2]
        return ref

    # ------------------------------------------------------------------ main loop
    def step(self, state: RobotState, cmd: np.ndarray) -> np.ndarray:
        """One 1 kHz tick. cmd (N, 3) = [v_x, v_y, ω_z] in the yaw-aligned frame. Returns τ (N, 12)."""
        cfg = self.cfg
        N = self.num_envs
        settling = self.gait.hold > 1e-9
        if settling.any():  # settling after a reset: stand still first, until level
            tilt = np.abs(state.rpy[:, :2]).max(axis=1) > cfg.gait.settle_tilt
            self.gait.extend_hold(tilt, cfg.dt)
            cmd = np.where(self.gait.hold[:, None] > 0, 0.0, cmd)
        qL = state.q.reshape(N, 4, 3)
        pb, J = go1.foot_kinematics_b(qL)
        feet_w = state.p_w[:, None, :] + rotate(state.R_wb, pb)
        self.feet_w = feet_w
        x = self.srb_state(state)
        self.x = x
        if self.rd is not None:
            self.rd.observe(x, self.u_w * self.gait.stance[..., None], feet_w, state)
        mpc_tick = self.tick % cfg.decimation == 0
        if mpc_tick:
            self._take_footstep_residual()
        # advance the gait first, so the MPC plans with the contact set the legs use next
        switched = self.gait.step(cfg.dt, self.dphi_res if mpc_tick else None)
        if switched.any():
            lift = switched & ~self.gait.stance
            self.liftoff_w[lift] = feet_w[lift]
        holding = self._holding = self.gait.hold > 1e-9  # after this tick's gait step; used below
        if holding.any():
            self.liftoff_w[holding] = feet_w[holding]
        if mpc_tick:  # 100 Hz; a leg that switches between ticks keeps the last forces until the next one
            self._plan_and_solve(state, x, feet_w, cmd)
        tau = self._leg_torques(state, qL, pb, J)
        if self.rd is not None and settling.any():
            # the landing impact and the settling PD are not in the model: the residual starts afresh
            # when the walk starts, and the MPC gets none while settling
            ended = settling & ~holding
            if ended.any():
                self.rd.reset(ended)
        self.last_tau = tau
        self.walk_time += np.where(holding, 0.0, cfg.dt)
        self.tick += 1
        return tau

    def _plan_and_solve(self, state: RobotState, x: np.ndarray, feet_w: np.ndarray, cmd: np.ndarray):
        cfg, gait = self.cfg, self.gait
        H = cfg.mpc.horizon
        # time to each leg's next touchdown: the rest of its swing, or the rest of stance + a swing
        t_sw, t_st = gait.effective_duration(False), gait.effective_duration(True)
        t_td = np.where(gait.segment_stance, gait.time_left + t_sw, gait.time_left)
        Rz = yaw_rotation(state.rpy[:, 2])
        dp_w = np.einsum("nij,nlj->nli", Rz, self.dp_res_h)
        a = min(1.0, cfg.mpc_period / cfg.velocity_average_time)
        self.v_mean_w += a * (state.v_w - self.v_mean_w)
        self.heuristic_w = plan_footholds(state.p_w, state.rpy[:, 2], state.v_w, cmd, t_td,
                                          t_st, self.ground_z, cfg.footstep, v_mean_w=self.v_mean_w)
        self.foothold_w = self.heuristic_w + dp_w
        self.foothold_w[..., 2] = self.heuristic_w[..., 2]
        if cfg.foothold_map is not None and self.terrains is not None:
            self.foothold_w = select_footholds(self.terrains, self.foothold_w, cfg.foothold_map, self.map_offset)
        contact = gait.contact_plan(H, cfg.mpc.dt)
        lever = np.where(gait.stance[..., None], feet_w, self.foothold_w)
        # desired position: integrates the command, held within max_position_error of the robot
        v_cmd_w = np.einsum("nij,nj->ni", Rz[:, :2, :2], cmd[:, :2])
        e = self.p_des_xy + v_cmd_w * cfg.mpc_period - x[:, 0:2]
        n = np.linalg.norm(e, axis=1, keepdims=True)
        e *= np.minimum(1.0, cfg.max_position_error / np.maximum(n, 1e-9))
        self.p_des_xy = x[:, 0:2] + e
        # desired yaw: integrates the commanded yaw rate, held within max_yaw_error of the robot
        e_yaw = _wrap(self.yaw_des + cmd[:, 2] * cfg.mpc_period - x[:, 5])
        self.yaw_des = x[:, 5] + np.clip(e_yaw, -cfg.max_yaw_error, cfg.max_yaw_error)
        x_ref = self._reference(x, cmd)
        self.x_ref = x_ref[:, 0]
        if self.rd is not None:
            self.f_res = self.rd.value()
            self.f_res[self._holding] = 0.0
        self.u_w = self.mpc.solve(x, x_ref, lever, contact, self.f_res)

    def _leg_torques(self, state: RobotState, qL, pb, J) -> np.ndarray:
        cfg, gait = self.cfg, self.gait
        R = state.R_wb
        qdL = state.qd.reshape(-1, 4, 3)
        vb = np.matmul(J, qdL[..., None])[..., 0]
        # swing: Cartesian PD on the foot relative to the trunk, trunk frame
        p_des_w, v_des_w = swing_reference(self.liftoff_w, self.foothold_w, gait.phase, cfg.swing_height,
                                           self.gait.effective_duration(False), cfg.swing_xy_end,
                                           cfg.swing_xy_start)
        p_des_b = rotate_t(R, p_des_w - state.p_w[:, None, :])
        v_des_b = rotate_t(R, v_des_w - state.v_w[:, None, :]) - cross(state.omega_b[:, None, :], p_des_b)
        F_swing = self.kp * (p_des_b - pb) + self.kd * (v_des_b - vb)
        # stance: the foot pushes the ground with −u (u = ground force on the robot, world frame)
        F_stance = -rotate_t(R, self.u_w)
        F = np.where(gait.stance[..., None], F_stance, F_swing)
        tau = np.matmul(F[..., None, :], J)[..., 0, :].reshape(-1, 12)  # Jᵀ F per leg
        if cfg.compensate_legs:
            bias = state.leg_bias if cfg.stance_bias else state.leg_bias * np.repeat(~gait.stance, 3, axis=1)
            tau = tau + bias + go1.JOINT_DAMPING * state.qd + go1.JOINT_FRICTIONLOSS * np.tanh(state.qd / 0.05)
        if self.joint_residual:
            tau = tau + self.joint_kp * self.dq_res
        if self._holding.any() and (cfg.settle_kp > 0 or cfg.settle_kd > 0):
            pd = cfg.settle_kp * (go1.HOME_JOINTS - state.q) - cfg.settle_kd * state.qd
            tau = tau + pd * self._holding[:, None]
        return np.clip(tau, -go1.TORQUE_LIMITS, go1.TORQUE_LIMITS)

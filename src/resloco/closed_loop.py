"""The closed loop that training, evaluation and every experiment run: N worlds of a
:class:`~resloco.sim.batch.BatchSim`, one batched controller, the state it sees, and the 100 Hz control
period with the rules that end an episode.

A control period (``ControllerConfig.decimation`` 1 kHz ticks, 0.01 s by default) is
1. :meth:`ClosedLoop.observe`: the state of the period's first tick (ground truth, or the estimator a
   real Go1 could run); π_RF's observation is built from it and its action set on the controller;
2. :meth:`ClosedLoop.advance`: the controller tick that solves the MPC, then the leg ticks up to the next
   one, each followed by a physics step. With ``leg_loop="compiled"`` the leg ticks run world by world
   in one compiled call (:mod:`resloco.control.fused`) where the controller allows it, in numpy
   otherwise;
3. :meth:`ClosedLoop.status`: the fall test, shin contact and leaving the terrain, on the true state at
   the period's end.
"""

from __future__ import annotations

import time

import numpy as np

from resloco.control.fused import FusedLegLoop, unsupported
from resloco.control.state import RobotState
from resloco.estimation.contact import MomentumContactDetector
from resloco.estimation.kalman import LinearKF
from resloco.geometry import matrix_from_quat, rpy_from_matrix
from resloco.residual.learned import AccelerometerFilter
from resloco.robots import go1
from resloco.sim.batch import BatchSim

ESTIMATORS = ("ground-truth", "kf")
LEG_LOOPS = ("compiled", "numpy")
EXIT_MARGIN = 0.5
"""A robot whose trunk comes this close (m, in x or y) to the edge of a heightfield terrain has left it:
there is no ground beyond. Flat ground is an unbounded plane and has no edge."""


def check_estimator(name: str) -> str:
    if name not in ESTIMATORS:
        raise ValueError(f"estimator {name!r} is not known; allowed: {', '.join(ESTIMATORS)}")
    return name


def check_leg_loop(name: str) -> str:
    if name not in LEG_LOOPS:
        raise ValueError(f"leg loop {name!r} is not known; allowed: {', '.join(LEG_LOOPS)}")
    return name


class Estimator:
    """Ground truth, or the estimator a real Go1 could run: IMU orientation and gyro, the momentum-
    observer contact detector (fused with the gait plan), and the linear KF for position and velocity."""

    def __init__(self, kind: str, sim: BatchSim, gait, accelerometer: bool = False):
        """``accelerometer``: also run the filtered accelerometer (``RobotState.acc_b``, for π_RD);
        :class:`ClosedLoop` updates it after every physics step."""
        self.kind = check_estimator(kind)
        self.sim, self.gait = sim, gait
        self.acc = AccelerometerFilter(sim.num_envs, sim.dt) if accelerometer else None
        self.kf = self.detector = None
        self.contact = np.ones((sim.num_envs, 4), dtype=bool)
        if kind == "kf":
            self.kf = LinearKF(sim.num_envs, dt=sim.dt)
            self.detector = MomentumContactDetector(sim.num_envs, dt=sim.dt)

    def truth(self) -> RobotState:
        s = self.sim
        return RobotState.from_mujoco(s.qpos, s.qvel, s.leg_bias)

    def reset(self, mask: np.ndarray | None = None) -> None:
        """Start the filters of the worlds in ``mask`` (all if None) from the current true state."""
        if self.acc is not None:
            self.acc.reset(self.sim.imu[:, 0:3], mask)
        if self.kf is not None:
            if mask is not None and not np.all(mask):
                raise ValueError("the KF estimator resets all worlds at once (mask must be all True)")
            st = self.truth()
            feet = st.p_w[:, None] + np.einsum("nij,nlj->nli", st.R_wb, go1.foot_position_b(st.q.reshape(-1, 4, 3)))
            self.kf.reset(st.p_w, st.v_w, feet)
            self.detector.reset()

    def state(self) -> RobotState:
        """The state the controller sees at this 1 kHz tick; with the KF, call once per tick (it steps)."""
        acc_f = None if self.acc is None else self.acc.y.copy()
        if self.kf is None:
            st = self.truth()
            st.acc_b = acc_f
            return st
        s = self.sim
        R = matrix_from_quat(s.imu[:, 9:13])
        gyro, acc = s.imu[:, 3:6], s.imu[:, 0:3]
        q, qd = s.qpos[:, 7:], s.qvel[:, 6:]
        self.contact, _ = self.detector.update(q, qd, s.tau, R, planned_contact=self.gait.stance, acc_b=acc)
        p, v = self.kf.update(R, gyro, acc, q, qd, self.detector.contact_prob)
        return RobotState(p_w=p.copy(), R_wb=R, rpy=rpy_from_matrix(R), v_w=v.copy(), omega_b=gyro.copy(),
                          q=q.copy(), qd=qd.copy(), leg_bias=s.leg_bias.copy(), acc_b=acc_f)


class ClosedLoop:
    """The control period of ``ctl`` on the worlds of ``sim`` (see the module docstring).

    ``leg_loop``: "compiled" runs the leg ticks in :class:`~resloco.control.fused.FusedLegLoop` when
    :func:`~resloco.control.fused.unsupported` allows (ground truth, the analytic residual or none,
    footstep residuals only), else numpy; ``why_numpy`` says why it could not. ``accelerometer``: run
    the filtered accelerometer (π_RD's input, and the dataset's); with the compiled leg loop it needs a
    ``BatchSim`` made with ``imu_every_step=True``.

    Torques that are not finite are zeroed before they reach the simulator (that world's motors go limp
    for the tick) and ``bad_ticks`` counts them; the compiled leg ticks are counted after the period,
    not zeroed.
    """

    def __init__(self, sim: BatchSim, ctl, estimator: str = "ground-truth", leg_loop: str = "compiled",
                 accelerometer: bool = False):
        self.sim, self.ctl = sim, ctl
        self.est = Estimator(estimator, sim, ctl.gait, accelerometer=accelerometer)
        self.decimation = ctl.cfg.decimation
        self.measured = getattr(ctl.rd, "source", None) == "measured"
        self.fused = None
        self.why_numpy = None
        if check_leg_loop(leg_loop) == "compiled":
            self.why_numpy = unsupported(ctl, "truth" if estimator == "ground-truth" else estimator)
            if self.why_numpy is None:
                self.fused = FusedLegLoop(ctl, sim, self.est.acc)
        else:
            self.why_numpy = "the numpy leg loop was asked for"
        N = sim.num_envs
        self.bad_ticks = np.zeros(N, dtype=int)
        self.state: RobotState | None = None
        """The state of the current period's first tick (:meth:`observe`)."""
        self.timing = {"controller_s": 0.0, "physics_s": 0.0}
        """Accumulated wall time of :meth:`advance`: controller ticks (MPC included) and physics."""

    @property
    def num_envs(self) -> int:
        return self.sim.num_envs

    def reset(self, mask: np.ndarray | None = None) -> RobotState:
        """After ``sim.reset`` of the worlds in ``mask`` (all if None): start their estimator and
        controller from the true state; returns :meth:`observe`'s state."""
        self.est.reset(mask)
        self.ctl.reset(self.est.truth(), mask)
        if mask is None:
            self.bad_ticks[:] = 0
        else:
            self.bad_ticks[mask] = 0
        return self.observe()

    def truth(self) -> RobotState:
        return self.est.truth()

    def observe(self) -> RobotState:
        """The state the controller and π_RF see at the first tick of the coming period (call once per
        period: the KF steps here)."""
        st = self.est.state()
        if self.est.kf is not None:  # the height map is robot-centric: aligned with the estimate
            self.ctl.map_offset = self.est.truth().p_w - st.p_w
        self.state = st
        return st

    def command(self, cmd: np.ndarray, ramp: float | np.ndarray) -> np.ndarray:
        """``cmd`` (N, 3) ramped in over ``ramp`` seconds (scalar or per world) of walking time, i.e. from
        the end of the settling hold; held over the period."""
        ramp = np.maximum(np.asarray(ramp, dtype=float), 1e-6)
        return cmd * np.clip(self.ctl.walk_time / ramp, 0.0, 1.0)[:, None]

    def _finite(self, tau: np.ndarray) -> np.ndarray:
        finite = np.isfinite(tau).all(axis=1)
        if finite.all():
            return tau
        self.bad_ticks += ~finite
        return np.where(finite[:, None], tau, 0.0)

    def advance(self, cmd: np.ndarray, active: np.ndarray | None = None) -> np.ndarray:
        """One control period from :meth:`observe`'s state under the command ``cmd`` (N, 3); worlds outside
        ``active`` (N,) bool are not stepped. Returns the period's last torques (N, 12)."""
        if self.state is None:
            raise RuntimeError("ClosedLoop.advance before observe (or reset)")
        ctl, sim, acc = self.ctl, self.sim, self.est.acc
        clock = time.perf_counter
        st, self.state = self.state, None
        t_ctl = t_sim = 0.0
        tau = None
        for j in range(self.decimation):
            if j > 0:
                st = self.est.state()
            if self.measured:
                ctl.rd.measured_forces = sim.foot_contact_forces()
            t0 = clock()
            tau = self._finite(ctl.step(st, cmd))
            t1 = clock()
            if self.fused is not None:  # this tick's physics and the leg ticks up to the next MPC tick
                ctl.last_tau = tau
                before = self.fused.timers.copy()
                self.fused.run(self.decimation, first_bare=True, active=active)
                t_ctl += t1 - t0 + self.fused.timers[0] - before[0]
                t_sim += self.fused.timers[1] - before[1]
                tau = self._finite(ctl.last_tau)
                break
            sim.step(tau, active=active)
            if acc is not None:
                acc.update(sim.imu[:, 0:3])
            t_ctl += t1 - t0
            t_sim += clock() - t1
        self.timing["controller_s"] += t_ctl
        self.timing["physics_s"] += t_sim
        return tau

    def status(self, truth: RobotState, rule: str = "fall") -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(fallen, shin contact, left the terrain), each (N,) bool, for the true state ``truth``: the fall
        test of :meth:`~resloco.sim.batch.BatchSim.fallen` under ``rule``, and a trunk within
        ``EXIT_MARGIN`` of a heightfield's edge."""
        fallen, shin = self.sim.fallen(truth.p_w, truth.rpy, rule)
        edge = np.array([np.inf if w.cfg.terrain.is_flat else w.cfg.terrain.size - EXIT_MARGIN
                         for w in self.sim.worlds])
        off = np.abs(truth.p_w[:, :2]).max(axis=1) > edge
        return fallen, shin, off

"""The 1 kHz leg loop between two MPC ticks, compiled: controller tick and ``mj_step``, world by world.

Why: :class:`~resloco.control.controller.Controller` is vectorised numpy over the N worlds of a batch, so
every 1 kHz tick runs the leg control for all worlds and then steps every world once. Each ``mj_step``
then finds its world's model and data (about 100-200 kB) evicted by the 49 others and by numpy's own
temporaries: inside training a step cost 87 µs against 45 µs this way (``benchmarks/leg_loop_probe.py``
and ``resloco bench train``; docs/performance.md). The nine ticks between two MPC solves need
nothing from the other worlds, so :class:`FusedLegLoop` runs them world by world inside one compiled
call: for each world, the MPC tick's ``mj_step`` and then nine times (leg control, ``mj_step``), with
``mj_step`` called straight into MuJoCo's C library on the world's own ``mjModel`` / ``mjData``. The
tick that solves the MPC stays in numpy, batched over the worlds.

The compiled tick is the numpy one written out per world, in the same order of operations: kinematics
and the ground-truth state from qpos / qvel, the analytic residual's observation and low-pass, the gait
scheduler's step with its settling hold, the swing reference and swing PD, the stance forces through Jᵀ,
leg compensation, the settling PD and the torque clip. It is not bitwise the numpy path: numpy's
transcendental functions (SIMD) and its BLAS products round differently in the last bit, so the two
agree to about 1e-14 after an env step (``tests/test_fused.py``) and drift apart over seconds of closed loop
as any two floating-point orders do. Scenario events (pushes, a payload attaching) stop a world's run at
the event's time; the caller applies the event in Python and goes on.

Covered: ground-truth state; no residual dynamics, :class:`AnalyticResidual` with commanded forces, or
residual dynamics held between MPC ticks (a policy's dynamics action); joint-position residuals (a
constant kp·δq added to the torques of the period); every :class:`ControllerConfig` and gait; and
baseline-RL's joint PD in place of the leg control (:func:`~resloco.control.leg_tick._pd_tick`).
Anything else (an estimator, π_RD, measured forces) is reported by :func:`unsupported` and runs in
numpy.
"""

from __future__ import annotations

import ctypes
import ctypes.util
import glob
import os
from functools import lru_cache

import numpy as np
from numba import carray, njit, types
from numba.core import cgutils
from numba.extending import intrinsic

from resloco.control.leg_tick import _leg_tick, _pd_tick
from resloco.control.state import RobotState
from resloco.planning.gait import GAITS
from resloco.robots import go1


@intrinsic
def _ptr(typingctx, address):
    """An integer address as a void pointer (for MuJoCo's C functions and :func:`numba.carray`)."""

    def codegen(context, builder, signature, args):
        return builder.inttoptr(args[0], cgutils.voidptr_t)

    return types.voidptr(address), codegen


def _c_functions():
    """(mj_step, clock_gettime) as ctypes functions taking integer addresses; None if MuJoCo's shared
    library cannot be found next to its Python package."""
    import mujoco

    libs = sorted(glob.glob(os.path.join(os.path.dirname(mujoco.__file__), "libmujoco.so*")))
    if not libs:
        return None
    step = ctypes.CDLL(libs[0]).mj_step
    step.argtypes = [ctypes.c_void_p, ctypes.c_void_p]
    step.restype = None
    clock = ctypes.CDLL(ctypes.util.find_library("c")).clock_gettime
    clock.argtypes = [ctypes.c_int, ctypes.c_void_p]
    clock.restype = ctypes.c_int
    return step, clock


c_functions = lru_cache(maxsize=1)(_c_functions)


_CLOCK_MONOTONIC = 1


@njit(cache=True)
def _now(clock, ts) -> float:
    clock(_CLOCK_MONOTONIC, _ptr(ts.ctypes.data))
    return ts[0] + 1e-9 * ts[1]


@njit(cache=True)
def _keep_state(i, qp, qv, qb, qpos, qvel, bias):
    """World i's qpos (19), qvel (18) and leg bias (12) into row i of the batch arrays."""
    for j in range(19):
        qpos[i, j] = qp[j]
    for j in range(18):
        qvel[i, j] = qv[j]
    for j in range(12):
        bias[i, j] = qb[j]


@njit(cache=True)
def _run(step_fn, clock, worlds, n_ticks, first_bare, done, addr, next_event, sim_t, sim_dt, sim_qpos, sim_qvel,
         sim_bias, sim_imu, sim_tau, copy_imu, acc_y, acc_a, has_acc, timers, geo, ctl_par, gait_par, flags,
         kp, kd, com_b, inertia_inv, mass, rd_a, rd_clip, phase, seg_stance, stance, hold, held, dur_swing,
         liftoff, foothold, feet_w, x, u_w, last_tau, walk_time, holding, rd_y, rd_raw, x_prev,
         u_prev, feet_prev, rd_valid, tau_add, pd, pd_par, q_target, pd_clock, last_qpos, last_qvel, last_bias,
         tau_log, tau_logged):
    """For each world in ``worlds``: up to ``n_ticks`` times (controller tick, mj_step), stopping before a
    step at or past the world's next scenario event; ``done[k]`` gets the ticks run. Where
    ``first_bare[k]``, the first of them is only the mj_step, with the torques already in ``last_tau``
    (the MPC tick's, computed by numpy). ``addr`` (N, 7):
    mjModel*, mjData*, qpos, qvel, qfrc_bias + 6, ctrl, sensordata addresses. ``timers`` += [controller
    seconds, physics seconds]. Each applied torque is written to ``tau_log[tau_logged[i], i]`` while
    there is room (``tau_log`` (L, N, 12); L = 0 logs nothing). With ``pd``, the ticks are baseline-RL's
    joint PD (:func:`_pd_tick`) instead of the leg control, and each tick's state before its step is
    kept in ``last_qpos``, ``last_qvel``, ``last_bias`` (the end-to-end controller's last state)."""
    ts = np.zeros(2, dtype=np.int64)
    tau = np.empty(12)
    nimu = sim_imu.shape[1]
    t_ctl = 0.0
    t_phys = 0.0
    for k in range(worlds.shape[0]):
        i = worlds[k]
        qp = carray(_ptr(addr[i, 2]), (19,), np.float64)
        qv = carray(_ptr(addr[i, 3]), (18,), np.float64)
        qb = carray(_ptr(addr[i, 4]), (12,), np.float64)
        ctrl = carray(_ptr(addr[i, 5]), (12,), np.float64)
        sens = carray(_ptr(addr[i, 6]), (nimu,), np.float64)
        n = 0
        while n < n_ticks[k] and sim_t[i] < next_event[i]:
            t0 = _now(clock, ts)
            if n == 0 and first_bare[k]:
                for j in range(12):
                    tau[j] = last_tau[i, j]
            elif pd:
                _pd_tick(i, qp, qv, pd_par, q_target, geo[44:56], pd_clock, tau)
                for j in range(12):
                    last_tau[i, j] = tau[j]
                _keep_state(i, qp, qv, qb, last_qpos, last_qvel, last_bias)
            else:
                _leg_tick(i, qp, qv, qb, geo, ctl_par, gait_par, flags, kp, kd, com_b, inertia_inv, mass,
                          rd_a, rd_clip, phase, seg_stance, stance, hold, held, dur_swing, liftoff, foothold,
                          feet_w, x, u_w, last_tau, walk_time, holding, rd_y, rd_raw, x_prev,
                          u_prev, feet_prev, rd_valid, tau_add, tau)
            t1 = _now(clock, ts)
            for j in range(12):
                sim_tau[i, j] = tau[j]
                ctrl[j] = tau[j]
            if tau_logged[i] < tau_log.shape[0]:
                for j in range(12):
                    tau_log[tau_logged[i], i, j] = tau[j]
                tau_logged[i] += 1
            step_fn(_ptr(addr[i, 0]), _ptr(addr[i, 1]))
            sim_t[i] += sim_dt
            _keep_state(i, qp, qv, qb, sim_qpos, sim_qvel, sim_bias)
            if copy_imu:
                for j in range(nimu):
                    sim_imu[i, j] = sens[j]
            if has_acc:
                for j in range(3):
                    acc_y[i, j] = acc_a[j] * acc_y[i, j] + (1.0 - acc_a[j]) * sens[j]
            t2 = _now(clock, ts)
            t_ctl += t1 - t0
            t_phys += t2 - t1
            n += 1
        done[k] = n
    timers[0] += t_ctl
    timers[1] += t_phys


def _held(rd) -> bool:
    """Whether residual dynamics ``rd`` only changes at MPC ticks (set there, e.g. by a policy's action),
    so that the leg ticks need not run it: its ``observe`` does nothing and its value is read only by the
    MPC. Such a class says so with ``held_between_mpc_ticks = True``."""
    return bool(getattr(type(rd), "held_between_mpc_ticks", False))


def unsupported(ctl, state_source: str = "truth") -> str | None:
    """Why the compiled loop cannot run this controller (None: it can)."""
    if c_functions() is None:
        return "MuJoCo's shared library was not found next to its Python package"
    if state_source != "truth":
        return f"state source {state_source!r}: only the ground-truth state is compiled"
    rd = ctl.rd
    if rd is not None and not _held(rd) and not (type(rd).__dict__.get("compiled_leg_loop", False)
                                                 and rd.source == "commanded"):
        return (f"residual dynamics {type(rd).__name__}: only the analytic one with commanded forces, or one "
                "held between MPC ticks, is compiled")
    if ctl.cfg.decimation < 2:
        return "no leg ticks between two MPC ticks"
    return None


class FusedLegLoop:
    """Runs the leg ticks between two MPC ticks of ``ctl`` on the worlds of ``sim`` (a
    :class:`~resloco.sim.batch.BatchSim`), and the accelerometer filter ``acc`` if given, in one compiled
    call. Use after a numpy :meth:`Controller.step` that solved the MPC and its ``sim.step``."""

    def __init__(self, ctl, sim, acc=None):
        why = unsupported(ctl)
        if why is not None:
            raise ValueError(f"the compiled leg loop cannot run this controller: {why}")
        self.ctl, self.sim, self.acc = ctl, sim, acc
        cfg, gcfg = ctl.cfg, ctl.cfg.gait
        self._step_fn, self._clock = c_functions()
        self.geo = np.concatenate([[go1.THIGH_LENGTH, go1.CALF_LENGTH, go1.FOOT_RADIUS, go1.JOINT_FRICTIONLOSS],
                                   go1.LEG_SIDE * go1.ABAD_LINK, go1.HIP_OFFSETS_B.ravel(), go1.JOINT_DAMPING,
                                   go1.HOME_JOINTS, go1.TORQUE_LIMITS]).astype(float)
        N = sim.num_envs
        self.pd = bool(getattr(ctl, "end_to_end", False))
        """baseline-RL's joint PD instead of the model-based leg ticks."""
        if self.pd:
            self.pd_par = np.array([ctl.e2e.kp, ctl.e2e.kd, cfg.dt], dtype=float)
            self._analytic = False
            self.flags = np.zeros(5, dtype=np.bool_)
            self.ctl_par, self.gait_par = np.zeros(6), np.zeros(4)
            self.kp = self.kd = self.com_b = np.zeros(3)
            self.inertia_inv = np.eye(3)
            self._no_leg = (np.zeros((N, 4)), np.zeros((N, 4), dtype=np.bool_), np.zeros((N, 4), dtype=np.bool_),
                            np.zeros(N), np.zeros(N), np.zeros((N, 4)), np.zeros((N, 4, 3)), np.zeros((N, 4, 3)),
                            np.zeros((N, 4, 3)), np.zeros((N, 12)), np.zeros((N, 4, 3)), np.zeros(N),
                            np.zeros(N, dtype=np.bool_))
            """Stand-ins for the leg ticks' gait and controller arrays (the kernel's signature is fixed)."""
        else:
            self.pd_par = np.zeros(3)
            self.ctl_par = np.array([cfg.dt, cfg.swing_height, cfg.swing_xy_start, cfg.swing_xy_end,
                                     cfg.settle_kp, cfg.settle_kd], dtype=float)
            self.gait_par = np.array([gcfg.t_stance, gcfg.t_swing, gcfg.settle_tilt, gcfg.settle_max], dtype=float)
            self._analytic = ctl.rd is not None and not _held(ctl.rd)
            """Whether the leg ticks run the residual dynamics (the analytic residual's observation and
            filter)."""
            self.flags = np.array([GAITS[gcfg.name] is None, self._analytic, cfg.compensate_legs,
                                   cfg.stance_bias, False], dtype=np.bool_)
            """stand gait, analytic residual, leg compensation, stance bias, joint residual (set per run)."""
            self.kp = np.ascontiguousarray(np.broadcast_to(ctl.kp, (3,)), dtype=float)
            self.kd = np.ascontiguousarray(np.broadcast_to(ctl.kd, (3,)), dtype=float)
            self.com_b = np.ascontiguousarray(ctl.com_b, dtype=float)
            self.inertia_inv = ctl.rd._inertia_inv if self._analytic else np.linalg.inv(ctl.inertia_b)
        if acc is not None and not sim.imu_every_step:
            raise ValueError("the accelerometer filter needs a BatchSim made with imu_every_step=True")
        self._no_rd = (np.zeros(12), 0.0, np.zeros((N, 12)), np.zeros((N, 12)), np.zeros((N, 12)),
                       np.zeros((N, 4, 3)), np.zeros((N, 4, 3)), np.zeros(N, dtype=np.bool_))
        """Stand-ins for the residual's arrays when there is none (the kernel's signature is fixed)."""
        self._no_acc = (np.zeros((N, 3)), np.zeros(3))
        self._no_joint = np.zeros((N, 12))
        self._no_pd = (np.zeros(3), np.zeros((N, 12)), np.zeros(N), np.zeros((N, 19)), np.zeros((N, 18)),
                       np.zeros((N, 12)))
        self.timers = np.zeros(2)
        """Accumulated [controller, physics] seconds spent in the compiled loop."""
        self.log_torques(0)
        self._worlds: list = []
        self._addr = np.zeros((N, 7), dtype=np.int64)

    def _addresses(self) -> np.ndarray:
        worlds = self.sim.worlds
        for i, w in enumerate(worlds):
            if i >= len(self._worlds) or self._worlds[i] is not w:
                d = w.data
                self._addr[i] = (w.model._address, d._address, d.qpos.ctypes.data, d.qvel.ctypes.data,
                                 d.qfrc_bias.ctypes.data + 6 * 8, d.ctrl.ctypes.data, d.sensordata.ctypes.data)
        self._worlds = list(worlds)
        return self._addr

    def run(self, n_ticks: int, first_bare: bool = False, active: np.ndarray | None = None) -> None:
        """``n_ticks`` physics steps of every world (of those in ``active`` (N,) bool, if given), each
        after a leg tick (controller) except, with ``first_bare``, the first: that one applies the torques
        of the controller tick that just ran (in numpy, with the MPC) and stands for its ``sim.step``.
        None of the leg ticks may be an MPC tick."""
        ctl, sim, gait = self.ctl, self.sim, self.ctl.gait
        dec = ctl.cfg.decimation
        n_ctl = n_ticks - int(first_bare)
        start = (ctl.tick - int(first_bare)) % dec
        if n_ticks <= 0 or (n_ctl > 0 and ctl.tick % dec == 0) or start + n_ticks > dec:
            raise ValueError(f"{n_ticks} leg ticks from controller tick {ctl.tick} would cross an MPC tick "
                             f"(every {dec})")
        N = sim.num_envs
        addr = self._addresses()
        next_event = np.array([w.next_event for w in sim.worlds])
        worlds = np.arange(N, dtype=np.int64) if active is None else np.flatnonzero(active).astype(np.int64)
        todo = np.full(worlds.size, n_ticks, dtype=np.int64)
        acc = self.acc
        acc_y, acc_a = (acc.lp.y, acc.lp.a) if acc is not None else self._no_acc
        rd = ctl.rd
        settling = gait.hold > 1e-9 if (rd is not None and not self._analytic) else None
        if self.pd:
            leg, pd = self._pd_arrays()
        else:
            leg, pd = self._leg_arrays(), self._no_pd
        done = np.zeros(worlds.size, dtype=np.int64)
        bare = np.full(worlds.size, bool(first_bare))
        if first_bare:
            sim.tau[:] = ctl.last_tau
        while worlds.size:
            _run(self._step_fn, self._clock, worlds, todo, bare, done, addr, next_event, sim.t, float(sim.dt),
                 sim.qpos, sim.qvel, sim.leg_bias, sim._imu, sim.tau, bool(sim.imu_every_step), acc_y, acc_a,
                 acc is not None, self.timers, self.geo, self.ctl_par, self.gait_par, self.flags, self.kp, self.kd,
                 self.com_b, self.inertia_inv, *leg, self.pd, *pd, self.tau_log, self.tau_logged)
            bare = bare & (done == 0)
            todo = todo - done
            left = todo > 0
            worlds, todo, bare = worlds[left], todo[left], bare[left]
            for i in worlds:  # stopped at an event: apply it, then go on
                w = sim.worlds[i]
                w.apply_events(float(sim.t[i]))
                next_event[i] = w.next_event
            done = np.zeros(worlds.size, dtype=np.int64)
        ctl.tick += n_ctl
        sim._imu_stale = not sim.imu_every_step
        if settling is not None:  # a held residual restarts where settling ended, as numpy's leg ticks do
            ended = settling & (gait.hold <= 1e-9)
            if ended.any():
                rd.reset(ended)
        if self.pd:  # the controller's clock and its last tick's state, as its numpy step leaves them
            ctl.timed()
            ctl._state = RobotState.from_mujoco(*pd[3:6])

    def _leg_arrays(self) -> tuple:
        """The model-based controller's arrays the leg ticks read and write, from mass to the joint
        residual's torques. Arrays the numpy code rebinds every tick are fresh copies, which the compiled
        loop writes into (a copy also leaves any outside reference to the old array as numpy would)."""
        ctl, gait = self.ctl, self.ctl.gait
        gait.phase = np.array(gait.phase, dtype=float)
        gait.hold = np.array(gait.hold, dtype=float)
        gait.held = np.array(gait.held, dtype=float)
        gait.stance = np.array(gait.stance, dtype=np.bool_)
        gait.segment_stance = np.array(gait.segment_stance, dtype=np.bool_)
        ctl.feet_w = np.array(ctl.feet_w, dtype=float)
        ctl.x = np.array(ctl.x, dtype=float)
        ctl.last_tau = np.array(ctl.last_tau, dtype=float)
        ctl._holding = np.array(ctl._holding, dtype=np.bool_)
        for name in ("liftoff_w", "foothold_w", "walk_time"):  # updated in place by numpy too
            a = getattr(ctl, name)
            if not (a.flags.c_contiguous and a.flags.writeable and a.dtype == np.float64):
                setattr(ctl, name, np.array(a, dtype=float))
        rd = ctl.rd
        if self._analytic:
            rd.filter.y = np.array(rd.filter.y, dtype=float)
            rd.raw = np.array(rd.raw, dtype=float)
            rd._x_prev = np.array(rd._x_prev, dtype=float)
            rd._u_prev = np.array(rd._u_prev, dtype=float)
            rd._feet_prev = np.array(rd._feet_prev, dtype=float)
            rd_args = (rd.filter.a, float(rd.clip), rd.filter.y, rd.raw, rd._x_prev, rd._u_prev,
                       rd._feet_prev, rd._valid)
        else:
            rd_args = self._no_rd
        rd_a, rd_clip, rd_y, rd_raw, x_prev, u_prev, feet_prev, rd_valid = rd_args
        self.flags[4] = bool(getattr(ctl, "joint_residual", False))
        tau_add = ctl.joint_kp * ctl.dq_res if self.flags[4] else self._no_joint  # as numpy: kp·δq, then added
        return (float(ctl.mass), rd_a, rd_clip, gait.phase, gait.segment_stance, gait.stance, gait.hold, gait.held,
                np.ascontiguousarray(gait._dur_swing, dtype=float), ctl.liftoff_w, ctl.foothold_w, ctl.feet_w,
                ctl.x, np.ascontiguousarray(ctl.u_w, dtype=float), ctl.last_tau, ctl.walk_time, ctl._holding,
                rd_y, rd_raw, x_prev, u_prev, feet_prev, rd_valid, tau_add)

    def _pd_arrays(self) -> tuple[tuple, tuple]:
        """baseline-RL: stand-ins for the leg ticks' arrays (only ``last_tau`` is used), and the PD's
        (gains, targets, clock, and the buffers for the last tick's qpos, qvel and leg bias, which start
        as the current state: a world that runs no tick keeps it)."""
        ctl, sim = self.ctl, self.sim
        ctl.last_tau = np.array(ctl.last_tau, dtype=float)
        ctl._time = np.array(ctl._time, dtype=float)
        phase, seg, stance, hold, held, dur, lift, foot, feet, x, u, walk, holding = self._no_leg
        leg = (1.0, *self._no_rd[:2], phase, seg, stance, hold, held, dur, lift, foot, feet, x, u, ctl.last_tau,
               walk, holding, *self._no_rd[2:], self._no_joint)
        pd = (self.pd_par, np.ascontiguousarray(ctl.q_target, dtype=float), ctl._time, sim.qpos.copy(),
              sim.qvel.copy(), sim.leg_bias.copy())
        return leg, pd

    def log_torques(self, steps: int) -> None:
        """From now on, record the torques applied at each of the next ``steps`` physics steps of every
        world in ``tau_log`` (steps, N, 12); 0 stops recording. ``tau_logged`` (N,) counts them."""
        N = self.sim.num_envs
        self.tau_log = np.zeros((steps, N, 12))
        self.tau_logged = np.zeros(N, dtype=np.int64)

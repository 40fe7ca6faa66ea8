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

Covered: ground-truth state, no residual dynamics or :class:`AnalyticResidual` with commanded forces,
every :class:`ControllerConfig` and gait. Anything else (an estimator, a learned residual, measured
forces) is reported by :func:`unsupported` and runs in numpy.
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
def _smoothstep(s):
    s = min(max(s, 0.0), 1.0)
    return s * s * (3.0 - 2.0 * s), 6.0 * s * (1.0 - s)


@njit(cache=True)
def _wrap(a):
    return (a + np.pi) % (2.0 * np.pi) - np.pi


@njit(cache=True)
def _leg_tick(i, qp, qv, qb, geo, ctl_par, gait_par, flags, kp, kd, com_b, inertia_inv, mass, rd_a,
              rd_clip, phase, seg_stance, stance, hold, held, dur_swing, liftoff, foothold, ground_z,
              feet_w, x, u_w, last_tau, walk_time, holding, rd_y, rd_raw, x_prev, u_prev, feet_prev,
              rd_valid, tau_out):
    """One 1 kHz controller tick of world i (not an MPC tick): Controller.step without _plan_and_solve."""
    dt, swing_h, xy_start, xy_end, settle_kp, settle_kd = (ctl_par[0], ctl_par[1], ctl_par[2], ctl_par[3],
                                                           ctl_par[4], ctl_par[5])
    t_stance, t_swing, settle_tilt, settle_max = gait_par[0], gait_par[1], gait_par[2], gait_par[3]
    stand_gait, has_rd, compensate, stance_bias = flags[0], flags[1], flags[2], flags[3]
    thigh, calf, foot_r, frictionloss = geo[0], geo[1], geo[2], geo[3]
    # ---- ground-truth state (RobotState.from_mujoco)
    w, qx, qy, qz = qp[3], qp[4], qp[5], qp[6]
    R = np.empty((3, 3))
    R[0, 0] = 1 - 2 * (qy * qy + qz * qz)
    R[0, 1] = 2 * (qx * qy - w * qz)
    R[0, 2] = 2 * (qx * qz + w * qy)
    R[1, 0] = 2 * (qx * qy + w * qz)
    R[1, 1] = 1 - 2 * (qx * qx + qz * qz)
    R[1, 2] = 2 * (qy * qz - w * qx)
    R[2, 0] = 2 * (qx * qz - w * qy)
    R[2, 1] = 2 * (qy * qz + w * qx)
    R[2, 2] = 1 - 2 * (qx * qx + qy * qy)
    roll = np.arctan2(R[2, 1], R[2, 2])
    pitch = np.arcsin(min(max(-R[2, 0], -1.0), 1.0))
    yaw = np.arctan2(R[1, 0], R[0, 0])
    om0, om1, om2 = qv[3], qv[4], qv[5]
    # ---- settling: extend the hold while tilted (GaitScheduler.extend_hold)
    settling = hold[i] > 1e-9
    if settling:
        tilt = max(abs(roll), abs(pitch)) > settle_tilt
        if tilt and hold[i] <= dt + 1e-9 and held[i] + dt < settle_max:
            hold[i] += dt
    # ---- kinematics (go1.foot_kinematics_b) and feet in the world
    pb = np.empty((4, 3))
    J = np.zeros((4, 3, 3))
    for leg in range(4):
        q0, q1, q2 = qp[7 + 3 * leg], qp[8 + 3 * leg], qp[9 + 3 * leg]
        s0, c0 = np.sin(q0), np.cos(q0)
        s1, c1 = np.sin(q1), np.cos(q1)
        s12, c12 = np.sin(q1 + q2), np.cos(q1 + q2)
        vx = -thigh * s1 - calf * s12
        vy = geo[4 + leg]
        vz = -thigh * c1 - calf * c12
        pb[leg, 0] = vx + geo[8 + 3 * leg]
        pb[leg, 1] = (c0 * vy - s0 * vz) + geo[9 + 3 * leg]
        pb[leg, 2] = (s0 * vy + c0 * vz) + geo[10 + 3 * leg]
        dvz1 = thigh * s1 + calf * s12
        dvz2 = calf * s12
        J[leg, 1, 0] = -s0 * vy - c0 * vz
        J[leg, 2, 0] = c0 * vy - s0 * vz
        J[leg, 0, 1] = -thigh * c1 - calf * c12
        J[leg, 1, 1] = -s0 * dvz1
        J[leg, 2, 1] = c0 * dvz1
        J[leg, 0, 2] = -calf * c12
        J[leg, 1, 2] = -s0 * dvz2
        J[leg, 2, 2] = c0 * dvz2
        for j in range(3):
            feet_w[i, leg, j] = qp[j] + (((0.0 + pb[leg, 0] * R[j, 0]) + pb[leg, 1] * R[j, 1])
                                         + pb[leg, 2] * R[j, 2])
    # ---- SRBM state (Controller.srb_state)
    cr0 = om1 * com_b[2] - om2 * com_b[1]
    cr1 = om2 * com_b[0] - om0 * com_b[2]
    cr2 = om0 * com_b[1] - om1 * com_b[0]
    for j in range(3):
        x[i, j] = qp[j] + (((0.0 + R[j, 0] * com_b[0]) + R[j, 1] * com_b[1]) + R[j, 2] * com_b[2])
        x[i, 6 + j] = qv[j] + (((0.0 + R[j, 0] * cr0) + R[j, 1] * cr1) + R[j, 2] * cr2)
    x[i, 3], x[i, 4], x[i, 5] = roll, pitch, yaw
    x[i, 9], x[i, 10], x[i, 11] = om0, om1, om2
    # ---- analytic residual (AnalyticResidual.observe, commanded forces)
    if has_rd:
        xp = x_prev[i]
        pr, pp, py = xp[3], xp[4], xp[5]
        cr, sr, cp, sp, cy, sy = np.cos(pr), np.sin(pr), np.cos(pp), np.sin(pp), np.cos(py), np.sin(py)
        Rp = np.empty((3, 3))
        Rp[0, 0] = cy * cp
        Rp[0, 1] = cy * sp * sr - sy * cr
        Rp[0, 2] = cy * sp * cr + sy * sr
        Rp[1, 0] = sy * cp
        Rp[1, 1] = sy * sp * sr + cy * cr
        Rp[1, 2] = sy * sp * cr - cy * sr
        Rp[2, 0] = -sp
        Rp[2, 1] = cp * sr
        Rp[2, 2] = cp * cr
        tq = np.zeros(3)
        fs = np.zeros(3)
        for leg in range(4):
            r0 = feet_prev[i, leg, 0] - xp[0]
            r1 = feet_prev[i, leg, 1] - xp[1]
            r2 = feet_prev[i, leg, 2] - xp[2]
            u0, u1, u2 = u_prev[i, leg, 0], u_prev[i, leg, 1], u_prev[i, leg, 2]
            c0_, c1_, c2_ = r1 * u2 - r2 * u1, r2 * u0 - r0 * u2, r0 * u1 - r1 * u0
            if leg == 0:
                tq[0], tq[1], tq[2] = c0_, c1_, c2_
                fs[0], fs[1], fs[2] = u0, u1, u2
            else:
                tq[0] += c0_
                tq[1] += c1_
                tq[2] += c2_
                fs[0] += u0
                fs[1] += u1
                fs[2] += u2
        pc = min(max(pp, -1.4), 1.4)
        esr, ecr, etp, ecp = np.sin(pr), np.cos(pr), np.tan(pc), np.cos(pc)
        w0, w1, w2 = xp[9], xp[10], xp[11]
        xd = np.empty(12)
        xd[0], xd[1], xd[2] = xp[6], xp[7], xp[8]
        xd[3] = ((0.0 + 1.0 * w0) + (esr * etp) * w1) + (ecr * etp) * w2
        xd[4] = ((0.0 + 0.0 * w0) + ecr * w1) + (-esr) * w2
        xd[5] = ((0.0 + 0.0 * w0) + (esr / ecp) * w1) + (ecr / ecp) * w2
        xd[6] = fs[0] / mass + 0.0
        xd[7] = fs[1] / mass + 0.0
        xd[8] = fs[2] / mass + -9.81
        tb = np.empty(3)
        for j in range(3):
            tb[j] = ((0.0 + tq[0] * Rp[0, j]) + tq[1] * Rp[1, j]) + tq[2] * Rp[2, j]
        for j in range(3):
            xd[9 + j] = (tb[0] * inertia_inv[j, 0] + tb[1] * inertia_inv[j, 1]) + tb[2] * inertia_inv[j, 2]
        valid = rd_valid[i]
        for j in range(12):
            if 3 <= j < 6:
                dx = _wrap(x[i, j] - xp[j]) / dt
            else:
                dx = (x[i, j] - xp[j]) / dt
            raw = min(max(dx - xd[j], -rd_clip), rd_clip) if valid else 0.0
            rd_raw[i, j] = raw
            rd_y[i, j] = rd_a[j] * rd_y[i, j] + (1.0 - rd_a[j]) * raw
        for j in range(12):
            x_prev[i, j] = x[i, j]
        for leg in range(4):
            st = 1.0 if stance[i, leg] else 0.0
            for j in range(3):
                u_prev[i, leg, j] = u_w[i, leg, j] * st
                feet_prev[i, leg, j] = feet_w[i, leg, j]
        rd_valid[i] = True
    # ---- gait (GaitScheduler.step without a phase residual)
    switched = np.zeros(4, dtype=np.bool_)
    if not stand_gait:
        g_settling = hold[i] > 1e-9
        held[i] = held[i] + (dt if g_settling else 0.0)
        hold[i] = max(hold[i] - dt, 0.0)
        still = hold[i] > 1e-9
        for leg in range(4):
            inc = 0.0 if g_settling else dt / (t_stance if seg_stance[i, leg] else t_swing)
            ph = max(phase[i, leg] + inc, 0.0)
            if ph >= 1.0 - 1e-9:
                ph = min(max(ph - 1.0, 0.0), 0.999)
                seg_stance[i, leg] = not seg_stance[i, leg]
            phase[i, leg] = ph
            new = seg_stance[i, leg] or still
            switched[leg] = new != stance[i, leg]
            stance[i, leg] = new
    for leg in range(4):
        if switched[leg]:
            if stance[i, leg]:
                ground_z[i, leg] = feet_w[i, leg, 2] - foot_r
            else:
                for j in range(3):
                    liftoff[i, leg, j] = feet_w[i, leg, j]
    hld = hold[i] > 1e-9
    holding[i] = hld
    if hld:
        for leg in range(4):
            ground_z[i, leg] = feet_w[i, leg, 2] - foot_r
            for j in range(3):
                liftoff[i, leg, j] = feet_w[i, leg, j]
    # ---- leg torques (Controller._leg_torques)
    w_ = xy_end - xy_start
    for leg in range(4):
        F = np.empty(3)
        if stance[i, leg]:
            for j in range(3):
                F[j] = -(((0.0 + u_w[i, leg, 0] * R[0, j]) + u_w[i, leg, 1] * R[1, j]) + u_w[i, leg, 2] * R[2, j])
        else:
            s = phase[i, leg]
            T = dur_swing[i, leg]
            sx = (s - xy_start) / w_
            b, db = _smoothstep(sx)
            vmask = 1.0 if (sx > 0) and (sx < 1) else 0.0
            vscale = db * vmask / (T * w_)
            pdes = np.empty(3)
            vdes = np.empty(3)
            for j in range(3):
                dp = foothold[i, leg, j] - liftoff[i, leg, j]
                pdes[j] = liftoff[i, leg, j] + dp * b
                vdes[j] = dp * vscale
            z0, z1 = liftoff[i, leg, 2], foothold[i, leg, 2]
            apex = max(z0, z1) + swing_h
            first = s < 0.5
            b2, db2 = _smoothstep(2.0 * s if first else 2.0 * s - 1.0)
            z_from = z0 if first else apex
            z_to = apex if first else z1
            pdes[2] = z_from + (z_to - z_from) * b2
            vdes[2] = (z_to - z_from) * db2 * 2.0 / T
            pr_ = np.empty(3)
            vr_ = np.empty(3)
            for k in range(3):
                pr_[k] = pdes[k] - qp[k]
                vr_[k] = vdes[k] - qv[k]
            pdb = np.empty(3)
            vdb = np.empty(3)
            for j in range(3):
                pdb[j] = ((0.0 + pr_[0] * R[0, j]) + pr_[1] * R[1, j]) + pr_[2] * R[2, j]
                vdb[j] = ((0.0 + vr_[0] * R[0, j]) + vr_[1] * R[1, j]) + vr_[2] * R[2, j]
            cx = (om1 * pdb[2] - om2 * pdb[1], om2 * pdb[0] - om0 * pdb[2], om0 * pdb[1] - om1 * pdb[0])
            for j in range(3):
                vb = ((0.0 + J[leg, j, 0] * qv[6 + 3 * leg]) + J[leg, j, 1] * qv[7 + 3 * leg]) \
                    + J[leg, j, 2] * qv[8 + 3 * leg]
                F[j] = kp[j] * (pdb[j] - pb[leg, j]) + kd[j] * ((vdb[j] - cx[j]) - vb)
        for j in range(3):
            k = 3 * leg + j
            t = ((0.0 + F[0] * J[leg, 0, j]) + F[1] * J[leg, 1, j]) + F[2] * J[leg, 2, j]
            qd = qv[6 + k]
            if compensate:
                bias = qb[k] if (stance_bias or not stance[i, leg]) else qb[k] * 0.0
                t = ((t + bias) + geo[20 + k] * qd) + frictionloss * np.tanh(qd / 0.05)
            if hld and (settle_kp > 0 or settle_kd > 0):
                t = t + (settle_kp * (geo[32 + k] - qp[7 + k]) - settle_kd * qd)
            lim = geo[44 + k]
            tau_out[k] = min(max(t, -lim), lim)
    # ---- residual restarts when settling ends; bookkeeping
    if has_rd and settling and not hld:
        for j in range(12):
            rd_y[i, j] = 0.0
            rd_raw[i, j] = 0.0
        rd_valid[i] = False
    for k in range(12):
        last_tau[i, k] = tau_out[k]
    walk_time[i] += 0.0 if hld else dt


@njit(cache=True)
def _run(step_fn, clock, worlds, n_ticks, first_bare, done, addr, next_event, sim_t, sim_dt, sim_qpos, sim_qvel,
         sim_bias, sim_imu, sim_tau, copy_imu, acc_y, acc_a, has_acc, timers, geo, ctl_par, gait_par, flags,
         kp, kd, com_b, inertia_inv, mass, rd_a, rd_clip, phase, seg_stance, stance, hold, held, dur_swing,
         liftoff, foothold, ground_z, feet_w, x, u_w, last_tau, walk_time, holding, rd_y, rd_raw, x_prev,
         u_prev, feet_prev, rd_valid):
    """For each world in ``worlds``: up to ``n_ticks`` times (controller tick, mj_step), stopping before a
    step at or past the world's next scenario event; ``done[k]`` gets the ticks run. Where
    ``first_bare[k]``, the first of them is only the mj_step, with the torques already in ``last_tau``
    (the MPC tick's, computed by numpy). ``addr`` (N, 7):
    mjModel*, mjData*, qpos, qvel, qfrc_bias + 6, ctrl, sensordata addresses. ``timers`` += [controller
    seconds, physics seconds]."""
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
            else:
                _leg_tick(i, qp, qv, qb, geo, ctl_par, gait_par, flags, kp, kd, com_b, inertia_inv, mass,
                          rd_a, rd_clip, phase, seg_stance, stance, hold, held, dur_swing, liftoff, foothold,
                          ground_z, feet_w, x, u_w, last_tau, walk_time, holding, rd_y, rd_raw, x_prev,
                          u_prev, feet_prev, rd_valid, tau)
            t1 = _now(clock, ts)
            for j in range(12):
                sim_tau[i, j] = tau[j]
                ctrl[j] = tau[j]
            step_fn(_ptr(addr[i, 0]), _ptr(addr[i, 1]))
            sim_t[i] += sim_dt
            for j in range(19):
                sim_qpos[i, j] = qp[j]
            for j in range(18):
                sim_qvel[i, j] = qv[j]
            for j in range(12):
                sim_bias[i, j] = qb[j]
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


def unsupported(ctl, state_source: str = "truth") -> str | None:
    """Why the compiled loop cannot run this controller (None: it can)."""
    from resloco.residual.dynamics import AnalyticResidual

    if c_functions() is None:
        return "MuJoCo's shared library was not found next to its Python package"
    if state_source != "truth":
        return f"state source {state_source!r}: only the ground-truth state is compiled"
    rd = ctl.rd
    if rd is not None and not (type(rd) is AnalyticResidual and rd.source == "commanded"):
        return f"residual dynamics {type(rd).__name__}: only the analytic one with commanded forces is compiled"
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
        self.ctl_par = np.array([cfg.dt, cfg.swing_height, cfg.swing_xy_start, cfg.swing_xy_end,
                                 cfg.settle_kp, cfg.settle_kd], dtype=float)
        self.gait_par = np.array([gcfg.t_stance, gcfg.t_swing, gcfg.settle_tilt, gcfg.settle_max], dtype=float)
        from resloco.planning.gait import GAITS

        self.flags = np.array([GAITS[gcfg.name] is None, ctl.rd is not None, cfg.compensate_legs,
                               cfg.stance_bias], dtype=np.bool_)
        self.kp = np.ascontiguousarray(np.broadcast_to(ctl.kp, (3,)), dtype=float)
        self.kd = np.ascontiguousarray(np.broadcast_to(ctl.kd, (3,)), dtype=float)
        self.com_b = np.ascontiguousarray(ctl.com_b, dtype=float)
        self.inertia_inv = ctl.rd._inertia_inv if ctl.rd is not None else np.linalg.inv(ctl.inertia_b)
        if acc is not None and not sim.imu_every_step:
            raise ValueError("the accelerometer filter needs a BatchSim made with imu_every_step=True")
        N = sim.num_envs
        self._no_rd = (np.zeros(12), 0.0, np.zeros((N, 12)), np.zeros((N, 12)), np.zeros((N, 12)),
                       np.zeros((N, 4, 3)), np.zeros((N, 4, 3)), np.zeros(N, dtype=np.bool_))
        """Stand-ins for the residual's arrays when there is none (the kernel's signature is fixed)."""
        self._no_acc = (np.zeros((N, 3)), np.zeros(3))
        self.timers = np.zeros(2)
        """Accumulated [controller, physics] seconds spent in the compiled loop."""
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

    def run(self, n_ticks: int, first_bare: bool = False) -> None:
        """``n_ticks`` physics steps of every world, each after a leg tick (controller) except, with
        ``first_bare``, the first: that one applies the torques of the controller tick that just ran (in
        numpy, with the MPC) and stands for its ``sim.step``. None of the leg ticks may be an MPC tick."""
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
        worlds = np.arange(N, dtype=np.int64)
        todo = np.full(N, n_ticks, dtype=np.int64)
        # arrays the numpy code rebinds every tick: take fresh copies, which the compiled loop writes into
        # (a copy also leaves any outside reference to the old array as numpy would)
        gait.phase = np.array(gait.phase, dtype=float)
        gait.hold = np.array(gait.hold, dtype=float)
        gait.held = np.array(gait.held, dtype=float)
        gait.stance = np.array(gait.stance, dtype=np.bool_)
        gait.segment_stance = np.array(gait.segment_stance, dtype=np.bool_)
        ctl.feet_w = np.array(ctl.feet_w, dtype=float)
        ctl.x = np.array(ctl.x, dtype=float)
        ctl.last_tau = np.array(ctl.last_tau, dtype=float)
        ctl._holding = np.array(ctl._holding, dtype=np.bool_)
        for name in ("liftoff_w", "foothold_w", "ground_z", "walk_time"):  # updated in place by numpy too
            a = getattr(ctl, name)
            if not (a.flags.c_contiguous and a.flags.writeable and a.dtype == np.float64):
                setattr(ctl, name, np.array(a, dtype=float))
        rd = ctl.rd
        if rd is not None:
            rd.filter.y = np.array(rd.filter.y, dtype=float)
            rd.raw = np.array(rd.raw, dtype=float)
            rd._x_prev = np.array(rd._x_prev, dtype=float)
            rd._u_prev = np.array(rd._u_prev, dtype=float)
            rd._feet_prev = np.array(rd._feet_prev, dtype=float)
            rd_args = (rd.filter.a, float(rd.clip), rd.filter.y, rd.raw, rd._x_prev, rd._u_prev,
                       rd._feet_prev, rd._valid)
        else:
            rd_args = self._no_rd
        acc = self.acc
        acc_y, acc_a = (acc.lp.y, acc.lp.a) if acc is not None else self._no_acc
        done = np.zeros(N, dtype=np.int64)
        bare = np.full(N, bool(first_bare))
        if first_bare:
            sim.tau[:] = ctl.last_tau
        while worlds.size:
            self._call(worlds, todo, bare, done, addr, next_event, acc_y, acc_a, acc is not None, rd_args)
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

    def _call(self, worlds, todo, bare, done, addr, next_event, acc_y, acc_a, has_acc, rd_args):
        ctl, sim, gait = self.ctl, self.sim, self.ctl.gait
        rd_a, rd_clip, rd_y, rd_raw, x_prev, u_prev, feet_prev, rd_valid = rd_args
        _run(self._step_fn, self._clock, worlds, todo, bare, done, addr, next_event, sim.t, float(sim.dt), sim.qpos,
             sim.qvel, sim.leg_bias, sim._imu, sim.tau, bool(sim.imu_every_step), acc_y, acc_a, bool(has_acc),
             self.timers, self.geo, self.ctl_par, self.gait_par, self.flags, self.kp, self.kd,
             self.com_b, self.inertia_inv, float(ctl.mass), rd_a, rd_clip,
             gait.phase, gait.segment_stance, gait.stance, gait.hold, gait.held,
             np.ascontiguousarray(gait._dur_swing, dtype=float), ctl.liftoff_w, ctl.foothold_w, ctl.ground_z,
             ctl.feet_w, ctl.x, np.ascontiguousarray(ctl.u_w, dtype=float), ctl.last_tau, ctl.walk_time,
             ctl._holding, rd_y, rd_raw, x_prev, u_prev, feet_prev, rd_valid)

"""One 1 kHz controller tick of one world (not an MPC tick), compiled with numba: the per-world form
of :meth:`Controller.step`'s leg part, run by :class:`~resloco.control.fused.FusedLegLoop` and held
equal to the batched numpy controller by ``tests/test_fused.py`` across the controller configurations."""

from __future__ import annotations

import numpy as np
from numba import njit

from resloco.geometry import GRAVITY


@njit(cache=True)
def _smoothstep(s):
    s = min(max(s, 0.0), 1.0)
    return s * s * (3.0 - 2.0 * s), 6.0 * s * (1.0 - s)


@njit(cache=True)
def _wrap(a):
    return (a + np.pi) % (2.0 * np.pi) - np.pi


@njit(cache=True)
def _leg_tick(i, qp, qv, qb, geo, ctl_par, gait_par, flags, kp, kd, com_b, inertia_inv, mass, rd_a,
              rd_clip, phase, seg_stance, stance, hold, held, dur_swing, liftoff, foothold,
              feet_w, x, u_w, last_tau, walk_time, holding, rd_y, rd_raw, x_prev, u_prev, feet_prev,
              rd_valid, tau_add, tau_out):
    """One 1 kHz controller tick of world i (not an MPC tick): Controller.step without _plan_and_solve.
    ``tau_add`` (N, 12): the joint residual's torques kp·δq, added where ``flags[4]``."""
    dt, swing_h, xy_start, xy_end, settle_kp, settle_kd = (ctl_par[0], ctl_par[1], ctl_par[2], ctl_par[3],
                                                           ctl_par[4], ctl_par[5])
    t_stance, t_swing, settle_tilt, settle_max = gait_par[0], gait_par[1], gait_par[2], gait_par[3]
    stand_gait, has_rd, compensate, stance_bias, joint_res = flags[0], flags[1], flags[2], flags[3], flags[4]
    thigh, calf, frictionloss = geo[0], geo[1], geo[3]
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
        xd[8] = fs[2] / mass - GRAVITY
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
        if switched[leg] and not stance[i, leg]:  # lift-off
            for j in range(3):
                liftoff[i, leg, j] = feet_w[i, leg, j]
    hld = hold[i] > 1e-9
    holding[i] = hld
    if hld:
        for leg in range(4):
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
            if joint_res:
                t = t + tau_add[i, k]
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
def _pd_tick(i, qp, qv, pd_par, q_target, limits, clock, tau_out):
    """One 1 kHz tick of baseline-RL's joint PD for world i, the per-world form of
    :meth:`~resloco.control.end_to_end.EndToEndController.step`: τ = k_p (q* − q) − k_d q̇, clipped to the
    motor limits, and the controller's clock advanced by dt. ``pd_par``: (k_p, k_d, dt)."""
    kp, kd = pd_par[0], pd_par[1]
    for k in range(12):
        t = kp * (q_target[i, k] - qp[7 + k]) - kd * qv[6 + k]
        tau_out[k] = min(max(t, -limits[k]), limits[k])
    clock[i] += pd_par[2]

"""Tests for the base-state Kalman filter and the momentum contact detector.

Synthetic KF data is generated from the leg kinematics (foot-sphere centres fixed in the world, IK for the
joints), so it is exactly consistent with the filter's model without ``foot_rolling``, which those tests turn
off; the rolling model is checked against MuJoCo's body velocities, and the contact detector runs on a real
MuJoCo simulation.
"""

from __future__ import annotations

import mujoco
import numpy as np
import pytest

from resloco.estimation.contact import LegDynamics, MomentumContactDetector
from resloco.estimation.kalman import LinearKF, _spd_inv
from resloco.robots import go1

DT = 0.001
G_W = np.array([0.0, 0.0, -9.81])
MG = 12.7434 * 9.81


def _rot(yaw, roll):
    """R = Rz(yaw) Rx(roll), batched over yaw. Shape: (T, 3, 3)."""
    cy, sy, cr, sr = np.cos(yaw), np.sin(yaw), np.cos(roll), np.sin(roll)
    Rz = np.zeros(yaw.shape + (3, 3))
    Rz[..., 0, 0], Rz[..., 0, 1], Rz[..., 1, 0], Rz[..., 1, 1], Rz[..., 2, 2] = cy, -sy, sy, cy, 1.0
    return Rz @ np.array([[1, 0, 0], [0, cr, -sr], [0, sr, cr]])


def _trajectory(T, v_xy, yaw_rate, roll=0.05, amp_z=0.02, freq_z=1.5, swing_leg=None):
    """Base at constant horizontal velocity, yawing, bobbing vertically; feet fixed on the ground.

    Returns dict of R (T,3,3), gyro (T,3), acc (T,3), q, qd (T,12), p, v (T,3), feet (4,3)."""
    t = np.arange(1, T + 1) * DT
    w = 2 * np.pi * freq_z
    p0 = np.array([0.0, 0.0, go1.FOOT_RADIUS + 0.27])
    p = p0 + np.outer(t, [v_xy[0], v_xy[1], 0.0])
    p[:, 2] += amp_z * np.sin(w * t)
    v = np.tile([v_xy[0], v_xy[1], 0.0], (T, 1))
    v[:, 2] = amp_z * w * np.cos(w * t)
    a = np.zeros((T, 3))
    a[:, 2] = -amp_z * w * w * np.sin(w * t)
    R = _rot(yaw_rate * t, roll)
    gyro = np.einsum("tji,j->ti", R, [0.0, 0.0, yaw_rate])  # R^T w_w
    home_b = go1.foot_position_b(go1.HOME_JOINTS.reshape(1, 4, 3))[0]
    feet = home_b.copy()  # world-fixed feet under the home footprint, sphere centres at foot_radius
    feet[:, 2] = go1.FOOT_RADIUS
    p_b = np.einsum("tji,tlj->tli", R, feet[None] - p[:, None])  # (T, 4, 3)
    pd_b = -np.cross(gyro[:, None], p_b) - np.einsum("tji,tj->ti", R, v)[:, None]
    if swing_leg is not None:  # that foot circles in the trunk frame (in the air, not still in the world)
        ph = 2 * np.pi * 2.0 * t
        circle = np.stack([np.cos(ph), np.zeros_like(ph), np.sin(ph)], -1)
        p_b[:, swing_leg] = home_b[swing_leg] + [0.0, 0.0, 0.04] + 0.05 * circle
        pd_b[:, swing_leg] = (
            0.05 * 2 * np.pi * 2.0 * np.stack([-circle[:, 2], circle[:, 1], circle[:, 0]], -1)
        )
    q = go1.inverse_kinematics_b(p_b)
    assert np.abs(go1.foot_position_b(q) - p_b).max() < 1e-9, "IK out of reach"
    qd = np.linalg.solve(go1.foot_jacobian_b(q), pd_b[..., None])[..., 0]
    acc = np.einsum("tji,tj->ti", R, a - G_W)
    return dict(R=R, gyro=gyro, acc=acc, q=q.reshape(T, 12), qd=qd.reshape(T, 12), p=p, v=v, feet=feet)


def _run_kf(kf, trajs, contact, noise=None, rng=None):
    """Feed trajectories (list, one per env) to kf; returns estimated p, v of shape (T, N, 3)."""
    T = trajs[0]["q"].shape[0]
    stack = {k: np.stack([tr[k] for tr in trajs], 1) for k in ("R", "gyro", "acc", "q", "qd")}
    if noise:
        for k, s in noise.items():
            stack[k] = stack[k] + s * rng.standard_normal(stack[k].shape)
    P, V = np.zeros((T, len(trajs), 3)), np.zeros((T, len(trajs), 3))
    for i in range(T):
        P[i], V[i] = kf.update(*(stack[k][i] for k in ("R", "gyro", "acc", "q", "qd")), contact)
    return P, V


@pytest.mark.parametrize("gain_mode", ["scheduled", "exact"])
def test_kf_converges_from_wrong_velocity(gain_mode):
    """Start with v = 0 (true |v| ~ 0.1-0.25 m/s): after 1 s velocity error < 1 cm/s, position < 1 cm."""
    trajs = [_trajectory(1000, (0.10, -0.05), 0.2), _trajectory(1000, (-0.08, 0.12), -0.3, roll=-0.08)]
    kf = LinearKF(2, dt=DT, gain_mode=gain_mode, foot_rolling=False)
    p0 = np.stack([tr["p"][0] - DT * tr["v"][0] for tr in trajs])
    kf.reset(p0, np.zeros((2, 3)), np.stack([tr["feet"] for tr in trajs]))
    P, V = _run_kf(kf, trajs, np.ones((2, 4)))
    p_true, v_true = np.stack([tr["p"] for tr in trajs], 1), np.stack([tr["v"] for tr in trajs], 1)
    assert np.abs(v_true[0]).max() > 0.05  # the initial guess v = 0 is really wrong
    assert np.abs(V[-1] - v_true[-1]).max() < 0.01
    assert np.abs(P[-1] - p_true[-1]).max() < 0.01
    assert np.abs(V[-200:] - v_true[-200:]).max() < 0.01  # and stays converged


def test_kf_ignores_swing_leg():
    """Leg FL circles in the air with trust 0: the estimate must not follow its (non-still) kinematics."""
    tr = _trajectory(1000, (0.10, 0.0), 0.0, swing_leg=0)
    kf = LinearKF(1, dt=DT, foot_rolling=False)
    kf.reset(tr["p"][:1] - DT * tr["v"][:1], tr["v"][:1], tr["feet"][None])
    P, V = _run_kf(kf, [tr], np.array([[0.0, 1.0, 1.0, 1.0]]))
    assert np.abs(V[:, 0] - tr["v"]).max() < 0.01
    assert np.abs(P[-1, 0] - tr["p"][-1]).max() < 0.005
    # the same data with FL trusted is visibly corrupted without slip rejection (so the check above is
    # meaningful); with it (the default gate) the moving "stance" foot is mostly rejected
    bad = LinearKF(1, dt=DT, slip_gate=None, foot_rolling=False)
    bad.reset(tr["p"][:1] - DT * tr["v"][:1], tr["v"][:1], tr["feet"][None])
    _, V_bad = _run_kf(bad, [tr], np.ones((1, 4)))
    err_bad = np.abs(V_bad[:, 0] - tr["v"]).max()
    assert err_bad > 0.1
    kf.reset(tr["p"][:1] - DT * tr["v"][:1], tr["v"][:1], tr["feet"][None])
    _, V_gated = _run_kf(kf, [tr], np.ones((1, 4)))
    assert np.abs(V_gated[:, 0] - tr["v"]).max() < 0.5 * err_bad
    with pytest.raises(ValueError, match="slip_gate"):
        LinearKF(1, slip_gate=-1.0)


def test_kf_no_drift_with_noisy_sensors():
    """Robot standing still, bias-free noise (acc 0.5 m/s^2, gyro 0.01 rad/s, joints 1 mrad / 0.05 rad/s)
    for 3 s: position stays within 1 cm, velocity within 3 cm/s (1 cm/s averaged over the last second)."""
    tr = _trajectory(3000, (0.0, 0.0), 0.0, amp_z=0.0)
    kf = LinearKF(1, dt=DT, foot_rolling=False)
    kf.reset(tr["p"][:1], np.zeros((1, 3)), tr["feet"][None])
    noise = dict(acc=0.5, gyro=0.01, q=1e-3, qd=0.05)
    P, V = _run_kf(kf, [tr], np.ones((1, 4)), noise, np.random.default_rng(0))
    assert np.abs(P[:, 0] - tr["p"]).max() < 0.01
    assert np.abs(V[:, 0]).max() < 0.03
    assert np.abs(V[-1000:, 0].mean(0)).max() < 0.01


def test_kf_rolling_foot_velocity_matches_mujoco():
    """With ``foot_rolling`` the per-leg velocity measurement is exact for a foot sphere that rolls without
    slipping: MuJoCo body velocities, random posture and rates, the base velocity chosen so that the material
    point under leg i's sphere is still (env i). Without the correction the error is r |w_foot| (cm/s)."""
    m = mujoco.MjModel.from_xml_path(go1.mjcf_path())
    d = mujoco.MjData(m)
    rng = np.random.default_rng(5)
    quat = np.array([1.0, 0.05, -0.08, 0.3]) + 0.02 * rng.standard_normal(4)
    q, qd, w_b = go1.HOME_JOINTS + 0.2 * rng.standard_normal(12), 4.0 * rng.standard_normal(12), rng.standard_normal(3)
    d.qpos[2], d.qpos[3:7], d.qpos[7:] = 0.3, quat / np.linalg.norm(quat), q
    d.qvel[3:6], d.qvel[6:] = w_b, qd  # free-joint angular velocity is in the trunk frame
    mujoco.mj_forward(m, d)
    v_base = np.zeros((4, 3))
    for i, leg in enumerate(go1.LEG_ORDER):
        body, site = m.body(f"{leg}_foot").id, m.site(leg).id
        vel = np.zeros(6)
        mujoco.mj_objectVelocity(m, d, mujoco.mjtObj.mjOBJ_BODY, body, vel, 0)  # [w, v] world-aligned
        point = d.site_xpos[site] - [0.0, 0.0, go1.FOOT_RADIUS]  # the sphere's lowest point
        v_point = vel[3:] + np.cross(vel[:3], point - d.xipos[body])  # vel is about the body's CoM
        v_base[i] = -v_point  # a base velocity that keeps that point still
    R = np.tile(d.xmat[1].reshape(3, 3), (4, 1, 1))
    args = (R, np.tile(w_b, (4, 1)), np.tile([0.0, 0.0, 9.81], (4, 1)), np.tile(q, (4, 1)), np.tile(qd, (4, 1)),
            np.ones((4, 4)))
    errs = {}
    for rolling in (True, False):
        kf = LinearKF(4, dt=DT, foot_rolling=rolling)
        kf.update(*args)
        meas = np.stack([kf._z[i, :, 4 + i] for i in range(4)])  # leg i's velocity measurement in env i
        errs[rolling] = np.abs(meas - v_base).max()
    assert errs[True] < 1e-9
    assert errs[False] > 0.01


def test_batched_spd_inverse():
    """The vectorised Gauss-Jordan path (large batches) matches LAPACK."""
    A = np.random.default_rng(1).standard_normal((100, 2, 6, 6))
    A = A @ np.swapaxes(A, -1, -2) + 1e-3 * np.eye(6)
    assert np.allclose(_spd_inv(A) @ A, np.eye(6), atol=1e-8)


def test_leg_dynamics_match_mujoco():
    """Fixed-base leg M(q) and gravity equal the joint block of MuJoCo's floating-base model; C^T qd satisfies
    C^T qd = dM/dt qd - C qd (MuJoCo bias minus gravity for C qd, finite-difference dM/dt)."""
    m = mujoco.MjModel.from_xml_path(go1.mjcf_path())
    d = mujoco.MjData(m)
    rng = np.random.default_rng(3)
    quat = rng.standard_normal(4)
    q, qd = go1.HOME_JOINTS + 0.4 * rng.standard_normal(12), 3.0 * rng.standard_normal(12)
    d.qpos[2], d.qpos[3:7], d.qpos[7:] = 1.0, quat / np.linalg.norm(quat), q

    def full_m():
        mujoco.mj_forward(m, d)
        out = np.zeros((m.nv, m.nv))
        mujoco.mj_fullM(m, d, out)
        return out[6:, 6:].copy(), d.qfrc_bias[6:].copy()

    M, grav_ref = full_m()
    d.qvel[6:] = qd
    _, bias = full_m()
    h = 1e-7
    d.qpos[7:] = q + h * qd
    M2, _ = full_m()
    to_l = lambda x: x.reshape(1, 4, 3).transpose(1, 2, 0)  # noqa: E731
    g_b = d.xmat[1].reshape(3, 3).T @ G_W
    mom, ctqd, grav, _, _, _, _ = LegDynamics().terms(to_l(q), to_l(qd), g_b[None])
    flat = lambda x: x.transpose(2, 0, 1).ravel()  # noqa: E731
    assert np.allclose(flat(mom), M @ qd, atol=1e-12)
    assert np.allclose(flat(grav), grav_ref, atol=1e-12)
    ctqd_ref = (M2 - M) / h @ qd - (bias - grav_ref)
    assert np.allclose(flat(ctqd), ctqd_ref, atol=1e-5)


def test_observer_fixed_trunk_free_swing_and_known_force():
    """Trunk welded in the air and tilted (roll ~0.2, pitch ~0.1 rad), joint friction loss off (unmodelled).
    0-1 s: all legs track fast sinusoids (|qd| up to ~6 rad/s) without contact: |r| < 0.05 N m.
    1-1.5 s: legs held, a known world force (5, -3, 30) N acts at the RR foot centre: estimate within 0.2 N,
    only RR flagged in contact."""
    spec = mujoco.MjSpec.from_file(go1.mjcf_path())
    trunk = spec.body("trunk")
    spec.delete(trunk.joints[0])
    for key in list(spec.keys):
        spec.delete(key)
    trunk.pos, trunk.quat = (
        [0.0, 0.0, 1.0],
        np.array([1.0, 0.1, 0.05, 0.0]) / np.linalg.norm([1.0, 0.1, 0.05]),
    )
    m = spec.compile()
    m.opt.timestep = DT
    m.dof_frictionloss[:] = 0.0
    d = mujoco.MjData(m)
    d.qpos[:] = go1.HOME_JOINTS
    mujoco.mj_forward(m, d)
    R_wb = d.xmat[1].reshape(1, 3, 3).copy()
    det = MomentumContactDetector(1, dt=DT)
    force, foot = np.array([5.0, -3.0, 30.0]), m.body("RR_foot").id
    tau, r_swing = np.zeros(12), 0.0
    for k in range(1500):
        t = k * DT
        q, qd = d.qpos.copy(), d.qvel.copy()
        contact, force_w = det.update(q[None], qd[None], tau[None], R_wb)
        if 100 <= k < 1000:
            r_swing = max(r_swing, np.abs(det.tau_ext).max())
        q_des = go1.HOME_JOINTS + (0.5 * np.sin(4 * np.pi * t + 0.7 * np.arange(12)) if t < 1.0 else 0.0)
        tau = 60.0 * (q_des - q) - 2.0 * qd
        d.ctrl[:] = tau
        mujoco.mj_step1(m, d)
        d.qfrc_applied[:] = 0.0
        if t >= 1.0:
            mujoco.mj_applyFT(m, d, force, np.zeros(3), d.site("RR").xpos.copy(), foot, d.qfrc_applied)
        mujoco.mj_step2(m, d)
    assert r_swing < 0.05
    assert np.abs(force_w[0, 3] - force).max() < 0.2
    assert np.abs(force_w[0, :3]).max() < 0.2
    assert contact[0].tolist() == [False, False, False, True]


@pytest.fixture(scope="module")
def standing_sim():
    """Go1 on a plane, joint PD (kp 60, kd 2). 0-1 s: settle at the home pose from z = 0.32. 1.0-1.4 s:
    shift the trunk over the FL-FR-RL triangle (feet targets -(6, 5, 0) cm in the trunk frame). 1.5-1.7 s:
    raise the RR foot target by 8 cm. Detector (fused with the plan: RR in swing from 1.5 s) and KF
    (trust = detector probability) run every step. FR carries only 19-32 N on three legs."""
    spec = mujoco.MjSpec.from_file(go1.mjcf_path())
    spec.worldbody.add_geom(type=mujoco.mjtGeom.mjGEOM_PLANE, size=[5, 5, 0.1])
    m = spec.compile()
    m.opt.timestep = DT
    d = mujoco.MjData(m)
    d.qpos[2], d.qpos[3], d.qpos[7:] = 0.32, 1.0, go1.HOME_JOINTS
    mujoco.mj_forward(m, d)
    det, kf = MomentumContactDetector(1, dt=DT), LinearKF(1, dt=DT)
    R = np.zeros((1, 3, 3))
    mujoco.mju_quat2Mat(R[0].reshape(-1), d.sensor("imu_quat").data)
    home_b = go1.foot_position_b(go1.HOME_JOINTS.reshape(1, 4, 3))[0]
    kf.reset(d.qpos[None, :3], np.zeros((1, 3)), d.qpos[:3] + (R[0] @ home_b.T).T[None])
    log = {k: [] for k in ("contact", "force_w", "p", "v", "p_true", "v_true")}
    tau = np.zeros(12)
    for k in range(2000):
        t = k * DT
        target = home_b - np.clip((t - 1.0) / 0.4, 0, 1) * np.array([0.06, 0.05, 0.0])
        target[3, 2] += np.clip((t - 1.5) / 0.2, 0, 1) * 0.08
        q_des = go1.inverse_kinematics_b(target[None])[0].ravel()
        q, qd = d.qpos[7:].copy(), d.qvel[6:].copy()
        mujoco.mju_quat2Mat(R[0].reshape(-1), d.sensor("imu_quat").data)
        plan = np.array([[1.0, 1.0, 1.0, float(t < 1.5)]])  # the gait plan, fused as in closed loop
        contact, force_w = det.update(q[None], qd[None], tau[None], R, planned_contact=plan)  # last step's tau
        gyro, acc = d.sensor("imu_gyro").data[None].copy(), d.sensor("imu_acc").data[None].copy()
        p, v = kf.update(R, gyro, acc, q[None], qd[None], det.contact_prob)
        for key, val in zip(
            log, (contact[0], force_w[0], p[0], v[0], d.qpos[:3].copy(), d.qvel[:3].copy()), strict=True
        ):
            log[key].append(val)
        tau = 60.0 * (q_des - q) - 2.0 * qd
        d.ctrl[:] = tau
        mujoco.mj_step(m, d)
    return {k: np.array(v) for k, v in log.items()}


def test_contact_detector_standing(standing_sim):
    """After settling: all feet in contact and the vertical force estimates sum to m g within 10 %."""
    s = standing_sim
    for i in range(800, 1000, 50):
        assert s["contact"][i].all()
        assert abs(s["force_w"][i, :, 2].sum() - MG) < 0.1 * MG
        assert (s["force_w"][i, :, 2] > 20.0).all()  # each foot carries a share (~31 N)


def test_contact_detector_lifted_foot(standing_sim):
    """With RR raised (1.7-2.0 s) RR is not in contact, the other three are and carry m g within 10 %."""
    s = standing_sim
    for i in range(1750, 2000, 50):
        assert s["contact"][i].tolist() == [True, True, True, False]
        assert abs(s["force_w"][i, 3, 2]) < 5.0
        assert abs(s["force_w"][i, :3, 2].sum() - MG) < 0.1 * MG


def test_kf_in_simulation(standing_sim):
    """KF fed with MuJoCo IMU/joint data and the detector's trust. Horizontal position within 1 cm and
    velocity within 5 cm/s once settled. Height is biased: the MJCF's soft foot contact (solimp 0.015..1)
    lets the loaded feet sink ~2 cm into the ground, which the flat-ground foot_radius model cannot know."""
    s = standing_sim
    sl = slice(500, 2000)
    assert np.abs(s["v"][sl] - s["v_true"][sl]).max() < 0.05
    assert np.abs(s["p"][sl, :2] - s["p_true"][sl, :2]).max() < 0.01
    assert np.abs(s["p"][sl, 2] - s["p_true"][sl, 2]).max() < 0.03

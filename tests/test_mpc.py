import numpy as np
import pytest

from resloco.control import qp
from resloco.control.mpc import ConvexMPC, MPCConfig
from resloco.robots import go1

FEET = np.array([[0.19, 0.13, 0.0], [0.19, -0.13, 0.0], [-0.19, 0.13, 0.0], [-0.19, -0.13, 0.0]])


def _standing(contact_legs=(True, True, True, True), x_perturb=None, cfg=MPCConfig(), f_res=None):
    mass, inertia, _ = go1.default_inertia()
    mpc = ConvexMPC(1, mass, inertia, cfg)
    H = cfg.horizon
    x0 = np.zeros((1, 12))
    x0[0, 2] = 0.28
    if x_perturb is not None:
        x0[0] += x_perturb
    x_ref = np.zeros((1, H, 12))
    x_ref[..., 2] = 0.28
    contact = np.broadcast_to(np.array(contact_legs), (1, H, 4)).copy()
    u = mpc.solve(x0, x_ref, FEET[None], contact, f_res)
    return mpc, u[0], mass


def test_standing_forces_sum_to_weight_and_respect_pyramid():
    mpc, u, mass = _standing()
    assert u[:, 2].sum() == pytest.approx(mass * 9.81, rel=0.02)
    mu = mpc.cfg.mu
    assert np.all(np.abs(u[:, :2]) <= mu * u[:, 2:3] + 1e-6)
    assert np.all(u[:, 2] >= -1e-9)
    np.testing.assert_allclose(u[:, 2], u[:, 2].mean(), rtol=0.1)  # symmetric stance: equal shares


def test_swing_legs_get_zero_force_and_trot_pair_carries_weight():
    _, u, mass = _standing((True, False, False, True))
    np.testing.assert_allclose(u[[1, 2]], 0.0)
    assert u[[0, 3], 2].sum() == pytest.approx(mass * 9.81, rel=0.03)


def test_pyramid_binds_when_lateral_push_is_large():
    cfg = MPCConfig(mu=0.2)
    push = np.zeros(12)
    push[7] = 3.0  # large lateral velocity error
    mpc, u, _ = _standing(x_perturb=push, cfg=cfg)
    assert np.all(np.abs(u[:, 1]) <= 0.2 * u[:, 2] + 1e-6)
    assert np.any(np.isclose(np.abs(u[:, 1]), 0.2 * u[:, 2], rtol=1e-3))


def test_residual_term_changes_forces_like_an_external_force():
    f_res = np.zeros((1, 12))
    f_res[0, 8] = -2.0  # an unmodelled downward acceleration of 2 m/s²
    _, u, mass = _standing(f_res=f_res)
    assert u[:, 2].sum() == pytest.approx(mass * (9.81 + 2.0), rel=0.02)


def _brute_force_qp(mpc, x0, x_ref, feet, contact, f_res):
    """Reference condensing: simulate the linear model column by column to build G explicitly."""
    cfg = mpc.cfg
    H, dt = cfg.horizon, cfg.dt
    M, Mphi = mpc.input_matrices(x0, feet, x_ref[:, 0, 6:9])
    B0, D = M[0, 0], M[0, 1]
    Ac = np.zeros((12, 12))
    Ac[0:3, 6:9] = np.eye(3)
    Ac[3:6, 9:12] = Mphi[0]
    A = np.eye(12) + dt * Ac
    d = dt * (np.r_[np.zeros(6), [0, 0, -9.81], np.zeros(3)] + f_res[0])
    js, ls = np.nonzero(contact[0])
    cols = [(j, leg, c) for j, leg in zip(js, ls) for c in range(3)]
    xs, x = [], x0[0].copy()
    for _ in range(H):
        x = A @ x + d
        xs.append(x)
    X_free = np.concatenate(xs)
    G = np.zeros((12 * H, len(cols)))
    for ci, (j, leg, c) in enumerate(cols):
        x = np.zeros(12)
        for k in range(H):
            x = A @ x + (dt * (B0 + j * D)[:, 3 * leg + c] if k == j else 0.0)
            G[12 * k:12 * k + 12, ci] = x
    Q = np.tile(cfg.state_weights(), H)
    Hqp = 2 * (G.T @ (Q[:, None] * G) + cfg.w_u * np.eye(len(cols)))
    counts = contact[0].sum(axis=1)[js]
    u_nom = np.zeros((len(js), 3))
    u_nom[:, 2] = mpc.mass * 9.81 / counts
    f = 2 * G.T @ (Q * (X_free - x_ref[0].ravel())) - 2 * cfg.w_u * u_nom.ravel()
    return Hqp, f, js


def test_structured_condensing_matches_brute_force():
    rng = np.random.default_rng(0)
    mass, inertia, _ = go1.default_inertia()
    mpc = ConvexMPC(1, mass, inertia, MPCConfig(warm_start=False, compiled=False))  # the numpy reference
    x0 = np.zeros((1, 12))
    x0[0, 2] = 0.28
    x0[0] += rng.normal(0, 0.05, 12)
    x_ref = np.zeros((1, 10, 12))
    x_ref[..., 2] = 0.3
    x_ref[..., 6] = 0.5
    contact = np.zeros((1, 10, 4), bool)
    contact[0, :4, [0, 3]] = True
    contact[0, 4:, [1, 2]] = True
    feet = FEET[None] + rng.normal(0, 0.02, (1, 4, 3))
    f_res = rng.normal(0, 0.5, (1, 12))
    Hbf, fbf, js = _brute_force_qp(mpc, x0, x_ref, feet, contact, f_res)
    captured = {}
    orig = qp.solve

    def spy(name, H, f, *rest):
        captured["H"], captured["f"] = H, f
        return orig(name, H, f, *rest)

    qp.solve = spy
    try:
        mpc.solve(x0, x_ref, feet, contact, f_res)
    finally:
        qp.solve = orig
    np.testing.assert_allclose(captured["H"], Hbf, rtol=1e-9, atol=1e-12)
    np.testing.assert_allclose(captured["f"], fbf, rtol=1e-9, atol=1e-10)


@pytest.mark.parametrize("solver", ["proxsuite", "osqp"])
def test_solvers_agree(solver):
    _, u_daqp, _ = _standing()
    _, u_other, _ = _standing(cfg=MPCConfig(solver=solver))
    np.testing.assert_allclose(u_other, u_daqp, atol=0.05)


def test_osqp_prints_nothing_on_a_solve_without_active_constraints():
    """osqp 1.x writes a line to C stdout on such a solve whatever ``verbose`` says; the adapter silences
    it (a user's bench or run would otherwise print one line per QP). Checked in a subprocess, whose C
    buffers are flushed at exit."""
    import subprocess
    import sys

    code = (
        "import numpy as np; from resloco.control import qp\n"
        "x, ok, _ = qp.solve('osqp', 2 * np.eye(3), -np.ones(3), np.ones((1, 3)), -10 * np.ones(3),"
        " 10 * np.ones(3), np.array([-100.0]), np.array([100.0]))\n"
        "assert ok and np.allclose(x, 0.5, atol=1e-4), x\n"
        "print('done')\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout == "done\n", out.stdout


def test_bad_config_rejected():
    with pytest.raises(ValueError, match="cvxopt"):
        MPCConfig(solver="cvxopt")
    with pytest.raises(ValueError, match="mu"):
        MPCConfig(mu=0.0)


def test_shifted_warm_start_gives_the_cold_solution_in_fewer_iterations():
    """Closed-loop trot with a pushed trunk and a tight friction belief (μ = 0.15, so the pyramid binds):
    the MPC warm-started from the previous multipliers (shifted one stage) returns the same forces as a
    cold start, and daqp needs fewer active-set iterations."""
    from dataclasses import replace

    import daqp

    from resloco.control.controller import Controller, ControllerConfig
    from resloco.control.state import RobotState
    from resloco.sim.batch import BatchSim
    from resloco.sim.world import Push, WorldConfig

    iters = {True: [], False: []}
    forces = {}
    orig = daqp.solve
    for warm in (True, False):
        def counting(*a, _w=warm, **k):
            r = orig(*a, **k)
            iters[_w].append(r[3]["iterations"])
            return r

        daqp.solve = counting
        try:
            cfg = ControllerConfig()
            cfg = replace(cfg, mpc=replace(cfg.mpc, warm_start=warm, mu=0.15, compiled=False))
            sim = BatchSim([WorldConfig(pushes=(Push(0.6, (0.0, 40.0, 0.0), 0.4),))])
            sim.reset()
            ctl = Controller(1, cfg)
            ctl.reset(RobotState.from_mujoco(sim.qpos, sim.qvel, sim.leg_bias))
            us = []
            for k in range(1200):
                tau = ctl.step(RobotState.from_mujoco(sim.qpos, sim.qvel, sim.leg_bias), np.array([[0.5, 0.0, 0.3]]))
                sim.step(tau)
                if k % 10 == 0:
                    us.append(ctl.u_w.copy())
            forces[warm] = np.array(us)
        finally:
            daqp.solve = orig
    np.testing.assert_allclose(forces[True], forces[False], atol=1e-4)
    assert np.mean(iters[True]) < 0.7 * np.mean(iters[False])


def test_reference_follows_the_commanded_arc_and_integrates_the_yaw():
    """The MPC's reference turns with the command: the velocity at each step is the command rotated by the
    yaw predicted at that step, positions integrate it, and the desired yaw integrates ω_z (held within
    max_yaw_error of the robot's yaw) instead of restarting from the measured yaw every tick."""
    from resloco.control.controller import Controller, ControllerConfig

    cfg = ControllerConfig()
    ctl = Controller(1, cfg)
    ctl.p_des_xy[:] = [0.3, -0.2]
    ctl.yaw_des[:] = 0.4
    x0 = np.zeros((1, 12))
    cmd = np.array([[1.0, 0.2, 1.0]])
    ref = ctl._reference(x0, cmd)[0]
    H, dt = cfg.mpc.horizon, cfg.mpc.dt
    t = (np.arange(H) + 1) * dt
    yaw = 0.4 + t
    np.testing.assert_allclose(ref[:, 5], yaw)
    np.testing.assert_allclose(ref[:, 6], np.cos(yaw) * 1.0 - np.sin(yaw) * 0.2)
    np.testing.assert_allclose(ref[:, 7], np.sin(yaw) * 1.0 + np.cos(yaw) * 0.2)
    np.testing.assert_allclose(ref[:, 0], 0.3 + np.cumsum(ref[:, 6]) * dt)
    np.testing.assert_allclose(ref[:, 11], 1.0)
    # the desired yaw runs ahead of a robot that does not turn, up to max_yaw_error
    from resloco.control.state import RobotState

    state = RobotState(p_w=np.array([[0.0, 0.0, 0.3]]), R_wb=np.eye(3)[None], rpy=np.zeros((1, 3)),
                       v_w=np.zeros((1, 3)), omega_b=np.zeros((1, 3)), q=np.tile(go1.HOME_JOINTS, (1, 1)),
                       qd=np.zeros((1, 12)), leg_bias=np.zeros((1, 12)))
    ctl.reset(state)
    ctl.gait.hold[:] = 0.0
    for _ in range(300):
        ctl.step(state, np.array([[0.0, 0.0, 1.0]]))
    assert ctl.yaw_des[0] - ctl.x[0, 5] == pytest.approx(cfg.max_yaw_error)


def _recorded_mpc_calls():
    """The MPC's inputs at every call of a short closed loop: settling (all feet down), trotting with
    combined commands, a faster gait from a constant phase residual; with the analytic residual (res-dyn)
    and without (vanilla-mpc)."""
    from resloco.experiments.episode import EpisodeConfig, run_episodes

    calls = {}
    orig = ConvexMPC.solve

    def spy(self, x0, x_ref, feet_w, contact, f_res=None):
        calls.setdefault(spy.name, []).append(tuple(None if a is None else np.array(a, copy=True)
                                                    for a in (x0, x_ref, feet_w, contact, f_res)))
        return orig(self, x0, x_ref, feet_w, contact, f_res)

    eps = [EpisodeConfig(cmd=(0.8, 0.2, 0.5), duration=1.2), EpisodeConfig(cmd=(0.0, 0.0, 0.0), duration=1.2),
           EpisodeConfig(cmd=(-0.5, 0.3, -0.8), duration=1.2)]
    ConvexMPC.solve = spy
    try:
        for name in ("vanilla-mpc", "res-dyn", "res-const"):
            spy.name = name
            run_episodes(eps, controller=name, record=False)
    finally:
        ConvexMPC.solve = orig
    return calls


def _replay(calls, cfg, weights):
    m, inertia, _ = go1.default_inertia()
    mpc = ConvexMPC(3, m, inertia, cfg)
    if weights is not None:
        mpc.set_weights(weights)
    return np.array([mpc.solve(*c) for c in calls]), mpc


@pytest.mark.parametrize("ldp", [False, True])
@pytest.mark.parametrize("randomised_weights", [False, True])
def test_compiled_mpc_gives_the_numpy_forces(randomised_weights, ldp):
    from dataclasses import replace

    calls = _recorded_mpc_calls()
    weights = np.array([[20, 15, 0.1, 0.25], [10, 10, 0.3, 0.3], [30, 12, 0.2, 0.15]]) if randomised_weights else None
    patterns = set()
    for name, cs in calls.items():
        for c in cs:
            patterns |= {c[3][n].tobytes() for n in range(3)}
        ref, a = _replay(cs, MPCConfig(compiled=False), weights)
        got, b = _replay(cs, MPCConfig(compiled=True, ldp=ldp), weights)
        scale = np.abs(ref).max(axis=(2, 3), keepdims=True) + 1.0
        assert np.abs(got - ref).max() / scale.min() < 1e-9, name
        assert b.stats.failures == a.stats.failures == 0
        np.testing.assert_allclose(b._lam, a._lam, atol=1e-9 * np.abs(a._lam).max())  # the warm starts agree
        if name == "res-dyn":  # a fault in one gain shows
            bad, _ = _replay(cs, replace(MPCConfig(compiled=True, ldp=ldp), w_u=1.01e-5), weights)
            assert np.abs(bad - ref).max() / scale.min() > 1e-6
    assert len(patterns) >= 5  # settling, trot switches inside the horizon, the faster gait's


def test_live_products_are_the_full_tables_entries_bit_for_bit():
    """The compiled tick reads only the eight live products M_tᵀ Q M_u, computed on the rows where M_t
    and M_u can be nonzero; the other eight vanish for the real input matrices of random states."""
    from resloco.control.mpc_kernel import LIVE_TU, live_products

    rng = np.random.default_rng(3)
    N = 40
    mass, inertia, _ = go1.default_inertia()
    mpc = ConvexMPC(N, mass, inertia)
    x0 = np.zeros((N, 12))
    x0[:, 0:3] = rng.normal(0.0, 0.3, (N, 3))
    x0[:, 3:6] = rng.normal(0.0, 0.3, (N, 3))
    feet = x0[:, None, 0:3] + rng.normal(0.0, 0.2, (N, 4, 3))
    M, _ = mpc.input_matrices(x0, feet, rng.normal(0.0, 1.0, (N, 3)))
    QM = rng.uniform(0.1, 30.0, (N, 1, 12, 1)) * M
    full = np.matmul(np.swapaxes(M, 2, 3)[:, :, None], QM[:, None]).reshape(N, 16, 12, 12)
    np.testing.assert_array_equal(live_products(M, QM), full[:, LIVE_TU].transpose(0, 2, 3, 1))
    assert np.abs(full[:, LIVE_TU]).max() > 1.0
    assert not np.delete(full, LIVE_TU, axis=1).any()

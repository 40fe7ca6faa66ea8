import numpy as np
import pytest

from resloco.control.swing import swing_reference
from resloco.planning.footstep import FootstepConfig, plan_footholds
from resloco.planning.gait import GaitConfig, GaitScheduler

TROT = GaitConfig("trot", 0.3, 0.3, settle_time=0.0)


def test_trot_phases_alternate_diagonals():
    g = GaitScheduler(1, TROT)
    assert g.stance[0].tolist() == [True, False, False, True]
    for _ in range(300):
        g.step(0.001)
    assert g.stance[0].tolist() == [False, True, True, False]
    assert np.all(g.phase < 0.01)


def test_phase_residual_advances_the_leg():
    a, b = GaitScheduler(1, TROT), GaitScheduler(1, TROT)
    a.step(0.01)
    b.step(0.01, dphi=np.array([[0.1, 0, 0, 0]]))
    assert b.phase[0, 0] == pytest.approx(a.phase[0, 0] + 0.1)
    assert b.phase[0, 1] == pytest.approx(a.phase[0, 1])


def test_contact_plan_switches_when_segment_ends():
    g = GaitScheduler(1, TROT)
    for _ in range(250):  # 50 ms of stance left for FL/RR
        g.step(0.001)
    plan = g.contact_plan(10, 0.01)[0]
    assert plan.shape == (10, 4)
    assert plan[:5, 0].all() and not plan[5:, 0].any()
    assert (~plan[:5, 1]).all() and plan[5:, 1].all()
    stand = GaitScheduler(2, GaitConfig("stand")).contact_plan(10, 0.01)
    assert stand.all()


def test_settling_holds_all_feet_then_starts_the_trot():
    g = GaitScheduler(1, GaitConfig("trot", 0.3, 0.3, settle_time=0.05))
    assert g.stance.all()
    plan = g.contact_plan(10, 0.01)[0]
    assert plan[:5].all()  # settling for 50 ms
    assert plan[5:, 0].all() and not plan[5:, 1].any()  # then FR/RL lift off
    switched = np.zeros((1, 4), bool)
    for _ in range(50):
        switched |= g.step(0.001)
    assert g.stance[0].tolist() == [True, False, False, True]
    assert switched[0].tolist() == [False, True, True, False]
    assert np.allclose(g.phase[0], [0.0, 0.0, 0.0, 0.0])  # phases waited


def test_settling_extends_while_unsettled_up_to_settle_max():
    g = GaitScheduler(2, GaitConfig("trot", 0.3, 0.3, settle_time=0.05, settle_max=0.08))
    unsettled = np.array([True, False])
    for _ in range(200):
        g.extend_hold(unsettled, 0.001)
        g.step(0.001)
        if not (g.hold > 1e-9).any():
            break
    assert g.held[0] == pytest.approx(0.08, abs=1.5e-3)  # held on to settle_max
    assert g.held[1] == pytest.approx(0.05, abs=1.5e-3)  # settled: the nominal settle_time
    with pytest.raises(ValueError, match="settle_max"):
        GaitConfig(settle_time=0.5, settle_max=0.2)


def test_unknown_gait_rejected():
    with pytest.raises(ValueError, match="gallop"):
        GaitConfig("gallop")


def test_swing_end_points_and_velocities():
    p0 = np.array([[0.0, 0.0, 0.02]])
    p1 = np.array([[0.2, -0.1, 0.05]])
    for xy_end in (1.0, 0.7):
        pos0, vel0 = swing_reference(p0, p1, np.array([0.0]), 0.08, 0.3, xy_end)
        pos1, vel1 = swing_reference(p0, p1, np.array([1.0]), 0.08, 0.3, xy_end)
        np.testing.assert_allclose(pos0, p0, atol=1e-12)
        np.testing.assert_allclose(pos1, p1, atol=1e-12)
        np.testing.assert_allclose(vel0, 0, atol=1e-12)
        np.testing.assert_allclose(vel1, 0, atol=1e-12)
        mid, _ = swing_reference(p0, p1, np.array([0.5]), 0.08, 0.3, xy_end)
        assert mid[0, 2] == pytest.approx(0.05 + 0.08)
        # velocity is the time derivative of position
        s = np.linspace(0.05, 0.95, 19)
        h = 1e-6
        pa, _ = swing_reference(p0, p1, s - h, 0.08, 0.3, xy_end)
        pb, v = swing_reference(p0, p1, s + h, 0.08, 0.3, xy_end)
        _, v = swing_reference(p0, p1, s, 0.08, 0.3, xy_end)
        np.testing.assert_allclose(v, (pb - pa) / (2 * h) / 0.3, atol=1e-4)


def test_footholds_symmetric_for_symmetric_state():
    p = plan_footholds(np.array([[0.0, 0.0, 0.3]]), np.zeros(1), np.array([[0.4, 0.0, 0.0]]),
                       np.array([[0.5, 0.0, 0.0]]), np.full((1, 4), 0.15), 0.3, np.zeros((1, 4)),
                       FootstepConfig())[0]
    # left/right mirror: FL <-> FR, RL <-> RR
    np.testing.assert_allclose(p[0, [0, 2]], p[1, [0, 2]], atol=1e-12)
    np.testing.assert_allclose(p[0, 1], -p[1, 1], atol=1e-12)
    np.testing.assert_allclose(p[2, 1], -p[3, 1], atol=1e-12)
    # neutral point of the inverted pendulum, v·tanh(ωT/2)/ω ahead of the hip (ω = √(g/z)), plus the
    # capture-point feedback k·(v − v_des), plus v_des·t
    w = np.sqrt(9.81 / 0.3)
    expected_dx = 0.4 * np.tanh(w * 0.15) / w + FootstepConfig().k_cp * (0.4 - 0.5) + 0.5 * 0.15
    assert p[0, 0] - 0.1881 == pytest.approx(expected_dx)


def test_footstep_residual_is_added():
    args = (np.array([[0.0, 0.0, 0.3]]), np.zeros(1), np.zeros((1, 3)), np.zeros((1, 3)),
            np.full((1, 4), 0.15), 0.3, np.zeros((1, 4)))
    base = plan_footholds(*args)
    res = np.zeros((1, 4, 3))
    res[0, 2] = [0.03, -0.02, 0.0]
    moved = plan_footholds(*args, residual_w=res)
    np.testing.assert_allclose(moved - base, res, atol=1e-12)


def test_phase_rate_residual_shortens_the_planned_segment():
    """With a residual phase rate the predicted time to the switch (and the MPC's contact plan) follow the
    shortened segment: the switch happens when time_left said it would."""
    g = GaitScheduler(1, TROT)
    dphi = np.full((1, 4), 0.01)  # per 10 ms tick, on top of the nominal 1/30
    g.rate_residual = dphi / 0.01
    T_eff = 1.0 / (1.0 / 0.3 + 1.0)
    np.testing.assert_allclose(g.effective_duration(True), T_eff)
    for k in range(150):
        g.step(0.001, dphi if k % 10 == 0 else None)
    predicted = g.time_left[0, 0]
    assert predicted == pytest.approx((1.0 - g.phase[0, 0]) * T_eff)
    plan = g.contact_plan(10, 0.01)[0]
    n_steps = 0
    while g.stance[0, 0]:
        g.step(0.001, dphi if (150 + n_steps) % 10 == 0 else None)
        n_steps += 1
    assert abs(n_steps * 0.001 - predicted) < 0.011  # δΦ arrives in 10 ms lumps
    first_swing = int(np.argmin(plan[:, 0])) if not plan[:, 0].all() else 10
    assert abs(first_swing * 0.01 - predicted) <= 0.011


def test_per_leg_stance_time_matches_the_scalar_one():
    args = (np.array([[0.1, -0.2, 0.3]]), np.array([0.3]), np.array([[0.6, 0.1, 0.0]]),
            np.array([[0.8, 0.0, 0.4]]), np.array([[0.1, 0.25, 0.25, 0.1]]))
    scalar = plan_footholds(*args, 0.3, np.zeros((1, 4)), FootstepConfig())
    per_leg = plan_footholds(*args, np.full((1, 4), 0.3), np.zeros((1, 4)), FootstepConfig())
    np.testing.assert_allclose(per_leg, scalar, atol=1e-12)
    short = plan_footholds(*args, np.array([[0.2, 0.3, 0.3, 0.3]]), np.zeros((1, 4)), FootstepConfig())
    np.testing.assert_allclose(short[0, 1:], scalar[0, 1:], atol=1e-12)
    assert short[0, 0, 0] < scalar[0, 0, 0]  # a shorter stance needs a shorter Raibert step


def test_lip_neutral_point_is_shorter_than_raibert_and_makes_the_pendulum_symmetric():
    """The LIP neutral offset puts the CoM over the foot at mid-stance: integrating the pendulum
    x'' = ω² (x − p) from the touchdown state over one stance returns the same speed."""
    from dataclasses import replace

    v, T, z = 0.5, 0.3, 0.3
    args = (np.array([[0.0, 0.0, z]]), np.zeros(1), np.array([[v, 0.0, 0.0]]), np.array([[v, 0.0, 0.0]]),
            np.zeros((1, 4)), T, np.zeros((1, 4)))
    cfg = FootstepConfig(k_cp=0.0)
    lip = plan_footholds(*args, cfg)[0, 0, 0] - 0.1881
    raibert = plan_footholds(*args, replace(cfg, lip_neutral=False))[0, 0, 0] - 0.1881
    assert raibert == pytest.approx(0.5 * T * v)
    assert 0.7 * raibert < lip < 0.9 * raibert
    w2, x, xd, dt = 9.81 / z, -lip, v, 1e-5  # CoM relative to the foot, touching down now
    for _ in range(int(round(T / dt))):
        xd += w2 * x * dt
        x += xd * dt
    assert xd == pytest.approx(v, rel=2e-3)
    assert x == pytest.approx(lip, rel=2e-3)


def test_reset_mask_helpers():
    """None resets every world, a mask its rows only; a mask of the wrong length is refused by name."""
    from resloco.batch import world_mask, zero_rows

    assert world_mask(None, 3).tolist() == [True, True, True]
    a, b = np.ones((3, 2)), np.ones(3, dtype=bool)
    zero_rows(world_mask([True, False, True], 3), a, b)
    assert a.tolist() == [[0, 0], [1, 1], [0, 0]] and b.tolist() == [False, True, False]
    with pytest.raises(ValueError, match=r"shape \(2,\).*\(3,\)"):
        world_mask([True, False], 3)

import mujoco
import numpy as np

from resloco.robots import go1


def _random_q(rng, n=5):
    return go1.HOME_JOINTS.reshape(1, 4, 3) + rng.normal(0, 0.3, (n, 4, 3))


def test_foot_position_matches_mujoco_sites():
    m = mujoco.MjModel.from_xml_path(go1.mjcf_path())
    d = mujoco.MjData(m)
    q = _random_q(np.random.default_rng(1), 1)[0]
    d.qpos[:] = 0
    d.qpos[2], d.qpos[3] = 0.5, 1.0
    d.qpos[7:] = q.ravel()
    mujoco.mj_forward(m, d)
    fk = go1.foot_position_b(q[None])[0]
    for i, leg in enumerate(go1.LEG_ORDER):
        np.testing.assert_allclose(fk[i], d.site(leg).xpos - d.qpos[:3], atol=1e-9)


def test_jacobian_matches_finite_differences():
    q = _random_q(np.random.default_rng(2))
    J = go1.foot_jacobian_b(q)
    eps = 1e-6
    for j in range(3):
        dq = np.zeros(3)
        dq[j] = eps
        num = (go1.foot_position_b(q + dq) - go1.foot_position_b(q - dq)) / (2 * eps)
        np.testing.assert_allclose(J[..., :, j], num, atol=1e-7)


def test_inverse_kinematics_round_trip():
    q = _random_q(np.random.default_rng(3), 20)
    q[..., 2] = np.clip(q[..., 2], -2.6, -0.9)  # knee-backward branch
    back = go1.inverse_kinematics_b(go1.foot_position_b(q))
    np.testing.assert_allclose(back, q, atol=1e-8)


def test_composite_inertia_is_whole_robot():
    mass, inertia, com = go1.default_inertia()
    assert 12.5 < mass < 13.0
    assert np.allclose(inertia, inertia.T)
    assert np.all(np.linalg.eigvalsh(inertia) > 0.1)  # several times the trunk's own
    assert np.linalg.norm(com) < 0.05


def test_foot_kinematics_shares_trigonometry_exactly():
    """The fused call the controller uses equals the two separate calls bit for bit."""
    q = np.random.default_rng(3).uniform(-1.5, 1.5, (7, 4, 3))
    pb, J = go1.foot_kinematics_b(q)
    assert np.array_equal(pb, go1.foot_position_b(q))
    assert np.array_equal(J, go1.foot_jacobian_b(q))

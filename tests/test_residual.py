import numpy as np
import pytest

from resloco.control.controller import ControllerConfig
from resloco.experiments.episode import EpisodeConfig, run_episodes
from resloco.planning.gait import GaitConfig
from resloco.residual.dynamics import AnalyticResidual, LowPass, iir_coefficient
from resloco.robots import go1
from resloco.sim.world import Push, WorldConfig


def test_filter_step_response_is_exponential():
    fc, fs = 10.0, 1000.0
    lp = LowPass(1, 1, fc=fc, fs=fs)
    t = np.arange(1, 301) / fs
    y = np.array([lp(np.ones((1, 1)))[0, 0] for _ in t])
    np.testing.assert_allclose(y, 1.0 - np.exp(-2 * np.pi * fc * t), atol=1e-12)
    assert iir_coefficient(fc, fs) == pytest.approx(np.exp(-2 * np.pi * fc / fs))
    with pytest.raises(ValueError, match="F_c"):
        iir_coefficient(0.0, fs)


def test_residual_is_zero_when_the_nominal_model_is_exact():
    """Integrate the nominal SRBM with forward Euler: the analytic residual must vanish."""
    from resloco.control.srbd import nominal_derivative

    mass, inertia, _ = go1.default_inertia()
    rd = AnalyticResidual(2, mass, inertia, dt=0.001)
    rng = np.random.default_rng(0)
    x = np.zeros((2, 12))
    x[:, 2] = 0.28
    feet = np.array([[0.19, 0.13, 0], [0.19, -0.13, 0], [-0.19, 0.13, 0], [-0.19, -0.13, 0]])[None].repeat(2, 0)
    for _ in range(50):
        u = np.zeros((2, 4, 3))
        u[..., 2] = mass * 9.81 / 4 + rng.normal(0, 5, (2, 4))
        rd.observe(x, u, feet)
        x = x + 0.001 * nominal_derivative(x, u, feet, mass, inertia)
    rd.observe(x, u, feet)
    assert np.abs(rd.raw).max() < 1e-6


def _stand(world: WorldConfig, duration: float):
    cfg = ControllerConfig(gait=GaitConfig("stand"))
    return run_episodes([EpisodeConfig(world=world, cmd=(0, 0, 0), duration=duration)], controller="res-dyn",
                        ctrl_cfg=cfg)[0]


def test_residual_small_when_standing_still():
    res = _stand(WorldConfig(), 2.0)
    tr = res["trace"]
    late = tr["t"] > 1.5  # the rotational rows settle at 3 Hz
    assert res["summary"]["success"]
    assert np.abs(tr["f_res"][late, 6:9]).max() < 0.3  # m/s²
    assert np.abs(tr["f_res"][late, 9:12]).max() < 1.5  # rad/s²


def test_constant_side_force_converges_to_force_over_mass():
    force = 30.0
    res = _stand(WorldConfig(pushes=(Push(0.5, (0.0, force, 0.0), 10.0),)), 1.5)
    tr = res["trace"]
    assert res["summary"]["success"]
    mass = go1.default_inertia()[0]
    after = (tr["t"] > 0.9) & (tr["t"] < 1.5)  # 0.4 s after the force starts
    np.testing.assert_allclose(tr["f_res"][after, 7], force / mass, rtol=0.15)
    assert np.abs(tr["f_res"][after, 6]).max() < 0.5


def test_constant_policy_checkpoint_rejects_out_of_range_actions(tmp_path):
    import pytest

    from resloco.residual.footstep import write_constant_policy

    with pytest.raises(ValueError, match="out of range"):
        write_constant_policy(str(tmp_path / "p.pt"), phase_action=1.5)


def test_shipped_checkpoints_load_and_run_from_any_working_directory(tmp_path, monkeypatch):
    from resloco.controllers import DEFAULT_POLICY, DEFAULT_RD
    from resloco.experiments.episode import EpisodeConfig, run_episodes

    monkeypatch.chdir(tmp_path)
    ep = EpisodeConfig(cmd=(0.5, 0.0, 0.0), duration=1.5)
    for ctl, rd in (("res-all", "analytic"), ("res-dyn", "learned"), ("baseline-RL", "analytic")):
        s = run_episodes([ep], controller=ctl, rd=rd)[0]
        assert s["summary"]["success"], (ctl, rd)
        assert s["trace"]["v_h"][-30:, 0].mean() > 0.2  # it walks
    assert DEFAULT_POLICY.startswith("/") and DEFAULT_RD.startswith("/")

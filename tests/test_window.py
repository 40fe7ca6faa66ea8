"""The online sliding-window residual (resdyn-window)."""

import numpy as np
import pytest

from resloco.control.srbd import nominal_derivative
from resloco.residual.window import NUM_FEATURES, WindowConfig, WindowResidual, features, ridge_fit
from resloco.robots import go1


def test_ridge_fit_recovers_a_linear_map():
    rng = np.random.default_rng(0)
    n, w, d = 3, 60, 4
    phi = np.c_[np.ones((n * w, 1)), rng.normal(size=(n * w, NUM_FEATURES - 1))].reshape(n, w, NUM_FEATURES)
    theta = rng.normal(size=(n, NUM_FEATURES, d))
    y = np.einsum("nwf,nfd->nwd", phi, theta) + 1e-3 * rng.normal(size=(n, w, d))
    got = ridge_fit(phi, y, np.full(n, w), ridge=1e-6)
    np.testing.assert_allclose(got, theta, atol=2e-3)
    # unused slots (zeros) past the count change nothing
    pad = np.concatenate([phi, np.zeros((n, 10, NUM_FEATURES))], axis=1)
    ypad = np.concatenate([y, np.zeros((n, 10, d))], axis=1)
    np.testing.assert_allclose(ridge_fit(pad, ypad, np.full(n, w), 1e-6), got, atol=1e-9)


def _simulate(disturbance, seconds=1.5, dt=0.001):
    """Euler-integrate the nominal SRBM plus a known disturbance d(x) on v̇, with a sinusoidal vertical
    and lateral force so that the velocity moves; feed WindowResidual at every step. The rotational rows
    get a disturbance too (the torque cancelled), which the window's rotational mean absorbs."""
    mass, inertia, _ = go1.default_inertia()
    rd = WindowResidual(1, mass, inertia, dt=dt, cfg=WindowConfig(ridge=1e-4))
    x = np.zeros((1, 12))
    x[0, 2] = 0.3
    feet = np.array([[[0.2, 0.15, 0.0], [0.2, -0.15, 0.0], [-0.2, 0.15, 0.0], [-0.2, -0.15, 0.0]]])
    inv = np.linalg.inv(inertia)
    for k in range(int(seconds / dt)):
        t = k * dt
        u = np.zeros((1, 4, 3))
        u[0, :, 2] = mass * 9.81 / 4 * (1.0 + 0.2 * np.sin(2 * np.pi * 3 * t))
        u[0, :, 1] = 5.0 * np.sin(2 * np.pi * 2 * t)
        rd.observe(x, u, feet)
        xd = nominal_derivative(x, u, feet, mass, inertia, inv)
        xd[:, 6:9] += disturbance(x)
        xd[:, 9:12] = 0.0  # and one that cancels the forces' torques: the trunk keeps its attitude
        x = x + dt * xd
    return rd, x, u


def test_window_recovers_a_constant_discrepancy():
    d = np.array([0.8, -1.5, 2.0])
    rd, x, _ = _simulate(lambda x: d[None])
    np.testing.assert_allclose(rd.value()[0, 6:9], d, atol=1e-6)
    assert np.all(np.isfinite(rd.value()))


def test_window_recovers_a_linear_discrepancy_in_the_velocity():
    # a drag-like discrepancy: v̇_y gets −4·v_y + 0.5 (v_y oscillates with the lateral force)
    rd, x, u = _simulate(lambda x: np.c_[np.zeros(1), -4.0 * x[:, 7] + 0.5, np.zeros(1)])
    want = -4.0 * x[0, 7] + 0.5
    assert abs(x[0, 7]) > 1e-3  # the state moved, so the slope is identifiable
    assert rd.value()[0, 7] == pytest.approx(want, abs=0.03)
    # the fitted slope on the (scaled) v_y feature: −4 m/s² per m/s = −2 per 0.5 m/s
    mass = go1.default_inertia()[0]
    theta = ridge_fit(rd.phi, rd.y, np.minimum(rd.count, rd.size), 1e-4)[0]
    assert theta[4, 7] == pytest.approx(-2.0, abs=0.1)
    assert features(x, u, mass).shape == (1, NUM_FEATURES)


def test_window_estimates_a_constant_push_in_simulation():
    from resloco.experiments.episode import EpisodeConfig, run_episodes
    from resloco.sim.world import Push, WorldConfig

    force = 25.0
    ep = EpisodeConfig(world=WorldConfig(pushes=(Push(1.0, (0.0, force, 0.0), 3.0),)), cmd=(0.0, 0.0, 0.0),
                       duration=3.0)
    res = {c: run_episodes([ep], controller=c)[0] for c in ("resdyn-window", "res-dyn")}
    for c, r in res.items():
        assert r["summary"]["success"], c
    tr_w, tr_a = res["resdyn-window"]["trace"], res["res-dyn"]["trace"]
    late = (tr_w["t"] > 2.0) & (tr_w["t"] < 3.0)
    est_w = tr_w["f_res"][late, 7].mean()
    est_a = tr_a["f_res"][late, 7].mean()
    mass = go1.default_inertia()[0]
    assert est_w > 0.5 * force / mass  # the push, in the direction it acts
    assert est_w == pytest.approx(est_a, rel=0.3)  # as the filtered analytic residual sees it
    before = tr_w["t"] < 0.95
    assert np.abs(tr_w["f_res"][before, 7]).mean() < 0.3 * force / mass


def test_lagged_correlation_finds_a_known_lag():
    from resloco.experiments.rd_compare import lagged_correlation

    t = np.arange(0, 5, 0.01)
    a = np.sin(2 * np.pi * 0.7 * t)
    b = np.sin(2 * np.pi * 0.7 * (t - 0.12))  # b trails a by 0.12 s
    r0, lag = lagged_correlation(a, b, 0.01)
    assert lag == pytest.approx(0.12, abs=0.011) and r0 < 0.9


def test_rd_compare_against_the_window_runs_both_on_the_same_run(tmp_path):
    from dataclasses import replace

    from resloco.experiments.rd_compare import rd_compare_experiment
    from resloco.experiments.robustness import RobustnessScenario

    sc = replace(RobustnessScenario(), t_payload=1.5, t_pushes=(2.5,), directions=((0.0, 1.0),), duration=3.2)
    rep = rd_compare_experiment(str(tmp_path), estimator="ground-truth", scenario=sc, against="window")
    r, lag = rep["correlation_and_lag_s"]["v̇_z"]
    assert r > 0.5 and abs(lag) < 0.5  # both see the payload's weight
    assert (tmp_path / "rd_compare.png").exists()

"""π_RD: history windows, the supervised fit on a dataset with a known answer, the deployed module in the
closed loop, and the ONNX export's parity with PyTorch."""

import os

import numpy as np
import pytest
import torch

from resloco.learn.dataset import DatasetWriter
from resloco.learn.fit_rd import FitConfig, episode_windows, fit_rd, previous_in_episode, r2_rmse
from resloco.residual.learned import F_SLOT, OBS_RD_DIM, LearnedResidual, make_net


def test_episode_windows_stay_inside_their_episode():
    # two interleaved episodes (as the writer stores them: one row per env per tick)
    episode = np.array([7, 3, 7, 3, 7, 3])
    tick = np.array([0, 0, 1, 1, 2, 2])
    order, win = episode_windows(episode, tick, history=2)
    np.testing.assert_array_equal(episode[order], [3, 3, 3, 7, 7, 7])
    np.testing.assert_array_equal(tick[order], [0, 1, 2, 0, 1, 2])
    np.testing.assert_array_equal(win, [[0, 0, 0], [1, 0, 0], [2, 1, 0], [3, 3, 3], [4, 3, 3], [5, 4, 3]])
    prev = previous_in_episode(np.arange(6, dtype=float)[:, None], episode[order])
    np.testing.assert_array_equal(prev[:, 0], [0, 0, 1, 0, 3, 4])


def test_r2_and_rmse_by_hand():
    true = np.array([[0.0, 1.0], [2.0, 1.0], [4.0, 3.0]])
    r2, rmse = r2_rmse(true + np.array([[1.0, 0.0]]), true)
    np.testing.assert_allclose(rmse, [1.0, 0.0])
    np.testing.assert_allclose(r2, [1.0 - 3.0 / 8.0, 1.0])


def _synthetic_dataset(root: str, episodes: int = 120, ticks: int = 60, seed: int = 0):
    """Label = a fixed linear map of the current frame's torques plus a lag of the previous label:
    learnable from o_RD alone, so a correct pipeline reaches R² near 1."""
    rng = np.random.default_rng(seed)
    A = rng.standard_normal((12, 12)) * 0.5
    w = DatasetWriter(root, 0, chunk_size=2000)
    for e in range(episodes):
        f_prev = np.zeros(12)
        tau = np.zeros(12)
        for k in range(ticks):
            tau = 0.8 * tau + 0.6 * rng.standard_normal(12)
            obs = np.r_[rng.standard_normal(OBS_RD_DIM - 24) * 0.3, tau, f_prev]
            f = A @ tau + 0.3 * f_prev
            w.add(obs[None], f[None], np.array([e]), np.array([k]))
            f_prev = f
    w.flush()


def test_fit_rd_recovers_a_learnable_residual_and_resumes(tmp_path):
    root = str(tmp_path / "ds")
    _synthetic_dataset(root)
    out = str(tmp_path / "fit")
    cfg = FitConfig(dataset=root, history=1, epochs=3, samples_per_epoch=20_000, batch_size=256, lr=3e-3,
                    val_fraction=0.2, closed_loop_episodes=20)
    m = fit_rd(cfg, out, progress=False)
    assert m["train_samples"] + m["heldout_samples"] == 120 * 60
    assert m["heldout_episodes"] == 24
    assert min(m["r2_teacher_forced"].values()) > 0.9
    assert min(m["r2_closed_loop"].values()) > 0.8
    for f in ("checkpoint.pt", "last.pt", "curve.csv", "curve.png", "metrics.json", "config.json"):
        assert os.path.exists(os.path.join(out, f))
    m2 = fit_rd(FitConfig(**{**cfg.__dict__, "epochs": 4}), out, resume=True, progress=False)
    assert m2["epochs_run"] == 4
    with pytest.raises(ValueError, match="resume"):
        fit_rd(cfg, str(tmp_path / "none"), resume=True, progress=False)


def test_fit_rd_halves_the_rate_on_a_plateau_and_resume_can_set_it(tmp_path):
    import csv

    root = str(tmp_path / "ds")
    _synthetic_dataset(root, episodes=40, ticks=40)
    out = str(tmp_path / "fit")
    cfg = FitConfig(dataset=root, history=1, epochs=6, samples_per_epoch=2_000, batch_size=256, lr=3e-2,
                    val_fraction=0.2, closed_loop_episodes=8, patience=100, lr_plateau=1)
    fit_rd(cfg, out, progress=False)
    with open(os.path.join(out, "curve.csv")) as f:
        rows = list(csv.DictReader(f))
    lr = [float(r["lr"]) for r in rows]
    val = [float(r["val_loss"]) for r in rows]
    assert lr[0] == 3e-2
    for k in range(1, len(rows)):
        worse = val[k - 1] >= min(val[:k - 1], default=float("inf"))  # epoch k-1 did not improve
        assert lr[k] == (lr[k - 1] / 2 if worse else lr[k - 1])
    fit_rd(FitConfig(**{**cfg.__dict__, "epochs": 8}), out, resume=True, progress=False, resume_lr=1e-4)
    with open(os.path.join(out, "curve.csv")) as f:
        rows = list(csv.DictReader(f))
    assert len(rows) == 8 and float(rows[6]["lr"]) == 1e-4


def _zero_rd_checkpoint(path: str, history: int = 2) -> None:
    """A π_RD whose output is 0 everywhere (last layer zero): the learned module must then leave the
    nominal controller as it is."""
    net = make_net(history)
    with torch.no_grad():
        net.mlp[-1].weight.zero_()
        net.mlp[-1].bias.zero_()
    torch.save({"state_dict": net.state_dict(), "history": history, "hidden_dims": [256, 128]}, path)


def test_learned_module_runs_at_the_mpc_rate_on_estimated_state(tmp_path):
    from resloco.experiments.episode import EpisodeConfig, run_episodes
    from resloco.sim.world import WorldConfig

    ck = str(tmp_path / "rd.pt")
    _zero_rd_checkpoint(ck)
    ep = EpisodeConfig(world=WorldConfig(), cmd=(0.3, 0.0, 0.0), duration=2.5)
    res = run_episodes([ep], controller="res-dyn", estimator="kf", rd="learned", rd_checkpoint=ck)[0]
    assert res["summary"]["success"]
    assert res["summary"]["rms_vel_error"] < 0.2
    np.testing.assert_allclose(res["trace"]["f_res"], 0.0, atol=1e-6)


def test_learned_module_feeds_back_its_output(tmp_path):
    from resloco.control.state import RobotState

    ck = str(tmp_path / "rd.pt")
    net = make_net(1)
    with torch.no_grad():
        net.mlp[-1].bias.fill_(0.5)
    torch.save({"state_dict": net.state_dict(), "history": 1, "hidden_dims": [256, 128]}, ck)

    class Ctl:
        last_tau = np.ones((2, 12))

    rd = LearnedResidual(ck, 2, Ctl(), decimation=3)
    rd.reset()
    st = RobotState(p_w=np.zeros((2, 3)), R_wb=np.tile(np.eye(3), (2, 1, 1)), rpy=np.zeros((2, 3)),
                    v_w=np.zeros((2, 3)), omega_b=np.zeros((2, 3)), q=np.zeros((2, 12)), qd=np.zeros((2, 12)),
                    leg_bias=np.zeros((2, 12)), acc_b=np.tile([0.0, 0.0, 9.81], (2, 1)))
    rd.observe(None, None, None, st)  # tick 0: evaluates with f̂_prev = 0 and a history of copies
    f0 = rd.value()
    np.testing.assert_allclose(rd.hist[:, 0], rd.hist[:, 1])
    assert np.all(rd.hist[:, 0, F_SLOT] == 0.0)
    rd.observe(None, None, None, st)
    rd.observe(None, None, None, st)
    np.testing.assert_array_equal(rd.value(), f0)  # no new evaluation between MPC ticks
    rd.observe(None, None, None, st)  # tick 3: its own previous output is the newest frame's f̂ slot
    np.testing.assert_allclose(rd.hist[:, 0, F_SLOT], f0, atol=1e-6)
    with torch.inference_mode():
        ref = net(torch.from_numpy(rd.hist.reshape(2, -1).astype(np.float32))).numpy()
    np.testing.assert_allclose(rd.value(), ref, atol=1e-5)
    assert rd.hist.shape == (2, 2, OBS_RD_DIM)


def test_onnx_export_matches_pytorch(tmp_path):
    from resloco.deploy import OnnxModule, export_onnx, parity
    from resloco.learn.env import EnvConfig
    from resloco.learn.train import PPOConfig, TrainConfig, train
    from resloco.sim.randomize import RandomizationRanges

    flat = RandomizationRanges(terrain_kinds=("flat",), terrain_probs=(1.0,))
    run = str(tmp_path / "run")
    train(TrainConfig(env=EnvConfig(num_envs=2, seed=4, ranges=flat), ppo=PPOConfig(num_steps_per_env=4),
                      iterations=1, workers=1, save_every=1, val_every=0), run, progress=False)
    policy = os.path.join(run, "checkpoint.pt")
    rd = str(tmp_path / "rd.pt")
    net = make_net(2)
    with torch.no_grad():
        net.in_std.fill_(2.0)
        net.out_mean.fill_(0.3)
    torch.save({"state_dict": net.state_dict(), "history": 2, "hidden_dims": [256, 128]}, rd)
    paths = export_onnx(str(tmp_path / "onnx"), policy=policy, rd=rd)
    diffs = parity(paths, policy=policy, rd=rd)
    assert diffs["pi_rf"] < 1e-5 and diffs["pi_rd"] < 1e-4
    dp, dphi = OnnxModule(paths["pi_rf"])(np.zeros((3, 113)))
    assert dp.shape == (3, 12) and dphi.shape == (3, 4)
    assert np.all(np.abs(dp) <= np.tile([0.1, 0.1, 0.03], 4) + 1e-6)
    with pytest.raises(ValueError, match="does not exist"):
        OnnxModule(str(tmp_path / "missing.onnx"))


def test_rd_compare_runs_the_learned_module_beside_the_analytic_one(tmp_path):
    from resloco.experiments.rd_compare import rd_compare_experiment
    from resloco.experiments.robustness import RobustnessScenario

    ck = str(tmp_path / "rd.pt")
    _zero_rd_checkpoint(ck)
    sc = RobustnessScenario(payload_mass=3.0, t_payload=0.8, t_pushes=(1.4,), directions=((0.0, 1.0),),
                            duration=2.0)
    rep = rd_compare_experiment(str(tmp_path / "cmp"), rd_checkpoint=ck, estimator="kf", scenario=sc)
    assert rep["summary"]["success"]
    assert os.path.exists(tmp_path / "cmp" / "rd_compare.png")
    # the shadow predicts 0; the analytic residual sees the payload, so they disagree in phase B
    assert rep["phases"]["B"]["v̇_z"] > 0.5


def test_no_feedback_fit_zeroes_the_previous_output_everywhere(tmp_path):
    from resloco.control.state import RobotState

    root = str(tmp_path / "ds")
    _synthetic_dataset(root, episodes=40, ticks=30)
    out = str(tmp_path / "fit")
    cfg = FitConfig(dataset=root, history=1, epochs=2, samples_per_epoch=5_000, batch_size=256, lr=3e-3,
                    val_fraction=0.25, closed_loop_episodes=10, feedback=False)
    m = fit_rd(cfg, out, progress=False)
    # measurements only: the deployed (closed-loop) prediction is the teacher-forced one
    for k in m["r2_teacher_forced"]:
        assert m["r2_closed_loop"][k] == pytest.approx(m["r2_teacher_forced"][k], abs=1e-5)

    class Ctl:
        last_tau = np.ones((2, 12))

    rd = LearnedResidual(os.path.join(out, "checkpoint.pt"), 2, Ctl(), decimation=1)
    assert rd.feedback is False
    rd.reset()
    st = RobotState(p_w=np.zeros((2, 3)), R_wb=np.tile(np.eye(3), (2, 1, 1)), rpy=np.zeros((2, 3)),
                    v_w=np.zeros((2, 3)), omega_b=np.zeros((2, 3)), q=np.zeros((2, 12)), qd=np.zeros((2, 12)),
                    leg_bias=np.zeros((2, 12)), acc_b=np.tile([0.0, 0.0, 9.81], (2, 1)))
    for _ in range(3):
        rd.observe(None, None, None, st)
    assert np.any(rd.value() != 0.0) and np.all(rd.hist[..., F_SLOT] == 0.0)

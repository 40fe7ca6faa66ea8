"""baseline-RL (resloco.control.end_to_end, resloco.learn.estimator): the joint-target interface, the
training env's contract for it, and the concurrently trained state estimator."""

import numpy as np
import pytest
import torch
from tensordict import TensorDict

from resloco.closed_loop import ClosedLoop
from resloco.control.end_to_end import NUM_E2E_OBS, EndToEndConfig, EndToEndController, EndToEndObservation
from resloco.control.fused import unsupported
from resloco.learn.env import NUM_PRIVILEGED_E2E, EnvConfig, ResidualFootstepEnv
from resloco.learn.estimator import ESTIMATE_TARGETS, EstimatorMLPModel, fit_estimator
from resloco.residual.variants import VARIANTS, apply_action
from resloco.robots import go1
from resloco.sim.batch import BatchSim
from resloco.sim.randomize import RandomizationRanges
from resloco.sim.world import CONTACT_TRUNK, WorldConfig

FLAT = RandomizationRanges(terrain_kinds=("flat",), terrain_probs=(1.0,))


def test_actions_set_clipped_joint_targets_and_the_pd_tracks_them():
    sim = BatchSim([WorldConfig(), WorldConfig()])
    sim.reset()
    ctl = EndToEndController(2)
    loop = ClosedLoop(sim, ctl, leg_loop="compiled")
    assert loop.fused is not None and loop.fused.pd and unsupported(ctl) is None  # its PD ticks compiled
    st = loop.reset()
    a = np.zeros((2, 12))
    a[1] = np.linspace(-6.0, 6.0, 12)
    apply_action(ctl, a, VARIANTS["baseline-RL"].actions)
    want = go1.HOME_JOINTS + 0.25 * np.clip(a, -4, 4)  # within ±1 rad of the standing pose
    np.testing.assert_allclose(ctl.q_target, want)
    np.testing.assert_allclose(ctl.action, np.clip(a, -4, 4))
    tau = ctl.step(st, np.zeros((2, 3)))
    np.testing.assert_allclose(tau, np.clip(20.0 * (want - st.q) - 0.5 * st.qd, -go1.TORQUE_LIMITS,
                                            go1.TORQUE_LIMITS))
    with pytest.raises(ValueError, match="kp"):
        EndToEndConfig(kp=-1.0)
    with pytest.raises(ValueError, match="action_clip"):
        EndToEndConfig(action_clip=0.0)


def test_zero_action_stands_on_flat_ground():
    """The standing pose under joint PD holds the robot up for 2 s (trunk high, level, feet down)."""
    sim = BatchSim([WorldConfig()])
    sim.reset()
    ctl = EndToEndController(1)
    loop = ClosedLoop(sim, ctl, leg_loop="numpy")
    loop.reset()
    assert ctl.cfg.mpc_period == ctl.e2e.policy_period == 0.02  # the policy's period, not the MPC's
    for _ in range(100):  # 2 s (after 3.45 s of sagging a calf touches the ground)
        loop.advance(np.zeros((1, 3)))
        st = loop.observe()
    fallen, shin, _ = loop.status(st)
    assert not fallen[0] and not shin[0]
    assert 0.18 < st.p_w[0, 2] < 0.35 and np.abs(st.rpy[0, :2]).max() < 0.2  # k_p 20 sags: 0.21 m, 0.13 rad
    assert np.linalg.norm(st.v_w[0]) < 0.05  # at rest
    assert ctl.walk_time[0] == pytest.approx(2.0 - ctl.cfg.gait.settle_time)


def test_observation_holds_the_previous_action_and_the_joint_history():
    sim = BatchSim([WorldConfig()])
    sim.reset()
    ctl = EndToEndController(1)
    loop = ClosedLoop(sim, ctl, leg_loop="numpy")
    st = loop.reset()
    ob = EndToEndObservation(1)
    ob.reset(st.q, st.qd)
    ctl.set_joint_targets(np.full((1, 12), 0.3))
    o = ob.build(np.array([[0.5, 0.0, 0.2]]), st, ctl)
    assert o.shape == (1, NUM_E2E_OBS) and o.dtype == np.float32
    np.testing.assert_allclose(o[0, :3], [0.5, 0.0, 0.2])
    np.testing.assert_allclose(o[0, 3:6], [0.0, 0.0, -1.0], atol=1e-6)  # level trunk: gravity along −z
    np.testing.assert_allclose(o[0, -12:], 0.3)
    np.testing.assert_allclose(o[0, 9:21], st.q[0] - go1.HOME_JOINTS, atol=1e-6)


def test_training_env_contract_for_baseline_rl():
    env = ResidualFootstepEnv(EnvConfig(num_envs=3, seed=4, ranges=FLAT, variant="baseline-RL"))
    twin = ResidualFootstepEnv(EnvConfig(num_envs=3, seed=4, ranges=FLAT, variant="baseline-RL"))
    o = env.get_observations()
    assert env.period == 0.02 and env.max_episode_length == 500  # 50 Hz, 10 s episodes
    t0 = env.ctl.tick
    assert o["policy"].shape == (3, NUM_E2E_OBS) and o["critic"].shape == (3, NUM_E2E_OBS + NUM_PRIVILEGED_E2E)
    torch.testing.assert_close(o["critic"], twin.get_observations()["critic"])  # reset is deterministic
    g = torch.Generator().manual_seed(0)
    for _ in range(40):
        a = 0.3 * torch.randn(3, 12, generator=g)
        o, r, done, extras = env.step(a)
        o2, r2, _, _ = twin.step(a)
        assert torch.isfinite(r).all() and not (done & extras["time_outs"]).any()
    assert env.ctl.tick - t0 == 40 * 20  # each step is one policy period of 20 PD ticks
    torch.testing.assert_close(o["critic"], o2["critic"])
    priv = o["critic"][:, NUM_E2E_OBS:]
    truth = priv[:, ESTIMATE_TARGETS]
    assert set(np.unique(truth[:, 3:].numpy())) <= {0.0, 1.0}  # contacts are 0 / 1
    settled = env.episode_length_buf.numpy() > 20  # a fresh episode starts with the robot dropped from above
    assert settled.any() and (truth[settled, 3:].sum(dim=1) >= 1).all()  # standing on something
    # a fall is a failure, not a time-out: tip one robot over
    env.sim.worlds[0].data.qpos[3:7] = [0.0, 1.0, 0.0, 0.0]
    import mujoco

    mujoco.mj_forward(env.sim.worlds[0].model, env.sim.worlds[0].data)
    _, r, done, extras = env.step(torch.zeros(3, 12))
    assert done[0] and not extras["time_outs"][0] and r[0] == env.cfg.r_fail


def test_only_positive_clips_the_step_reward_at_zero_but_keeps_the_failure_reward():
    from resloco.learn.config import EndToEndRewards

    def rewards(only_positive: bool):
        cfg = EnvConfig(num_envs=3, seed=4, ranges=FLAT, variant="baseline-RL", r_alive=0.0, r_fail=-2.0,
                        e2e_rewards=EndToEndRewards(c_vz=-50.0, c_action_rate=-5.0, only_positive=only_positive))
        env = ResidualFootstepEnv(cfg)
        g = torch.Generator().manual_seed(1)
        out = [env.step(2.0 * torch.randn(3, 12, generator=g))[1] for _ in range(15)]
        return torch.stack(out)

    raw, clipped = rewards(False), rewards(True)
    assert (raw < 0).any()  # the shaping outweighs the tracking kernels on these steps
    assert ((clipped >= 0) | (clipped == -2.0)).all()
    torch.testing.assert_close(clipped, torch.where((raw < 0) & (raw != -2.0), 0.0, raw))


def test_estimator_learns_the_velocity_and_is_not_trained_by_the_policy_loss():
    torch.manual_seed(0)
    obs = TensorDict({"policy": torch.zeros(1, 10)}, batch_size=[1])
    m = EstimatorMLPModel(obs, {"actor": ["policy"]}, "actor", 4, (32, 32), obs_normalization=False,
                          distribution_cfg={"class_name": "GaussianDistribution", "init_std": 1.0})
    x = torch.randn(512, 10)
    v = x[:, :3] * 0.5 + 0.1 * x[:, 3:6]
    c = (x[:, 6:10] > 0).float()
    targets = torch.cat([v, c], dim=1)
    opt = torch.optim.Adam(m.estimator.parameters(), lr=3e-3)
    first = fit_estimator(m, opt, x, targets, epochs=1)
    for _ in range(30):
        last = fit_estimator(m, opt, x, targets)
    assert last["estimator_velocity"] < 0.2 * first["estimator_velocity"]
    assert last["estimator_contact"] < 0.5 * first["estimator_contact"]
    assert all(p.grad is None for p in m.estimator.parameters())  # leaves no gradient for PPO's step
    out = m(TensorDict({"policy": x[:8]}, batch_size=[8]))
    out.sum().backward()
    assert all(p.grad is None for p in m.estimator.parameters())  # the policy's loss does not reach it
    assert m.mlp[0].weight.grad is not None


def test_the_collapse_rule_ends_an_episode_later_than_the_fall_rule_and_only_on_a_collapse():
    """A Go1 without torque on flat ground sinks onto its thighs (trunk origin 0.08 m, trunk off the
    ground). The fall rule ends it once the trunk is below 0.15 m or a thigh touches; the collapse rule
    (baseline-RL's training option) only below 0.10 m, counting the thigh contact before that as a shin
    contact; it never ends an episode the fall rule would not. Dropped upside down, the trunk's contact
    ends it under both. The training env accepts the collapse rule for baseline-RL only."""
    sim = BatchSim([WorldConfig()])
    sim.reset()
    rpy = np.zeros((1, 3))
    only_fall = limb_as_shin = 0
    first = {}
    for k in range(1000):
        sim.step(np.zeros((1, 12)))
        p = sim.qpos[:, :3]
        fall, _ = sim.fallen(p, rpy)
        coll, shin = sim.fallen(p, rpy, "collapse")
        assert not (coll[0] and not fall[0])
        only_fall += bool(fall[0] and not coll[0])
        limb_as_shin += bool(shin[0] and not coll[0] and sim.bad_contact()[0][0])
        for name, v in (("fall", fall[0]), ("collapse", coll[0])):
            if v and name not in first:
                first[name] = (k, float(p[0, 2]))
    assert first["fall"][0] < first["collapse"][0] and only_fall > 0 and limb_as_shin > 0
    assert first["fall"][1] < 0.15 + 0.01 and first["collapse"][1] < go1.NOMINAL_HEIGHT / 3.0
    assert 0.06 < sim.qpos[0, 2] < 0.10 and not sim.contact_flags()[0] & CONTACT_TRUNK  # at rest on the thighs
    sim.reset(rpy=np.array([[3.0, 0.0, 0.0]]), dz=np.array([0.6]))
    for _ in range(800):
        sim.step(np.zeros((1, 12)))
    p = sim.qpos[:, :3]
    assert sim.contact_flags()[0] & CONTACT_TRUNK and sim.fallen(p, rpy, "collapse")[0][0] and sim.fallen(p, rpy)[0][0]
    EnvConfig(variant="baseline-RL", failure="collapse")
    with pytest.raises(ValueError, match="collapse for baseline-RL"):
        EnvConfig(variant="res-all", failure="collapse")
    with pytest.raises(ValueError, match="fall rule 'lying'"):
        sim.fallen(p, rpy, "lying")

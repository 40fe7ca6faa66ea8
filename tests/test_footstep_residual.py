"""When the residual footstep module's actions take effect, the training env's reward and critic inputs,
and the MPC weights it draws."""

from dataclasses import replace

import numpy as np
import pytest
import torch

from resloco.control.controller import Controller, ControllerConfig
from resloco.control.state import RobotState
from resloco.learn.env import NUM_OBS, NUM_PRIVILEGED, EnvConfig, ResidualFootstepEnv, obs_dict
from resloco.planning.footstep import yaw_rotation
from resloco.sim.batch import BatchSim
from resloco.sim.randomize import RandomizationRanges
from resloco.sim.world import WorldConfig

FLAT = RandomizationRanges(terrain_kinds=("flat",), terrain_probs=(1.0,))


def _standing(n: int) -> RobotState:
    sim = BatchSim([WorldConfig() for _ in range(n)])
    sim.reset()
    return RobotState.from_mujoco(sim.qpos, sim.qvel, sim.leg_bias)


def _run_gait(cfg: ControllerConfig, ticks: int, set_residual, n: int = 2):
    """Step the controller's clock on a fixed standing state (the gait and the residual bookkeeping do not
    depend on the physics); ``set_residual(k, ctl)`` is called before every MPC tick k. Returns per MPC
    tick: the stance flags seen just before the residual is taken, and the residuals in force after it."""
    st = _standing(n)
    ctl = Controller(n, cfg)
    ctl.reset(st)
    log = {"stance": [], "dp": [], "dphi": [], "phase": [], "segment": []}
    for t in range(ticks):
        if t % cfg.decimation == 0:
            set_residual(t // cfg.decimation, ctl)
            log["stance"].append(ctl.gait.stance.copy())
        ctl.step(st, np.zeros((n, 3)))
        if t % cfg.decimation == 0:
            log["dp"].append(ctl.dp_res_h.copy())
            log["dphi"].append(ctl.dphi_res.copy())
            log["phase"].append(ctl.gait.phase.copy())
            log["segment"].append(ctl.gait.segment_stance.copy())
    return {k: np.array(v) for k, v in log.items()}


def test_foothold_residual_is_taken_before_lift_off_and_held_through_the_swing():
    rng = np.random.default_rng(0)
    cmds = rng.uniform(-0.1, 0.1, size=(200, 2, 4, 3))
    log = _run_gait(ControllerConfig(), 2000, lambda k, ctl: ctl.set_footstep_residual(cmds[k], None))
    on_ground, dp = log["stance"], log["dp"]
    # a leg on the ground takes this tick's residual
    np.testing.assert_array_equal(dp[on_ground], cmds[: len(dp)][on_ground])
    swings = 0
    for n in range(2):
        for leg in range(4):
            g = on_ground[:, n, leg]
            for k in np.flatnonzero(~g[1:] & g[:-1]) + 1:  # first MPC tick of a swing
                end = k + np.argmax(g[k:]) if g[k:].any() else len(g)
                held = dp[k:end, n, leg]
                np.testing.assert_array_equal(held, np.broadcast_to(cmds[k - 1, n, leg], held.shape))
                swings += 1
    assert swings >= 10
    # the old behaviour, for contrast: every tick's residual moves the swing target
    free = _run_gait(replace(ControllerConfig(), hold_foothold_residual=False), 2000,
                     lambda k, ctl: ctl.set_footstep_residual(cmds[k], None))
    np.testing.assert_array_equal(free["dp"], cmds[: len(free["dp"])])


def test_foothold_residual_moves_the_swing_target_in_the_yaw_frame():
    st = _standing(1)
    ctl = Controller(1, ControllerConfig(foothold_map=None))
    ctl.reset(st)
    dp = np.zeros((1, 4, 3))
    dp[0, :, 0], dp[0, :, 1] = 0.04, -0.03
    ctl.set_footstep_residual(dp, None)
    ctl.step(st, np.zeros((1, 3)))
    Rz = yaw_rotation(st.rpy[:, 2])[0]
    moved = ctl.foothold_w - ctl.heuristic_w
    np.testing.assert_allclose(moved[0, :, :2], (dp[0] @ Rz.T)[:, :2], atol=1e-12)
    np.testing.assert_allclose(moved[..., 2], 0.0, atol=1e-12)  # z: the planner's height, not the residual's


@pytest.mark.parametrize("mode", ["shared", "per_leg"])
def test_shared_phase_residual_keeps_the_diagonal_pairs_in_sync_under_noise(mode):
    rng = np.random.default_rng(1)
    noise = rng.normal(0.0, 0.01, size=(400, 2, 4))
    cfg = replace(ControllerConfig(), phase_residual=mode)
    log = _run_gait(cfg, 4000, lambda k, ctl: ctl.set_footstep_residual(None, noise[k]))
    seg, phase = log["segment"][40:], log["phase"][40:]  # after settling
    in_sync = (np.all(seg[..., 0] == seg[..., 3]) and np.all(seg[..., 1] == seg[..., 2])
               and np.all(seg[..., 0] != seg[..., 1]) and np.allclose(phase, phase[..., :1], atol=1e-9))
    if mode == "shared":  # one clock: the pairs alternate exactly, the phases are equal
        assert in_sync
    else:  # each leg integrates its own noise: the pairs drift apart (the failure the shared mode prevents)
        assert not in_sync
        assert np.abs(phase - phase[..., :1]).max() > 0.05


def test_phase_residual_is_held_over_each_segment():
    rng = np.random.default_rng(2)
    noise = rng.uniform(-0.02, 0.02, size=(300, 1, 4))
    log = _run_gait(ControllerConfig(), 3000, lambda k, ctl: ctl.set_footstep_residual(None, noise[k]), n=1)
    dphi, seg = log["dphi"][:, 0], log["segment"][:, 0]
    changed = np.flatnonzero(np.any(dphi[1:] != dphi[:-1], axis=1)) + 1
    assert len(changed) >= 5
    # a new value only at the first MPC tick after a contact switch (or while settling, before the walk)
    # seg[k] is logged after MPC tick k's gait step; a switch in the leg ticks after it shows in seg[k + 1]
    # and is taken at MPC tick k + 1, one at MPC tick k's own step is taken at k + 1 too (seg[k] already)
    switched = np.any(seg[1:] != seg[:-1], axis=1)  # switched[j]: between the logs j and j + 1
    walking = np.flatnonzero(np.any(seg != seg[0], axis=1))[0]
    for k in changed[changed > walking + 2]:
        assert switched[k - 1] or switched[k - 2], k
        np.testing.assert_allclose(dphi[k], noise[k, 0].mean())  # the mean of the four, shared


@pytest.mark.parametrize("c_foothold", [0.0, -0.5])
def test_reward_terms_against_a_hand_computation(c_foothold):
    cfg = EnvConfig(num_envs=2, seed=3, ranges=FLAT, max_pushes=0, c_foothold=c_foothold)
    env = ResidualFootstepEnv(cfg)
    act = torch.zeros(2, 16)
    act[:, 0:12] = 0.4  # foothold residuals of 4 cm x, 4 cm y, 1.2 cm z on every leg
    for _ in range(3):
        _, rew, done, _ = env.step(act)
    assert not done.any()
    st = env.loop.truth()
    ctl = env.ctl
    yaw = st.rpy[:, 2]
    c, s = np.cos(yaw), np.sin(yaw)
    v_h = np.c_[c * st.v_w[:, 0] + s * st.v_w[:, 1], -s * st.v_w[:, 0] + c * st.v_w[:, 1]]
    cmd = env.cmd_now
    ev = ((v_h - cmd[:, :2]) ** 2).sum(axis=1)
    ew = (st.omega_b[:, 2] - cmd[:, 2]) ** 2
    w = cfg.controller.mpc.state_weights()
    w = w / w.mean()
    e = ctl.x_ref - ctl.x
    e[:, [0, 1, 5]] = 0.0
    per_s = (cfg.w_lin * np.exp(-ev / cfg.sigma_v) + cfg.w_ang * np.exp(-ew / cfg.sigma_w) + cfg.r_alive
             + cfg.c_state * np.sqrt(((w * e) ** 2).sum(axis=1)) + cfg.c_torque * np.sqrt((env.tau ** 2).sum(axis=1))
             + cfg.c_foothold * np.sqrt((ctl.dp_res_h ** 2).sum(axis=(1, 2))))
    np.testing.assert_allclose(rew.numpy(), per_s * 0.01, rtol=1e-5)
    assert np.abs(ctl.dp_res_h).max() > 0.01  # the held residuals are in force, so the term counts
    assert np.all(rew.numpy() > 0)
    failed = env._reward(st, np.array([True, False]), np.zeros(2, dtype=bool))
    assert failed[0] == cfg.r_fail and failed[1] == pytest.approx(per_s[1] * 0.01, rel=1e-5)


def test_critic_gets_the_privileged_observation_and_the_actor_does_not():
    from rsl_rl.runners import OnPolicyRunner

    from resloco.learn.train import PPOConfig

    env = ResidualFootstepEnv(EnvConfig(num_envs=3, seed=4, ranges=FLAT))
    o = env.get_observations()
    assert o["policy"].shape == (3, NUM_OBS) and o["critic"].shape == (3, NUM_OBS + NUM_PRIVILEGED)
    torch.testing.assert_close(o["critic"][:, :NUM_OBS], o["policy"])
    priv = o["critic"][:, NUM_OBS:].numpy()
    friction = np.array([p.friction for p in env._params])
    np.testing.assert_allclose(priv[:, 4], friction, rtol=1e-6)
    np.testing.assert_allclose(priv[:, 5], [p.payload_mass for p in env._params], rtol=1e-6, atol=1e-6)
    runner = OnPolicyRunner(env, PPOConfig().rsl_rl(), log_dir=None, device="cpu")
    first = [m for m in runner.alg.actor.mlp.modules() if isinstance(m, torch.nn.Linear)][0]
    first_c = [m for m in runner.alg.critic.mlp.modules() if isinstance(m, torch.nn.Linear)][0]
    assert first.in_features == NUM_OBS and first_c.in_features == NUM_OBS + NUM_PRIVILEGED
    # the actor's output does not depend on the privileged columns
    x = obs_dict(o["critic"].numpy().copy())
    y = obs_dict(np.c_[o["policy"].numpy(), 100.0 * np.ones((3, NUM_PRIVILEGED), np.float32)])
    with torch.inference_mode():
        torch.testing.assert_close(runner.alg.actor(x), runner.alg.actor(y))
        assert not torch.allclose(runner.alg.critic(x), runner.alg.critic(y))


def test_drawn_mpc_weights_reach_the_mpc_of_that_episode():
    ranges = replace(FLAT, randomize_mpc_weights=True)
    env = ResidualFootstepEnv(EnvConfig(num_envs=3, seed=5, ranges=ranges))
    m = env.cfg.controller.mpc
    for i, p in enumerate(env._params):
        wp, wphi, wv, ww = p.mpc_weights
        want = replace(m, w_p=wp, w_phi=wphi, w_v=wv, w_omega=ww).state_weights()
        np.testing.assert_allclose(env.ctl.mpc.Q[i], want)
    assert not np.allclose(env.ctl.mpc.Q[0], env.ctl.mpc.Q[1])
    plain = ResidualFootstepEnv(EnvConfig(num_envs=2, seed=5, ranges=FLAT))
    np.testing.assert_allclose(plain.ctl.mpc.Q, np.tile(m.state_weights(), (2, 1)))
    # the weights change the forces the MPC plans: the same state with two weightings
    st = env.loop.truth()
    env.ctl.mpc.Q[1] = env.ctl.mpc.Q[0] * np.r_[np.full(3, 3.0), np.ones(9)]
    x = env.ctl.srb_state(st)
    x[:, 2] -= 0.03  # 3 cm low: the position weight decides how hard it pushes up
    x_ref = np.repeat(env.ctl.srb_state(st)[:, None], m.horizon, axis=1)
    feet = env.ctl._feet_world(st)
    u = env.ctl.mpc.solve(x, x_ref, feet, np.ones((3, m.horizon, 4), bool))
    assert u[1, :, 2].sum() > u[0, :, 2].sum() + 1.0

"""The learned variants' action adapters (resloco.residual.variants): sizes and bounds, zero action equals
the nominal controller, the RL dynamics residual reaches the MPC, joint-position residuals reach the
torques, and a smoke training of each variant that resumes and is evaluated as its controller."""

import copy
import os
from dataclasses import replace

import numpy as np
import pytest
import torch

from resloco.control.end_to_end import EndToEndConfig
from resloco.control.state import RobotState
from resloco.controllers import (
    LEARNED_BASELINES,
    available_controllers,
    check_controller,
    default_policy,
    make_controller,
)
from resloco.learn.curves import load_config, read_curve
from resloco.learn.env import EnvConfig, ResidualFootstepEnv
from resloco.learn.train import PPOConfig, TrainConfig, train
from resloco.residual.variants import DYN_SCALE, JOINT_KP, JOINT_SCALE, VARIANTS, ActionSpace, apply_action
from resloco.sim.batch import BatchSim
from resloco.sim.randomize import RandomizationRanges
from resloco.sim.world import WorldConfig

FLAT = RandomizationRanges(terrain_kinds=("flat",), terrain_probs=(1.0,))
SIZES = {"res-all": 16, "fpos-phase": 16, "phase": 4, "fpos-phase-dynRL": 22, "jpos-dynRL": 18, "baseline-RL": 12}


def test_action_sizes_parts_and_bounds():
    assert {n: v.actions.size for n, v in VARIANTS.items()} == SIZES
    space = VARIANTS["jpos-dynRL"].actions
    a = np.linspace(-3.0, 3.0, 2 * space.size).reshape(2, space.size)
    parts = space.split(a)
    assert set(parts) == {"footholds", "phase", "dynamics", "joints", "targets"}
    assert not parts["footholds"].any() and not parts["phase"].any() and not parts["targets"].any()  # absent: 0
    assert parts["dynamics"].shape == (2, 6) and parts["joints"].shape == (2, 12)
    assert np.abs(np.concatenate([parts["dynamics"], parts["joints"]], axis=1)).max() == 1.0  # clipped
    np.testing.assert_array_equal(parts["dynamics"], np.clip(a[:, 0:6], -1, 1))
    assert space.slices() == {"dynamics": slice(0, 6), "joints": slice(6, 18)}
    with pytest.raises(ValueError, match="expected"):
        space.split(np.zeros((2, 16)))
    with pytest.raises(ValueError, match="not available"):
        check_controller("jpos")


def _run(variant: str, steps: int = 45, action=None):
    env = ResidualFootstepEnv(EnvConfig(num_envs=2, seed=3, ranges=FLAT, variant=variant, fused_leg_loop=False))
    act = torch.zeros(2, env.num_actions) if action is None else action
    for _ in range(steps):
        env.step(act)
    return env


def test_zero_action_is_the_nominal_controller():
    """fpos-phase, phase and both dynRL variants with zero actions are vanilla-mpc, step for step."""
    ref = _run("fpos-phase")
    assert ref.ctl.rd is None
    for name in ("phase", "fpos-phase-dynRL", "jpos-dynRL"):
        env = _run(name)
        np.testing.assert_allclose(env.sim.qpos, ref.sim.qpos, rtol=0, atol=1e-12, err_msg=name)
    assert not np.allclose(_run("res-all").sim.qpos, ref.sim.qpos, atol=1e-9)  # res-all has the analytic RD


def test_rl_dynamics_residual_reaches_the_mpc():
    a = torch.zeros(2, 22)
    a[:, 16:22] = torch.tensor([0.04, -0.08, 0.1, 0.02, -0.05, 0.05])
    env = _run("fpos-phase-dynRL", steps=50, action=a)
    walking = ~env.ctl._holding
    assert walking.any(), "every env still settling: the test missed the MPC's residual"
    want = np.r_[np.zeros(6), a[0, 16:22].numpy() * np.asarray(DYN_SCALE)]
    np.testing.assert_allclose(env.ctl.f_res[walking], np.tile(want, (int(walking.sum()), 1)), rtol=1e-6)
    assert not env.ctl.f_res[~walking].any()  # none while settling, as for the analytic residual
    ref = _run("fpos-phase-dynRL", steps=50)
    assert np.abs(env.ctl.u_w - ref.ctl.u_w).max() > 0.5  # the MPC's forces answer it (N)


def test_joint_position_residuals_reach_the_leg_torques():
    sim = BatchSim([WorldConfig()])
    sim.reset()
    ctl = make_controller("vanilla-mpc", 1)
    st = RobotState.from_mujoco(sim.qpos, sim.qvel, sim.leg_bias)
    ctl.reset(st)
    twin = copy.deepcopy(ctl)
    space = ActionSpace(footholds=False, phase=False, joints=True)
    dq = np.linspace(-0.5, 0.5, 12)[None]
    apply_action(twin, dq, space)
    tau0, tau1 = ctl.step(st, np.zeros((1, 3))), twin.step(st, np.zeros((1, 3)))
    np.testing.assert_allclose(tau1 - tau0, JOINT_KP * JOINT_SCALE * dq, atol=1e-9)


@pytest.mark.parametrize("variant", ["phase", "fpos-phase-dynRL", "jpos-dynRL", "baseline-RL"])
def test_smoke_training_of_each_variant_resumes_and_runs_as_its_controller(tmp_path, variant):
    e2e = EndToEndConfig(kp=25.0, action_clip=3.0, policy_period=0.01)  # baseline-RL's interface travels with it
    cfg = TrainConfig(env=EnvConfig(num_envs=2, seed=1, ranges=FLAT, variant=variant, e2e=e2e),
                      ppo=PPOConfig(num_steps_per_env=6, critic_warmup=0), iterations=1, workers=1,
                      save_every=1, val_every=0)
    out = str(tmp_path / "run")
    train(cfg, out, progress=False)
    train(replace(cfg, iterations=2), out, resume=True, progress=False)
    ck = torch.load(os.path.join(out, "checkpoint.pt"), weights_only=True)
    assert ck["iter"] == 1 and ck["actor_state_dict"]["mlp.4.weight"].shape[0] == SIZES[variant]
    from resloco.experiments.episode import EpisodeConfig, run_episodes

    res = run_episodes([EpisodeConfig(cmd=(0.3, 0.0, 0.0), duration=1.0)], controller=variant,
                       policy=os.path.join(out, "checkpoint.pt"))
    assert np.isfinite(res[0]["trace"]["qpos"]).all()
    if variant == "baseline-RL":
        ctl = make_controller(variant, 1, policy=os.path.join(out, "checkpoint.pt"))
        assert ctl.e2e == e2e and ctl.cfg.mpc_period == 0.01
    with pytest.raises(ValueError, match="needs a policy"):
        make_controller(variant, 1, policy=str(tmp_path / "missing.pt"))


def test_every_learned_baseline_runs_without_policy_from_its_shipped_checkpoint(tmp_path):
    """Without --policy a learned baseline loads its shipped checkpoint: baseline-RL its Table I run in
    ``checkpoints/baseline_RL``, the residual ones their Table III-preset run of seed 0; each is then
    among the available controllers, and the loaded policy is that file's (its actor's output size)."""
    assert set(LEARNED_BASELINES) <= set(available_controllers())
    assert default_policy("baseline-RL").endswith(os.path.join("checkpoints", "baseline_RL", "checkpoint.pt"))
    for name in ("fpos-phase", "phase", "fpos-phase-dynRL", "jpos-dynRL"):
        path = default_policy(name)
        assert path.endswith(os.path.join("checkpoints", "learning", name, "seed0", "checkpoint.pt"))
        ck = torch.load(path, map_location="cpu", weights_only=False)
        assert ck["actor_state_dict"]["mlp.4.weight"].shape[0] == SIZES[name]
        ctl = make_controller(name, 2)
        assert ctl.action_space.size == SIZES[name] and ctl.footstep_policy is not None
        assert (ctl.rd is not None) == name.endswith("dynRL")


def test_init_from_starts_a_fresh_run_from_another_runs_networks(tmp_path):
    """--init-from: a fresh run (iterations from 0, its own curve) that starts from another run's actor,
    estimator, observation normaliser and critic, so the normaliser's sample count goes on from the
    source's; refused with one line for a checkpoint of another variant or joint interface, and beside
    --resume. A resumed run keeps the checkpoint it started from."""
    cfg = TrainConfig(env=EnvConfig(num_envs=2, seed=1, ranges=FLAT, variant="baseline-RL"),
                      ppo=PPOConfig(num_steps_per_env=6, critic_warmup=0), iterations=1, workers=1,
                      save_every=1, val_every=0)
    src, fresh, tuned = (str(tmp_path / n) for n in ("src", "fresh", "tuned"))
    train(cfg, src, progress=False)
    train(cfg, fresh, progress=False)
    src_ck = os.path.join(src, "checkpoint.pt")
    train(cfg, tuned, progress=False, init_from=src_ck)
    count = {n: torch.load(os.path.join(d, "checkpoint.pt"), weights_only=True)["actor_state_dict"]
             ["obs_normalizer.count"].item() for n, d in (("src", src), ("fresh", fresh), ("tuned", tuned))}
    assert count["fresh"] > 0 and count["tuned"] == count["src"] + count["fresh"]
    ck = torch.load(os.path.join(tuned, "checkpoint.pt"), weights_only=True)
    assert ck["iter"] == 0 and len(read_curve(os.path.join(tuned, "curve.csv"))) == 1
    assert load_config(tuned)["init_from"] == src_ck
    train(replace(cfg, iterations=2), tuned, resume=True, progress=False)
    assert load_config(tuned)["init_from"] == src_ck
    with pytest.raises(ValueError, match="fresh run"):
        train(cfg, tuned, resume=True, progress=False, init_from=src_ck)
    other = replace(cfg, env=replace(cfg.env, e2e=EndToEndConfig(kp=25.0)))
    with pytest.raises(ValueError, match="joint interface"):
        train(other, str(tmp_path / "x"), progress=False, init_from=src_ck)
    phase = replace(cfg, env=replace(cfg.env, variant="phase"))
    with pytest.raises(ValueError, match="do not fit variant phase"):
        train(phase, str(tmp_path / "y"), progress=False, init_from=src_ck)

"""The compiled leg loop (resloco.control.fused) against the batched numpy controller it replaces."""

from dataclasses import replace

import numpy as np
import pytest
import torch

from resloco.control.controller import ControllerConfig
from resloco.control.fused import FusedLegLoop, unsupported
from resloco.learn.env import EnvConfig, ResidualFootstepEnv
from resloco.planning.gait import GaitConfig
from resloco.sim.world import Push


def _pair(tmp_path, controller: ControllerConfig, episode_length: int = 1000):
    cfg = EnvConfig(num_envs=4, seed=7, controller=controller, fused_leg_loop=False, episode_length=episode_length,
                    dataset_dir=str(tmp_path / "a"))
    a = ResidualFootstepEnv(cfg)
    b = ResidualFootstepEnv(replace(cfg, fused_leg_loop=True, dataset_dir=str(tmp_path / "b")))
    assert a.loop.fused is None and b.loop.fused is not None
    # pushes that start and end between two MPC ticks, so the compiled loop has to stop for them
    pushes = [Push(0.0333, (60.0, -20.0, 0.0), 0.0417), Push(0.3805, (0.0, 50.0, 0.0), 0.0191)]
    for env in (a, b):
        for w in env.sim.worlds[:2]:
            w.set_pushes(pushes)
    return a, b


_C = ControllerConfig()
CONFIGS = {  # every ControllerConfig field the leg ticks read, and the footstep-residual modes around them
    "trot": _C,
    "stand-no-bias-no-settle-pd": replace(_C, gait=GaitConfig(name="stand"), stance_bias=False, settle_kp=0.0,
                                          settle_kd=0.0),
    "no-leg-compensation": replace(_C, compensate_legs=False),
    "swing-shape": replace(_C, swing_height=0.12, swing_xy_start=0.1, swing_xy_end=0.9,
                           kp_swing=(900.0, 1100.0, 1300.0), kd_swing=(20.0, 30.0, 50.0)),
    "gait-timing": replace(_C, gait=GaitConfig(t_stance=0.25, t_swing=0.2, settle_time=0.1, settle_tilt=0.2)),
    "per-tick-residuals": replace(_C, hold_foothold_residual=False, hold_phase_residual=False),
    "per-leg-phase": replace(_C, phase_residual="per_leg", phase_residual_in_planner=False),
    "blind-footholds": replace(_C, foothold_map=None),
    "numpy-mpc": replace(_C, mpc=replace(_C.mpc, compiled=False)),
}


@pytest.mark.parametrize("name", list(CONFIGS))
def test_fused_leg_loop_matches_numpy(tmp_path, name):
    controller = CONFIGS[name]
    # a time-out at step 45 resets every env mid-test: the loop must follow the reset and the new settling
    a, b = _pair(tmp_path, controller, episode_length=45)
    g = torch.Generator().manual_seed(3)
    pushed = swung = reset = False
    for _ in range(55):  # settling (0.3 s or more), the trot's first switches, both pushes, a reset
        act = 0.5 * torch.randn(4, 16, generator=g)
        oa, ra, da, _ = a.step(act)
        ob, rb, db, _ = b.step(act)
        pushed |= bool(np.any(b.sim.worlds[0].data.xfrc_applied != 0))
        swung |= not b.ctl.gait.stance.all()
        np.testing.assert_allclose(b.sim.qpos, a.sim.qpos, rtol=0, atol=1e-9)
        np.testing.assert_allclose(b.sim.qvel, a.sim.qvel, rtol=0, atol=1e-7)
        np.testing.assert_allclose(b.ctl.last_tau, a.ctl.last_tau, rtol=0, atol=1e-6)
        np.testing.assert_allclose(b.ctl.rd.value(), a.ctl.rd.value(), rtol=0, atol=1e-6)
        np.testing.assert_allclose(b.loop.est.acc.y, a.loop.est.acc.y, rtol=0, atol=1e-7)
        np.testing.assert_allclose(b.ctl.feet_w, a.ctl.feet_w, rtol=0, atol=1e-9)
        np.testing.assert_allclose(b.ctl.liftoff_w, a.ctl.liftoff_w, rtol=0, atol=1e-9)
        np.testing.assert_allclose(b.ctl.gait.phase, a.ctl.gait.phase, rtol=0, atol=1e-12)
        np.testing.assert_array_equal(b.ctl.gait.stance, a.ctl.gait.stance)
        np.testing.assert_array_equal(b.sim.t, a.sim.t)
        np.testing.assert_array_equal(db.numpy(), da.numpy())
        np.testing.assert_allclose(ob["policy"].numpy(), oa["policy"].numpy(), rtol=0, atol=1e-5)
        np.testing.assert_allclose(rb.numpy(), ra.numpy(), rtol=0, atol=1e-6)
        assert a.ctl.tick == b.ctl.tick
        reset |= bool(da.any())
    assert pushed and reset
    if controller.gait.name == "trot":
        assert swung, "the trot never lifted a foot: the test missed the swing path"
    assert b.loop.fused.timers[0] > 0 and b.loop.fused.timers[1] > 0


def test_fused_leg_loop_refuses_what_it_does_not_cover(tmp_path):
    env = ResidualFootstepEnv(EnvConfig(num_envs=2, seed=1))
    assert unsupported(env.ctl) is None
    assert "state source" in unsupported(env.ctl, state_source="kf")
    env.ctl.rd.source = "measured"
    assert "commanded" in unsupported(env.ctl)
    with pytest.raises(ValueError, match="cannot run this controller"):
        FusedLegLoop(env.ctl, env.sim)
    env.ctl.rd.source = "commanded"
    loop = FusedLegLoop(env.ctl, env.sim)
    with pytest.raises(ValueError, match="cross an MPC tick"):
        loop.run(3)  # the controller is at tick 0: an MPC tick comes first


@pytest.mark.parametrize("variant", ["fpos-phase-dynRL", "jpos-dynRL", "baseline-RL"])
def test_fused_leg_loop_matches_numpy_for_learned_variants(variant):
    """A policy's dynamics residual (held between MPC ticks), joint-position residuals (kp·δq added to
    the torques) and baseline-RL's joint PD in the compiled ticks, against the numpy loop, through
    settling and a reset."""
    cfg = EnvConfig(num_envs=4, seed=5, fused_leg_loop=False, episode_length=45, variant=variant)
    a = ResidualFootstepEnv(cfg)
    b = ResidualFootstepEnv(replace(cfg, fused_leg_loop=True))
    assert a.loop.fused is None and b.loop.fused is not None
    g = torch.Generator().manual_seed(4)
    reset = walked = False
    for _ in range(55):
        act = 0.5 * torch.randn(4, a.num_actions, generator=g)
        oa, ra, da, _ = a.step(act)
        ob, rb, db, _ = b.step(act)
        np.testing.assert_allclose(b.sim.qpos, a.sim.qpos, rtol=0, atol=1e-9)
        np.testing.assert_allclose(b.sim.qvel, a.sim.qvel, rtol=0, atol=1e-7)
        np.testing.assert_allclose(b.ctl.last_tau, a.ctl.last_tau, rtol=0, atol=1e-6)
        if a.ctl.rd is not None:
            np.testing.assert_array_equal(b.ctl.rd.value(), a.ctl.rd.value())
        np.testing.assert_allclose(b.ctl.gait.phase, a.ctl.gait.phase, rtol=0, atol=1e-12)
        np.testing.assert_array_equal(b.ctl.gait.hold, a.ctl.gait.hold)
        np.testing.assert_array_equal(b.ctl.walk_time, a.ctl.walk_time)
        np.testing.assert_allclose(b.ctl.feet_w, a.ctl.feet_w, rtol=0, atol=1e-9)
        assert b.ctl.tick == a.ctl.tick
        np.testing.assert_array_equal(db.numpy(), da.numpy())
        np.testing.assert_allclose(ob["policy"].numpy(), oa["policy"].numpy(), rtol=0, atol=1e-5)
        reset |= bool(da.any())
        walked |= bool(a.ctl.walk_time.max() > 0)
    assert reset and walked and b.loop.fused.timers[1] > 0  # past settling, the policy's actions drive it
    if variant == "baseline-RL":
        assert b.loop.fused.pd
        return
    assert np.abs(b.ctl.rd.value()).max() > 0  # the dynamics action reached the residual the MPC reads
    if variant == "jpos-dynRL":
        assert b.ctl.joint_residual and np.abs(b.ctl.dq_res).max() > 0


def test_fused_joint_residual_fault_is_caught():
    """The parity check above can fail: compiled ticks that drop the joint residual move the torques."""
    cfg = EnvConfig(num_envs=2, seed=5, fused_leg_loop=False, variant="jpos-dynRL")
    a = ResidualFootstepEnv(cfg)
    b = ResidualFootstepEnv(replace(cfg, fused_leg_loop=True))
    arrays = b.loop.fused._leg_arrays
    b.loop.fused._leg_arrays = lambda: (*arrays()[:-1], np.zeros((2, 12)))  # the fault: no kp·δq
    act = torch.full((2, a.num_actions), 0.5)
    for _ in range(40):  # past settling
        a.step(act)
        b.step(act)
    assert np.abs(b.ctl.last_tau - a.ctl.last_tau).max() > 1e-3

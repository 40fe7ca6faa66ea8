"""Training-environment contract, a smoke PPO run, and the checkpoint / resume round trip."""

import csv
import json
import os
from dataclasses import replace

import numpy as np
import pytest
import torch

from resloco.learn.config import E2E_UP_TRACKING
from resloco.learn.env import NUM_ACTIONS, NUM_OBS, NUM_PRIVILEGED, EnvConfig, ResidualFootstepEnv
from resloco.learn.train import CurriculumConfig, PPOConfig, TrainConfig, train
from resloco.sim.randomize import RandomizationRanges

FLAT = RandomizationRanges(terrain_kinds=("flat",), terrain_probs=(1.0,))


def test_env_contract_shapes_dtypes_and_determinism():
    cfg = EnvConfig(num_envs=3, seed=5, ranges=FLAT)
    a, b = ResidualFootstepEnv(cfg), ResidualFootstepEnv(cfg)
    oa, ob = a.get_observations()["policy"], b.get_observations()["policy"]
    assert oa.shape == (3, NUM_OBS) and oa.dtype == torch.float32
    torch.testing.assert_close(oa, ob)
    act = torch.zeros(3, NUM_ACTIONS)
    for _ in range(5):
        oa, ra, da, ea = a.step(act)
        ob, rb, db, eb = b.step(act)
    torch.testing.assert_close(oa["policy"], ob["policy"])
    torch.testing.assert_close(ra, rb)
    assert ra.shape == (3,) and da.dtype == torch.bool and ea["time_outs"].dtype == torch.bool
    assert torch.isfinite(oa["policy"]).all() and torch.isfinite(ra).all()
    c = ResidualFootstepEnv(replace(cfg, seed=6))
    assert not torch.allclose(c.get_observations()["policy"], a.get_observations()["policy"])


def test_time_out_is_not_a_failure_and_failure_is_not_a_time_out():
    cfg = EnvConfig(num_envs=2, seed=0, episode_length=3, r_fail=-100.0,  # resloco train --env.r-fail
                    ranges=replace(FLAT, cmd_vel=((0, 0), (0, 0), (0, 0)), init_rpy_deg=((0, 0),) * 3))
    env = ResidualFootstepEnv(cfg)
    # env 1: turn the robot upside down, so it fails at the next check
    d = env.sim.worlds[1].data
    d.qpos[3:7] = [0.0, 1.0, 0.0, 0.0]
    env.sim.qpos[1] = d.qpos
    outs = [env.step(torch.zeros(2, NUM_ACTIONS)) for _ in range(3)]
    _, r1, d1, e1 = outs[0]
    assert bool(d1[1]) and not bool(e1["time_outs"][1]) and float(r1[1]) == cfg.r_fail
    _, _, d3, e3 = outs[2]
    assert bool(d3[0]) and bool(e3["time_outs"][0])
    # action bounds: out-of-range actions are clipped to the documented residual bounds
    env.step(torch.full((2, NUM_ACTIONS), 5.0))
    np.testing.assert_allclose(env.ctl.dp_res_h[0], np.broadcast_to(cfg.dp_scale, (4, 3)))
    np.testing.assert_allclose(env.ctl.dphi_res[0], cfg.dphi_scale)


@pytest.mark.parametrize("workers,rollout", [(1, "async"), (2, "async"), (2, "sync")])
def test_smoke_training_checkpoint_and_resume(tmp_path, workers, rollout):
    cfg = TrainConfig(env=EnvConfig(num_envs=4, seed=1, ranges=FLAT),
                      ppo=PPOConfig(num_steps_per_env=8, critic_warmup=0), iterations=2, workers=workers,
                      rollout=rollout, save_every=1, val_every=0)
    out = str(tmp_path / "run")
    train(cfg, out, progress=False)
    ck = torch.load(os.path.join(out, "checkpoint.pt"), weights_only=False)
    assert ck["iter"] == 1
    w0 = {k: v.clone() for k, v in ck["actor_state_dict"].items()}
    train(replace(cfg, iterations=4), out, resume=True, progress=False)
    ck2 = torch.load(os.path.join(out, "checkpoint.pt"), weights_only=False)
    assert ck2["iter"] == 3
    with open(os.path.join(out, "curve.csv")) as f:
        rows = list(csv.DictReader(f))
    assert [int(r["iteration"]) for r in rows] == [0, 1, 2, 3]
    assert os.path.exists(os.path.join(out, "curve.png"))
    changed = any(not torch.equal(w0[k], ck2["actor_state_dict"][k]) for k in w0)
    assert changed  # PPO really updated the policy
    # where the time went (resloco bench train): every worker stepped, and the parts add up
    from resloco.throughput import time_breakdown

    with open(os.path.join(out, "timing.json")) as f:
        timing = json.load(f)
    assert len(timing["workers"]) == workers
    for w in timing["workers"]:
        assert w["steps"] == 2 * 8 and w["physics_s"] > 0 and w["qp_solver_s"] > 0
        assert w["physics_s"] + w["controller_s"] + w["reset_s"] <= w["step_s"] <= w["wall_s"]
        assert w["qp_solver_s"] <= w["mpc_s"] <= w["controller_s"]
    shares = time_breakdown(timing)
    assert all(0.0 <= v <= 1.0 for v in shares.values()), shares
    assert 0.99 < sum(v for k, v in shares.items() if not k.startswith("main")) < 1.01
    from resloco.throughput import cpu_use

    cpu = cpu_use(timing)
    if workers > 1:  # user and system CPU of the processes, in cores: at most the machine's
        assert set(cpu) == {"workers_user", "workers_system", "main_user", "main_system"}
        assert cpu["workers_user"] > 0 and all(0 <= v <= (os.cpu_count() or 1) + 0.5 for v in cpu.values())
    with pytest.raises(ValueError, match="resume"):
        train(cfg, str(tmp_path / "empty"), resume=True, progress=False)


def test_async_rollout_trains_exactly_as_the_sync_loop_in_one_process(tmp_path):
    # one process, same seed: the async path (collect, then replay into rsl_rl's storage) draws the same
    # actions as rsl_rl's act / process_env_step loop, so the whole update must come out bit-identical;
    # episodes of 5 ticks make time-outs (bootstrapped) happen inside the 12-step rollout
    cfg = TrainConfig(env=EnvConfig(num_envs=3, seed=4, ranges=FLAT, episode_length=5),
                      ppo=PPOConfig(num_steps_per_env=12, critic_warmup=0), iterations=2, workers=1, save_every=1,
                      val_every=0)
    cks = {}
    for mode in ("sync", "async"):
        train(replace(cfg, rollout=mode), str(tmp_path / mode), progress=False)
        cks[mode] = torch.load(str(tmp_path / mode / "checkpoint.pt"), weights_only=False)
        with open(tmp_path / mode / "curve.csv") as f:
            cks[mode]["rows"] = list(csv.DictReader(f))
    for part in ("actor_state_dict", "critic_state_dict"):
        a, b = cks["sync"][part], cks["async"][part]
        assert all(torch.equal(a[k], b[k]) for k in a), part
    for ra, rb in zip(cks["sync"]["rows"], cks["async"]["rows"]):
        assert ra["loss_value"] == rb["loss_value"] and ra["mean_return"] == rb["mean_return"]
    first = cks["sync"]["rows"][0]  # episodes ended inside the rollout, by time-out rather than falls
    assert float(first["mean_episode_length"]) == 5.0 and float(first["failure_rate"]) == 0.0


def test_async_rollout_in_worker_processes_is_consistent():
    from rsl_rl.runners import OnPolicyRunner

    from resloco.learn.workers import ParallelEnv

    cfg = TrainConfig(env=EnvConfig(num_envs=4, seed=2, ranges=FLAT), ppo=PPOConfig(num_steps_per_env=6), val_every=0)
    env = ParallelEnv(cfg.env, workers=2)
    try:
        runner = OnPolicyRunner(env, cfg.ppo.rsl_rl(), log_dir=None, device="cpu")
        obs0 = env.get_observations()["critic"].numpy()
        r = env.rollout(runner.alg.actor, runner.alg.critic, 6)
        assert r["obs"].shape == (6, 4, NUM_OBS + NUM_PRIVILEGED) and r["actions"].shape == (6, 4, NUM_ACTIONS)
        assert r["values"].shape == (6, 4, 1) and r["log_prob"].shape == (6, 4)
        np.testing.assert_array_equal(r["obs"][0], obs0)  # the rollout starts where the env was
        np.testing.assert_array_equal(env.get_observations()["critic"].numpy(), r["last_obs"])
        assert np.isfinite(r["obs"]).all() and np.isfinite(r["rewards"]).all()
        mean, std = r["dist"]
        lp = torch.distributions.Normal(torch.from_numpy(mean), torch.from_numpy(std)).log_prob(
            torch.from_numpy(r["actions"])).sum(-1)
        np.testing.assert_allclose(lp.numpy(), r["log_prob"], rtol=1e-5, atol=1e-5)
        assert np.std(r["actions"] - mean) > 0  # sampled, not the mean
        # the two workers draw their own noise
        assert not np.allclose(r["actions"][:, :2] - mean[:, :2], r["actions"][:, 2:] - mean[:, 2:])
        with torch.inference_mode():
            v = runner.alg.critic(env.get_observations())
        r2 = env.rollout(runner.alg.actor, runner.alg.critic, 1)
        np.testing.assert_allclose(r2["values"][0], v.numpy(), rtol=1e-6, atol=1e-6)  # same critic there
    finally:
        env.close()
    with pytest.raises(ValueError, match="rollout"):
        TrainConfig(rollout="threads")


def test_the_command_level_draws_commands_apart_from_the_curriculum_level():
    flat = RandomizationRanges(terrain_kinds=("flat",), terrain_probs=(1.0,), payload_mass=(1.0, 2.0))
    apart = ResidualFootstepEnv(EnvConfig(num_envs=4, seed=1, level=0.0, command_level=1.0, ranges=flat))
    coupled = ResidualFootstepEnv(EnvConfig(num_envs=4, seed=1, level=0.0, ranges=flat))
    assert np.all(coupled.cmd == 0.0) and np.abs(apart.cmd).max() > 0.5  # full commands at level 0
    assert np.all(np.abs(apart.cmd) <= [2.0, 1.0, 1.0])
    assert [w.cfg.payload_mass for w in apart.sim.worlds] == [0.0] * 4  # the payload keeps the level


def test_curriculum_scales_the_ranges_and_moves_with_the_fall_hazard():
    full = RandomizationRanges()
    easy = full.scaled(0.0)
    assert easy.cmd_vel == ((0.0, 0.0),) * 3 and easy.friction == (1.0, 1.0) and easy.bumpiness == (0.0, 0.0)
    half = full.scaled(0.5)
    assert half.cmd_vel[0] == (-1.0, 1.0) and half.friction == (0.7, 1.0) and half.payload_mass == (-0.5, 2.5)
    assert full.scaled(1.0) == full
    with pytest.raises(ValueError, match="level"):
        full.scaled(1.5)
    apart = full.scaled(0.0, command_level=1.0)  # the commands on their own level
    assert apart.cmd_vel == full.cmd_vel and apart.payload_mass == (0.0, 0.0) and apart.bumpiness == (0.0, 0.0)
    assert full.scaled(1.0, command_level=0.25).cmd_vel[0] == (-0.5, 0.5)
    with pytest.raises(ValueError, match="command_level"):
        full.scaled(0.5, command_level=-0.1)
    with pytest.raises(ValueError, match="command_level"):
        EnvConfig(command_level=2.0)
    c = CurriculumConfig(start=0.2, step=0.05, up_below=0.3, down_above=1.0)
    assert c.next_level(0.2, 0.1) == 0.25 and c.next_level(0.2, 2.0) == 0.15 and c.next_level(0.2, 0.5) == 0.2
    assert c.next_level(1.0, 0.0) == 1.0 and c.next_level(0.0, 5.0) == 0.0
    assert CurriculumConfig(enabled=False).next_level(0.3, 5.0) == 1.0
    # the tracking floor: baseline-RL's level rises only while it tracks, the residual variants' on falls alone
    assert c.tracking_floor("res-all") == 0.0 and c.tracking_floor("jpos-dynRL") == 0.0
    assert c.tracking_floor("baseline-RL") == E2E_UP_TRACKING
    assert CurriculumConfig(up_tracking=0.9).tracking_floor("res-all") == 0.9
    floor = c.tracking_floor("baseline-RL")
    assert c.next_level(0.4, 0.0, 0.8, floor) == 0.4 and c.next_level(0.4, 0.0, 1.1, floor) == 0.45
    assert c.next_level(0.4, 2.0, 1.4, floor) == 0.35  # falls still lower it
    assert c.next_level(0.4, 0.0, float("nan"), 0.0) == 0.45  # no tracking logged: no condition
    with pytest.raises(ValueError, match="up_tracking"):
        CurriculumConfig(up_tracking=2.0)
    # episodes drawn at level 0 have no command and no tilt
    env = ResidualFootstepEnv(EnvConfig(num_envs=2, seed=0, ranges=FLAT, level=0.0))
    assert np.all(env.cmd == 0.0) and all(np.all(p.init_rpy == 0.0) for p in env._params)


def test_resume_continues_the_curriculum_level(tmp_path):
    cur = CurriculumConfig(start=0.4, step=0.1, up_below=1e9, down_above=2e9)  # always up
    cfg = TrainConfig(env=EnvConfig(num_envs=2, seed=1, ranges=FLAT), ppo=PPOConfig(num_steps_per_env=4),
                      iterations=2, workers=1, save_every=1, curriculum=cur, val_every=0)
    out = str(tmp_path / "run")
    train(cfg, out, progress=False)
    train(replace(cfg, iterations=3), out, resume=True, progress=False)
    with open(os.path.join(out, "curve.csv")) as f:
        levels = [float(r["level"]) for r in csv.DictReader(f)]
    assert levels == pytest.approx([0.4, 0.5, 0.6])


def test_validation_pass_keeps_the_best_policy(tmp_path):
    cfg = TrainConfig(env=EnvConfig(num_envs=2, seed=1, ranges=FLAT), ppo=PPOConfig(num_steps_per_env=4),
                      iterations=2, workers=1, save_every=1, val_every=1, val_episodes=2, val_duration=1.5,
                      val_table2=1)
    out = str(tmp_path / "run")
    train(cfg, out, progress=False)
    train(replace(cfg, iterations=3, val_every=2), out, resume=True, progress=False)
    with open(os.path.join(out, "curve.csv")) as f:
        rows = list(csv.DictReader(f))
    val = [r["val_success"] for r in rows]
    assert val[2] == "" and all(0.0 <= float(v) <= 1.0 for v in val[:2])  # iteration 2 is not a multiple of 2
    assert [r["val_table2_strict"] in ("0", "1") for r in rows[:2]] == [True, True]
    assert rows[2]["val_table2_strict"] == ""
    best = torch.load(os.path.join(out, "best.pt"), weights_only=False)
    assert best["iter"] == int(np.argmax([float(v) for v in val[:2]]))  # the first of the best
    assert os.path.exists(os.path.join(out, "val", "eval.md"))
    with pytest.raises(ValueError, match="val_disturbances='wind' is not known"):
        replace(cfg, val_disturbances="wind")


def test_freeze_hidden_trains_only_the_output_layer(tmp_path):
    cfg = TrainConfig(env=EnvConfig(num_envs=2, seed=1, ranges=FLAT),
                      ppo=PPOConfig(num_steps_per_env=8, critic_warmup=0), iterations=1, workers=1, save_every=1,
                      val_every=0)
    out = str(tmp_path / "run")
    train(cfg, out, progress=False)
    before = torch.load(os.path.join(out, "checkpoint.pt"), weights_only=False)["actor_state_dict"]
    train(replace(cfg, iterations=3), out, resume=True, progress=False, freeze_hidden=True)
    after = torch.load(os.path.join(out, "checkpoint.pt"), weights_only=False)["actor_state_dict"]
    layers = sorted({k.split(".")[1] for k in before if k.startswith("mlp.") and k.endswith(".weight")}, key=int)
    for i in layers[:-1]:  # hidden layers kept
        assert torch.equal(before[f"mlp.{i}.weight"], after[f"mlp.{i}.weight"])
    assert not torch.equal(before[f"mlp.{layers[-1]}.weight"], after[f"mlp.{layers[-1]}.weight"])
    with open(os.path.join(out, "config.json")) as f:
        assert json.load(f)["freeze_hidden"] is True


def test_critic_warmup_keeps_the_actor_then_releases_it(tmp_path):
    cfg = TrainConfig(env=EnvConfig(num_envs=2, seed=1, ranges=FLAT),
                      ppo=PPOConfig(num_steps_per_env=8, critic_warmup=2), iterations=1, workers=1, save_every=1,
                      val_every=0)
    out = str(tmp_path / "run")
    cks = []
    for n in (1, 2, 3):
        train(replace(cfg, iterations=n), out, resume=n > 1, progress=False)
        cks.append(torch.load(os.path.join(out, "checkpoint.pt"), weights_only=False))
    actor = [{k: v for k, v in c["actor_state_dict"].items() if k.startswith(("mlp", "distribution"))} for c in cks]
    assert all(torch.equal(actor[0][k], actor[1][k]) for k in actor[0])  # iterations 0, 1: frozen
    assert any(not torch.equal(cks[0]["critic_state_dict"][k], cks[1]["critic_state_dict"][k])
               for k in cks[0]["critic_state_dict"] if k.startswith("mlp"))  # the critic learned
    assert any(not torch.equal(actor[1][k], actor[2][k]) for k in actor[1])  # iteration 2: released
    # the residual policy starts near zero: the output layer was shrunk
    assert float(cks[0]["actor_state_dict"]["mlp.4.weight"].abs().max()) < 0.01


def test_dataset_is_collected_in_chunks(tmp_path):
    from resloco.learn.dataset import OBS_RD_DIM, dataset_size, load_dataset
    from resloco.residual.learned import ACC_SLOT, F_SLOT

    root = str(tmp_path / "ds")
    env = ResidualFootstepEnv(EnvConfig(num_envs=2, seed=0, ranges=FLAT, dataset_dir=root, dataset_chunk=10))
    for _ in range(40):
        env.step(torch.zeros(2, NUM_ACTIONS))
    env.dataset.flush()
    n, nbytes = dataset_size(root)
    assert n == 80 and nbytes > 0
    ds = load_dataset(root)
    assert ds["obs_rd"].shape == (80, OBS_RD_DIM) and ds["label"].shape == (80, 12)
    assert np.isfinite(ds["obs_rd"]).all()
    # the previous filtered residual in o_RD is the label of the previous tick of the same env
    env0 = ds["episode"] == ds["episode"][0]
    np.testing.assert_allclose(ds["obs_rd"][env0][1:, F_SLOT], ds["label"][env0][:-1], atol=1e-6)
    # the filtered accelerometer: about 0 in the drop at the spawn (free fall), then +g along the trunk's z
    # once the robot has landed (on average: it walks, so the trunk accelerates a few m/s² about it)
    acc = ds["obs_rd"][:, ACC_SLOT]
    assert np.all(acc[ds["tick"] == 0, 2] < 5.0)
    landed = ds["tick"] >= 25
    assert abs(acc[landed, 2].mean() - 9.81) < 1.0 and np.all(np.abs(acc[landed, 2] - 9.81) < 4.0), acc[landed]
    assert np.all(np.abs(acc[landed, :2].mean(axis=0)) < 1.5) and np.all(np.abs(acc[landed, :2]) < 6.0)


def test_deployed_policy_matches_the_trained_actor(tmp_path):
    """PolicyFootstepResidual (numpy in, numpy out) gives the rsl_rl actor's deterministic action."""
    from rsl_rl.runners import OnPolicyRunner

    from resloco.residual.footstep import PolicyFootstepResidual

    cfg = TrainConfig(env=EnvConfig(num_envs=4, seed=2, ranges=FLAT), ppo=PPOConfig(num_steps_per_env=8),
                      iterations=1, workers=1, save_every=1, val_every=0)
    out = str(tmp_path / "run")
    train(cfg, out, progress=False)
    env = ResidualFootstepEnv(cfg.env)
    runner = OnPolicyRunner(env, cfg.ppo.rsl_rl(), log_dir=None, device="cpu")
    runner.load(os.path.join(out, "checkpoint.pt"))
    actor = runner.get_inference_policy()
    obs = env.get_observations()
    with torch.inference_mode():
        ref = actor(obs).numpy()
    pol = PolicyFootstepResidual(os.path.join(out, "checkpoint.pt"), 4)
    np.testing.assert_allclose(pol.action(obs["policy"].numpy()), ref, atol=1e-5)


def test_res_all_runs_closed_loop_from_a_checkpoint(tmp_path):
    from resloco.experiments.episode import EpisodeConfig, run_episodes

    cfg = TrainConfig(env=EnvConfig(num_envs=2, seed=3, ranges=FLAT), ppo=PPOConfig(num_steps_per_env=4),
                      iterations=1, workers=1, save_every=1, val_every=0)
    out = str(tmp_path / "run")
    train(cfg, out, progress=False)
    res = run_episodes([EpisodeConfig(cmd=(0.3, 0, 0), duration=1.0)], controller="res-all",
                       policy=os.path.join(out, "checkpoint.pt"))[0]
    assert np.isfinite(res["trace"]["foothold"]).all()
    assert res["summary"]["controller"] == "res-all"


def test_curve_keeps_rows_written_before_a_column_was_added(tmp_path):
    from resloco.learn.curves import read_curve, write_curve

    path = str(tmp_path / "curve.csv")
    write_curve(path, [{"iteration": 0, "mean_return": 1.0}, {"iteration": 1, "mean_return": 2.0, "update_s": 3.0}])
    rows = read_curve(path)
    assert [r["iteration"] for r in rows] == ["0", "1"] and rows[0]["update_s"] == "" and rows[1]["update_s"] == "3.0"


def test_payload_position_is_drawn_per_episode_within_its_range():
    env = ResidualFootstepEnv(EnvConfig(num_envs=4, seed=3, ranges=FLAT, level=1.0))
    pos = []
    for i, w in enumerate(env.sim.worlds):
        p = w.model.body_pos[w.payload_id]
        np.testing.assert_allclose(p, env._payload_pos[i])
        assert abs(p[0]) <= 0.25 and abs(p[1]) <= 0.10 and p[2] == 0.05
        pos.append(tuple(p))
    assert len(set(pos)) == 4  # not all at the centre
    env.reset_envs(np.array([True, False, False, False]))
    w = env.sim.worlds[0]
    np.testing.assert_allclose(w.model.body_pos[w.payload_id], env._payload_pos[0])
    assert tuple(w.model.body_pos[w.payload_id]) != pos[0]  # a fresh draw for the new episode
    centre = ResidualFootstepEnv(EnvConfig(num_envs=2, seed=3, ranges=FLAT, level=1.0, payload_pos_range=(0.0, 0.0)))
    assert all(tuple(w.model.body_pos[w.payload_id]) == (0.0, 0.0, 0.05) for w in centre.sim.worlds)


def test_phase_bias_starts_a_fresh_run_there_and_shifts_a_resumed_one(tmp_path):
    cfg = TrainConfig(env=EnvConfig(num_envs=2, seed=1, ranges=FLAT),
                      ppo=PPOConfig(num_steps_per_env=4, critic_warmup=1, phase_init_bias=0.5), iterations=1,
                      workers=1, save_every=1, val_every=0)
    out = str(tmp_path / "run")
    train(cfg, out, progress=False)
    b0 = torch.load(os.path.join(out, "checkpoint.pt"), weights_only=False)["actor_state_dict"]["mlp.4.bias"].clone()
    assert torch.allclose(b0[12:16], torch.full((4,), 0.5)) and torch.all(b0[:12] == 0.0)
    # resume with a shift: added to the loaded phase means, and the actor stays frozen for critic_warmup
    train(replace(cfg, iterations=2), out, resume=True, progress=False, phase_shift=-0.25)
    b1 = torch.load(os.path.join(out, "checkpoint.pt"), weights_only=False)["actor_state_dict"]["mlp.4.bias"]
    assert torch.allclose(b1[12:16], b0[12:16] - 0.25) and torch.equal(b1[:12], b0[:12])
    # reset the head: the foothold outputs start near zero again, the phase mean at the given bias
    torch.manual_seed(0)
    ck = os.path.join(out, "checkpoint.pt")
    c = torch.load(ck, weights_only=False)
    c["actor_state_dict"]["mlp.4.weight"] += 1.0
    torch.save(c, ck)
    train(replace(cfg, iterations=3), out, resume=True, progress=False, phase_shift=0.5, reset_head=True)
    sd = torch.load(ck, weights_only=False)["actor_state_dict"]
    assert float(sd["mlp.4.weight"].abs().max()) < 0.01
    assert torch.allclose(sd["mlp.4.bias"], torch.tensor([0.0] * 12 + [0.5] * 4))


def test_resume_with_another_gamma_retrains_the_critic_first(tmp_path):
    cfg = TrainConfig(env=EnvConfig(num_envs=2, seed=1, ranges=FLAT),
                      ppo=PPOConfig(num_steps_per_env=4, critic_warmup=1, learning_rate=1e-2), iterations=2,
                      workers=1, save_every=1, val_every=0)
    out = str(tmp_path / "run")
    train(cfg, out, progress=False)  # iteration 0 critic only, iteration 1 moves the actor
    ck = os.path.join(out, "checkpoint.pt")

    def actor():
        return {k: v.clone() for k, v in torch.load(ck, weights_only=False)["actor_state_dict"].items()}

    a1 = actor()
    # the same γ: no more critic-only iterations, the actor moves
    train(replace(cfg, iterations=3), out, resume=True, progress=False)
    a2 = actor()
    assert any(not torch.equal(a1[k], a2[k]) for k in a1 if not k.startswith("obs_normalizer"))
    # another γ: iteration 3 trains the critic alone (the actor is kept), iteration 4 moves it again
    g = replace(cfg, ppo=replace(cfg.ppo, gamma=0.99))
    train(replace(g, iterations=4), out, resume=True, progress=False)
    a3 = actor()
    assert all(torch.equal(a2[k], a3[k]) for k in a2 if not k.startswith("obs_normalizer"))
    train(replace(g, iterations=5), out, resume=True, progress=False)
    a4 = actor()
    assert any(not torch.equal(a3[k], a4[k]) for k in a3 if not k.startswith("obs_normalizer"))
    with open(os.path.join(out, "config.json")) as f:
        assert json.load(f)["train"]["ppo"]["gamma"] == 0.99
    # a resumed run with a bigger batch counts its policy steps on from where the run was
    train(replace(g, iterations=6, ppo=replace(g.ppo, num_steps_per_env=8)), out, resume=True, progress=False)
    with open(os.path.join(out, "curve.csv")) as f:
        steps = [int(float(r["policy_steps"])) for r in csv.DictReader(f)]
    assert steps == [8, 16, 24, 32, 40, 56]


def test_a_worker_that_dies_is_restarted_and_the_rollout_completes():
    import signal

    from rsl_rl.runners import OnPolicyRunner

    from resloco.learn.workers import ParallelEnv

    cfg = TrainConfig(env=EnvConfig(num_envs=4, seed=3, ranges=FLAT), ppo=PPOConfig(num_steps_per_env=4), val_every=0)
    env = ParallelEnv(cfg.env, workers=2)
    try:
        runner = OnPolicyRunner(env, cfg.ppo.rsl_rl(), log_dir=None, device="cpu")
        env.rollout(runner.alg.actor, runner.alg.critic, 4)
        os.kill(env.procs[1].pid, signal.SIGKILL)  # dies between two rollouts
        env.procs[1].join(timeout=10)
        with pytest.warns(RuntimeWarning, match="worker 1 died"):
            r = env.rollout(runner.alg.actor, runner.alg.critic, 4)
        assert env.restarts == 1 and env.procs[1].is_alive()
        assert r["obs"].shape == (4, 4, NUM_OBS + NUM_PRIVILEGED) and np.isfinite(r["rewards"]).all()
        env.set_level(0.5)  # the restarted worker takes commands
        os.kill(env.procs[0].pid, signal.SIGKILL)  # and one that dies before a sync step
        env.procs[0].join(timeout=10)
        with pytest.warns(RuntimeWarning, match="worker 0 died"):
            obs, rew, done, extras = env.step(torch.zeros(4, NUM_ACTIONS))
        assert env.restarts == 2
        assert done[:2].all() and extras["time_outs"][:2].all() and not done[2:].any()
        assert len(env.timing_summary()) == 2
    finally:
        env.close()


def test_a_killed_training_resumes_from_its_last_checkpoint(tmp_path):
    import signal
    import subprocess
    import sys
    import time

    out = tmp_path / "run"
    args = [sys.executable, "-m", "resloco.cli", "train", "--out", str(out), "--env.num-envs", "2", "--workers", "1",
            "--ppo.num-steps-per-env", "8", "--save-every", "2", "--val-every", "0", "--ppo.critic-warmup", "1"]
    proc = subprocess.Popen([*args, "--iterations", "400"], stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        t0 = time.time()
        while time.time() - t0 < 240:  # until the second checkpoint is on disk
            if (out / "curve.csv").exists() and len((out / "curve.csv").read_text().splitlines()) >= 5:
                break
            time.sleep(0.2)
        time.sleep(1.0)
        proc.send_signal(signal.SIGKILL)
        proc.wait(timeout=30)
    finally:
        if proc.poll() is None:
            proc.kill()
    ck = torch.load(out / "checkpoint.pt", weights_only=True)
    done = int(ck["iter"]) + 1
    assert 4 <= done < 400 and "rng" in ck["infos"]
    with open(out / "curve.csv") as f:
        assert len(list(csv.DictReader(f))) == done  # the curve is written with the checkpoint
    count = float(ck["actor_state_dict"]["obs_normalizer.count"])
    r = subprocess.run([*args, "--iterations", str(done + 2), "--resume"], capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr[-2000:]
    with open(out / "curve.csv") as f:
        rows = list(csv.DictReader(f))
    assert [int(x["iteration"]) for x in rows] == list(range(done + 2))
    steps = [int(float(x["policy_steps"])) for x in rows]
    assert steps == sorted(steps) and steps[-1] == (done + 2) * 16
    ck2 = torch.load(out / "checkpoint.pt", weights_only=True)
    assert float(ck2["actor_state_dict"]["obs_normalizer.count"]) > count  # the normaliser went on
    assert not torch.equal(ck2["infos"]["rng"]["torch"], ck["infos"]["rng"]["torch"])


def test_stand_prob_zeroes_whole_episodes_commands_and_leaves_the_other_draws():
    base = ResidualFootstepEnv(EnvConfig(num_envs=8, seed=3))
    half = ResidualFootstepEnv(EnvConfig(num_envs=8, seed=3, stand_prob=0.5))
    every = ResidualFootstepEnv(EnvConfig(num_envs=8, seed=3, stand_prob=1.0))
    assert np.all(every.cmd == 0.0) and np.abs(base.cmd).min(axis=1).max() > 0
    standing = np.all(half.cmd == 0.0, axis=1)
    assert 0 < standing.sum() < 8
    np.testing.assert_array_equal(half.cmd[~standing], base.cmd[~standing])
    for a, b in zip(base._params, half._params):  # friction, payload, terrain: the same episodes
        assert a.friction == b.friction and a.payload_mass == b.payload_mass and a.terrain == b.terrain
    with pytest.raises(ValueError, match="stand_prob"):
        EnvConfig(stand_prob=1.5)


def test_timing_report_skips_an_answer_that_is_not_one():
    """A run stopped mid-rollout gets the rollout's answer to its timing request: no timing.json of it."""
    from resloco.learn.train import _worker_timing

    good = [{"step_s": 1.0, "wall_s": 2.0}, {"step_s": 1.5, "wall_s": 2.0}]
    assert _worker_timing(good, 9.0) == good
    assert _worker_timing({"step_s": 1.0}, 9.0) == [{"step_s": 1.0, "wall_s": 9.0}]  # an env in this process
    assert _worker_timing([{"obs": [[0.5]], "rewards": [0.1]}, good[1]], 9.0) is None

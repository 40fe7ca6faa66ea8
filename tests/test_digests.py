"""Closed-loop digests: a few short seeded episodes of every controller, and a few steps of the training
env, pinned to the values stored in ``tests/digests.json``.

A refactor that must leave behaviour unchanged (one leg tick, one episode runner, a faster path) keeps
these equal to 1e-9; a change that is meant to alter behaviour (a new shipped π_RF, a new default)
rewrites them with ``RESLOCO_UPDATE_DIGESTS=1 pytest tests/test_digests.py`` and says so in its commit.
The digests are exact on one machine; another CPU or BLAS may round differently (README, results)."""

import json
import os
from pathlib import Path

import numpy as np
import pytest
import torch

from resloco.controllers import CONTROLLERS
from resloco.experiments.episode import run_episodes
from resloco.experiments.evaluate import eval_set
from resloco.learn.env import EnvConfig, ResidualFootstepEnv

STORE = Path(__file__).with_name("digests.json")
UPDATE = os.environ.get("RESLOCO_UPDATE_DIGESTS") == "1"
KEYS = ("rms_vel_error", "distance", "rms_roll", "rms_pitch", "fall_time", "shin_contact_time")


def _check(name: str, got: dict) -> None:
    store = json.loads(STORE.read_text()) if STORE.exists() else {}
    if UPDATE:
        store[name] = got
        STORE.write_text(json.dumps(store, indent=1, sort_keys=True) + "\n")
        return
    assert name in store, f"no stored digest for {name}: run with RESLOCO_UPDATE_DIGESTS=1"
    want = store[name]
    assert set(got) == set(want)
    for k, v in want.items():
        if v is None or isinstance(v, bool):
            assert got[k] == v, f"{name}.{k}: {got[k]} != stored {v}"
        else:
            np.testing.assert_allclose(got[k], v, rtol=1e-9, atol=1e-12, err_msg=f"{name}.{k}")


@pytest.mark.parametrize("controller", CONTROLLERS)
def test_closed_loop_digest(controller):
    """Three 2 s Table I episodes (seed 77: flat, rough and stepped ground among them) of each controller."""
    eps = eval_set(77, 3, 2.0)
    res = run_episodes(eps, controller=controller)
    got = {}
    for i, r in enumerate(res):
        s = r["summary"]
        got[f"{i}.success"] = bool(s["success"])
        for k in KEYS:
            v = s[k]
            got[f"{i}.{k}"] = None if v is None or (isinstance(v, float) and np.isnan(v)) else float(v)
    assert any(got[f"{i}.distance"] > 0.05 for i in range(3)), "no episode walked: the digest pins nothing"
    _check(f"episode/{controller}", got)


def test_training_env_digest(tmp_path):
    """30 steps of the training env (4 envs, mixed terrain, pushes) under a fixed action sequence."""
    env = ResidualFootstepEnv(EnvConfig(num_envs=4, seed=11, dataset_dir=None))
    g = torch.Generator().manual_seed(5)
    ret = np.zeros(4)
    for _ in range(30):
        obs, rew, done, _ = env.step(0.3 * torch.randn(4, 16, generator=g))
        ret += rew.numpy()
    got = {"return": ret.tolist(), "qpos_sum": float(np.abs(env.sim.qpos).sum()),
           "obs_sum": float(obs["policy"].abs().sum()), "critic_sum": float(obs["critic"].abs().sum())}
    _check("env/steps30", got)

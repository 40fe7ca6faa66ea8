"""The Ray backend: episodes as Ray tasks, training workers as Ray actors, on a local cluster."""

import numpy as np
import pytest
import torch

ray = pytest.importorskip("ray")

from resloco.experiments.episode import EpisodeConfig  # noqa: E402
from resloco.experiments.evaluate import run_variants  # noqa: E402
from resloco.learn.env import NUM_ACTIONS, NUM_OBS, NUM_PRIVILEGED, EnvConfig  # noqa: E402
from resloco.parallel import Backend  # noqa: E402
from resloco.sim.randomize import RandomizationRanges  # noqa: E402

FLAT = RandomizationRanges(terrain_kinds=("flat",), terrain_probs=(1.0,))


@pytest.fixture(scope="module")
def cluster():
    ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False, configure_logging=False)
    yield "auto"
    ray.shutdown()


def test_ray_tasks_give_the_local_results(cluster):
    eps = [EpisodeConfig(cmd=(0.4, 0.0, 0.0), duration=1.5), EpisodeConfig(cmd=(0.0, 0.3, 0.2), duration=1.5)]
    names = ("vanilla-mpc", "res-dyn")
    local = run_variants(names, eps, batch=1)
    remote = run_variants(names, eps, batch=1, ray=cluster)
    one_at_a_time = run_variants(names, eps, batch=1, backend=Backend(ray=cluster, ray_in_flight=1))
    for n in names:
        for a, b, c in zip(local[n], remote[n], one_at_a_time[n]):
            assert a["success"] == b["success"] == c["success"]
            assert a["rms_vel_error"] == b["rms_vel_error"] == c["rms_vel_error"]


def test_backend_refuses_a_bad_in_flight_limit():
    with pytest.raises(ValueError, match="ray_in_flight 0"):
        Backend(ray="local", ray_in_flight=0)


def test_training_workers_as_ray_actors_survive_a_dead_actor(cluster):
    from rsl_rl.runners import OnPolicyRunner

    from resloco.learn.train import PPOConfig
    from resloco.learn.workers import ParallelEnv

    env = ParallelEnv(EnvConfig(num_envs=4, seed=2, ranges=FLAT, fused_leg_loop=False), workers=2, ray=cluster)
    try:
        runner = OnPolicyRunner(env, PPOConfig(num_steps_per_env=4).rsl_rl(), log_dir=None, device="cpu")
        r = env.rollout(runner.alg.actor, runner.alg.critic, 4)
        assert r["obs"].shape == (4, 4, NUM_OBS + NUM_PRIVILEGED)
        ray.kill(env.handles[0])
        with pytest.warns(RuntimeWarning, match="worker 0 died"):
            r = env.rollout(runner.alg.actor, runner.alg.critic, 4)
        assert env.restarts == 1 and np.isfinite(r["rewards"]).all()
        obs, rew, done, _ = env.step(torch.zeros(4, NUM_ACTIONS))
        assert obs["policy"].shape == (4, NUM_OBS) and not done.any()
        env.set_level(0.3)
        assert len(env.timing_summary()) == 2
    finally:
        env.close()


def test_one_thread_limits_torch_and_every_blas_library():
    """A worker's thread pools after ``one_thread``: torch and each BLAS library that numpy and SciPy
    loaded run one thread (run in a child process, so this process keeps its own pools)."""
    import subprocess
    import sys

    code = (
        "import json, scipy.linalg, numpy, torch\n"
        "from threadpoolctl import threadpool_info\n"
        "from resloco.parallel import one_thread\n"
        "one_thread()\n"
        "blas = [p['num_threads'] for p in threadpool_info() if p['user_api'] == 'blas']\n"
        "print(json.dumps({'torch': torch.get_num_threads(), 'blas': blas}))\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout
    got = __import__("json").loads(out.strip().splitlines()[-1])
    assert got["torch"] == 1
    assert len(got["blas"]) >= 1 and all(n == 1 for n in got["blas"]), got

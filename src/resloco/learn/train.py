"""`resloco train`: PPO (rsl-rl-lib) for the residual footstep module with Table IV's settings.

Run folder: ``config.json`` (with seed and git revision), ``curve.csv`` (one row per PPO iteration),
``checkpoint.pt`` (written atomically every ``save_every`` iterations and at the end), TensorBoard logs
under ``tb/``. ``--resume`` continues from ``checkpoint.pt`` with its iteration count and curve.
"""

from __future__ import annotations

import os
import resource
import time
from dataclasses import asdict

import numpy as np
import torch

from resloco.checkpoints import load_checkpoint, stamp
from resloco.experiments.evaluate import evaluate
from resloco.files import atomic_write, git_revision, write_json
from resloco.learn.config import ROLLOUTS, CurriculumConfig, PPOConfig, TrainConfig  # noqa: F401 - re-exported
from resloco.learn.curves import load_config, plot_curve, read_curve, write_curve
from resloco.learn.env import ResidualFootstepEnv, obs_dict
from resloco.learn.heads import last_linear, set_action_std, shift_phase_bias, small_last_layer
from resloco.learn.workers import ParallelEnv, collect, cpu_since
from resloco.residual.variants import ActionSpace, check_variant

PHASE = ActionSpace().slices()["phase"]
"""Where res-all's phase actions sit (the default of the helpers below)."""


class _EpisodeStats:
    """Episode returns / lengths / failures of the envs, from the step outputs."""

    def __init__(self, n: int):
        self.ret = np.zeros(n)
        self.len = np.zeros(n)
        self.done_ret: list[float] = []
        self.done_len: list[float] = []
        self.fails = 0
        self.dones = 0
        self.steps = 0
        self.tracking = 0.0

    def update(self, rew, done, timeout, tracking: float = float("nan")) -> None:
        """One env step of every env; ``tracking`` the step's mean tracking reward over the envs."""
        self.tracking += tracking * len(rew)
        self.steps += len(rew)
        self.ret += rew
        self.len += 1
        d = np.flatnonzero(done)
        self.done_ret += self.ret[d].tolist()
        self.done_len += self.len[d].tolist()
        self.fails += int((done & ~timeout).sum())
        self.dones += int(done.sum())
        self.ret[d] = 0.0
        self.len[d] = 0.0

    def pop(self) -> dict:
        out = {"mean_return": float(np.mean(self.done_ret)) if self.done_ret else float("nan"),
               "mean_episode_length": float(np.mean(self.done_len)) if self.done_len else float("nan"),
               "failure_rate": self.fails / max(self.dones, 1),
               "falls_per_step": self.fails / max(self.steps, 1),
               "tracking_reward": self.tracking / max(self.steps, 1)}
        self.done_ret, self.done_len, self.fails, self.dones, self.steps = [], [], 0, 0, 0
        self.tracking = 0.0
        return out


class _StatsEnv:
    """Wraps a VecEnv to record episode statistics (rsl_rl's runner only sees rewards)."""

    def __init__(self, env):
        self.env = env
        self.stats = _EpisodeStats(env.num_envs)

    def __getattr__(self, name):
        return getattr(self.env, name)

    def step(self, actions):
        obs, rew, done, extras = self.env.step(actions)
        self.stats.update(rew.numpy(), done.numpy(), extras["time_outs"].numpy(),
                          extras.get("log", {}).get("/tracking_reward", float("nan")))
        return obs, rew, done, extras

    def rollout(self, actor, critic, num_steps: int) -> dict:
        """An async rollout: in the worker processes (``ParallelEnv.rollout``) or, for one process, here."""
        if hasattr(self.env, "rollout"):
            out = self.env.rollout(actor, critic, num_steps)
        else:
            out = collect(self.env, actor, critic, num_steps)
        for t in range(num_steps):
            self.stats.update(out["rewards"][t], out["dones"][t], out["time_outs"][t], float(out["tracking"][t].mean()))
        return out


def make_env(cfg: TrainConfig):
    if cfg.workers > 1 or cfg.ray is not None:
        return ParallelEnv(cfg.env, workers=cfg.workers, ray=cfg.ray)
    return ResidualFootstepEnv(cfg.env)


def train(cfg: TrainConfig, out: str, resume: bool = False, progress: bool = True,
          phase_std: float | None = None, phase_shift: float = 0.0, reset_head: bool = False,
          freeze_hidden: bool = False, init_from: str | None = None) -> dict:
    """``phase_std``: on ``resume``, set the loaded policy's phase-action noise to this (None keeps it).
    ``phase_shift``: on ``resume``, add this to the loaded policy's mean phase actions (its output bias),
    then train the critic alone for ``cfg.ppo.critic_warmup`` iterations, since its values were learned for
    the unshifted policy. ``reset_head``: on ``resume``, first re-initialise the actor's output layer as a
    fresh run does (near-zero residual; the hidden layers, the observation normaliser, the action noise
    and the critic are kept), also followed by the critic-only iterations. ``freeze_hidden``: PPO updates
    only the actor's output layer and action noise (its hidden layers keep their weights; the critic
    learns as usual). ``init_from``: a fresh run starts from this checkpoint's actor (its estimator,
    observation normaliser and action noise included) and critic, a run of the same variant, e.g. one
    trained on easier ranges; the iteration count, the optimizer and the curriculum start afresh. A
    resumed run keeps the ``init_from`` of its first start (its config.json)."""
    from rsl_rl.runners import OnPolicyRunner

    parts = check_variant(cfg.env.variant).actions.slices()
    phase = parts.get("phase")
    os.makedirs(out, exist_ok=True)
    ckpt = os.path.join(out, "checkpoint.pt")
    if resume and not os.path.exists(ckpt):
        raise ValueError(f"--resume: no checkpoint at {ckpt}")
    if resume and init_from is not None:
        raise ValueError("--init-from starts a fresh run; --resume continues one from its own checkpoint")
    if resume:
        init_from = _previous_init(out)
    init_ck = _init_checkpoint(init_from, cfg) if init_from is not None and not resume else None
    prev_gamma = _previous_gamma(out) if resume else None
    gamma_changed = prev_gamma is not None and prev_gamma != cfg.ppo.gamma
    torch.manual_seed(cfg.seed)
    np.random.seed(cfg.seed)
    write_json(os.path.join(out, "config.json"), {"train": cfg, "git": git_revision(), "seed": cfg.seed,
                                                  "freeze_hidden": freeze_hidden, "init_from": init_from})
    if resume:  # fresh episodes after a restart rather than a replay of the first ones
        from dataclasses import replace

        start_guess = int(_load_run(ckpt)["iter"]) + 1
        cfg = replace(cfg, env=replace(cfg.env, seed=cfg.env.seed + 7919 * start_guess))
    level = cfg.curriculum.start if cfg.curriculum.enabled else 1.0
    if resume:
        prev = read_curve(os.path.join(out, "curve.csv"))
        if prev and "level" in prev[-1]:  # the level the last saved iteration moved to
            level = cfg.curriculum.next_level(float(prev[-1]["level"]), float(prev[-1]["fall_hazard"]),
                                              float(prev[-1].get("tracking_reward") or "nan"),
                                              cfg.curriculum.tracking_floor(cfg.env.variant))
    from dataclasses import replace as _replace

    cfg_run = _replace(cfg, env=_replace(cfg.env, level=level))
    env = _StatsEnv(make_env(cfg_run))
    e2e = check_variant(cfg.env.variant).end_to_end
    runner = OnPolicyRunner(env, cfg.ppo.rsl_rl(estimator=e2e), log_dir=None, device="cpu")
    est_opt = (torch.optim.Adam(runner.alg.actor.estimator.parameters(), lr=cfg.ppo.estimator_learning_rate)
               if e2e else None)
    env.obs_now = env.get_observations()
    start = 0
    if resume:
        ck = _load_run(ckpt)
        runner.alg.load(ck, None, True)
        runner.current_learning_iteration = int(ck["iter"])
        rng = (ck.get("infos") or {}).get("rng")
        if rng is not None:  # the shuffles and samples go on, not from the seed again
            _set_rng_state(rng)
        start = runner.current_learning_iteration + 1
        if cfg.ppo.schedule == "fixed":  # the configured rate, not the one saved with the optimizer
            for g in runner.alg.optimizer.param_groups:
                g["lr"] = cfg.ppo.learning_rate
            runner.alg.learning_rate = cfg.ppo.learning_rate
        if phase_std is not None:
            set_action_std(runner.alg.actor, phase_std, phase)
        if reset_head:
            last_linear(runner.alg.actor).reset_parameters()
            small_last_layer(runner.alg.actor, cfg.ppo.last_layer_scale)
        if phase_shift:
            shift_phase_bias(runner.alg.actor, phase_shift, phase)
    elif init_ck is not None:
        try:
            runner.alg.load(init_ck, {"actor": True, "critic": True}, True)
        except RuntimeError as err:
            first = str(err).strip().splitlines()[0]
            raise ValueError(f"--init-from {init_from}: its networks do not fit variant {cfg.env.variant} "
                             f"({first})") from None
    else:
        small_last_layer(runner.alg.actor, cfg.ppo.last_layer_scale)
        if cfg.ppo.phase_init_std is not None:
            set_action_std(runner.alg.actor, cfg.ppo.phase_init_std, phase)
        if cfg.ppo.phase_init_bias:
            shift_phase_bias(runner.alg.actor, cfg.ppo.phase_init_bias, phase)
        set_action_std(runner.alg.actor, cfg.ppo.target_init_std, parts.get("targets"))
    if freeze_hidden:
        last = last_linear(runner.alg.actor)
        for m in runner.alg.actor.mlp.modules():
            if isinstance(m, torch.nn.Linear) and m is not last:
                m.requires_grad_(False)
    # critic-only iterations: counted from the run's first iteration, or afresh after a changed head or γ
    # (the critic's values were learned for the old policy or the old discount)
    afresh = resume and (reset_head or phase_shift or gamma_changed)
    warm_until = start + cfg.ppo.critic_warmup if afresh else cfg.ppo.critic_warmup
    curve_path = os.path.join(out, "curve.csv")
    rows = read_curve(curve_path) if resume else []
    rows = [r for r in rows if int(r["iteration"]) < start]
    steps_per_it = cfg.env.num_envs * cfg.ppo.num_steps_per_env
    writer = None
    try:
        from torch.utils.tensorboard import SummaryWriter

        writer = SummaryWriter(os.path.join(out, "tb"))
    except ImportError:
        pass
    bar = None
    if progress:
        from tqdm import tqdm

        bar = tqdm(total=cfg.iterations, initial=start, desc="PPO", unit="it")
    val_best = max((float(r["val_success"]) for r in rows if r.get("val_success", "") != ""), default=-1.0)
    t0 = time.time()
    cpu0 = resource.getrusage(resource.RUSAGE_SELF)
    update_total = 0.0
    try:
        for it in range(start, cfg.iterations):
            t_it = time.time()
            losses = _iteration(runner, env, cfg.ppo.num_steps_per_env, freeze_actor=it < warm_until,
                                rollout=cfg.rollout, parts=parts, estimator_opt=est_opt)
            stats = env.stats.pop()
            dt = time.time() - t_it
            hazard = stats.pop("falls_per_step") * cfg.env.episode_steps()
            # counted on from the last row: a resumed run may use another batch size than its past
            steps_before = int(float(rows[-1]["policy_steps"])) if rows else it * steps_per_it
            stat_keys = ("update_s", "kl", "clip_fraction", "learning_rate", *(STD_COLUMNS[n] for n in parts))
            rows.append({"iteration": it, "policy_steps": steps_before + steps_per_it,
                         "steps_per_s": steps_per_it / dt, **stats, "fall_hazard": hazard, "level": level,
                         "worker_restarts": getattr(env.env, "restarts", 0),
                         **{k: losses[k] for k in stat_keys},
                         **{f"loss_{k}": float(v) for k, v in losses.items() if k not in stat_keys}})
            update_total += losses["update_s"]
            if writer is not None:
                for k, v in rows[-1].items():
                    if k != "iteration":
                        writer.add_scalar(f"train/{k}", float(v), it)
            if bar is not None:
                bar.update(1)
                bar.set_postfix(ret=f"{stats['mean_return']:.1f}", hazard=f"{hazard:.2f}", level=f"{level:.2f}")
            # validation: the initial policy (the actor is frozen through the first, critic-only iteration)
            # and every val_every iterations
            first = it == 0 and cfg.ppo.critic_warmup > 0
            if cfg.val_every and ((it + 1) % cfg.val_every == 0 or first):
                t_val = time.time()
                val = _validate(runner, cfg, out, it)
                rows[-1].update(val_success=val["success_rate"], val_rms_vel_error=val["rms_vel_error_mean"])
                if cfg.val_table2:
                    rows[-1]["val_table2_strict"] = _validate_table2(cfg, out)
                rows[-1]["val_s"] = time.time() - t_val
                if val["success_rate"] > val_best:
                    val_best = val["success_rate"]
                    _save(runner, os.path.join(out, "best.pt"), it, cfg)
                if bar is not None:
                    bar.write(f"iteration {it}: validation success {100 * val['success_rate']:.1f} % "
                              f"(best {100 * val_best:.1f} %)")
            new_level = cfg.curriculum.next_level(level, hazard, float(rows[-1]["tracking_reward"]),
                                                  cfg.curriculum.tracking_floor(cfg.env.variant))
            if new_level != level:
                level = new_level
                env.set_level(level)
            if (it + 1) % cfg.save_every == 0 or it + 1 == cfg.iterations:
                _save(runner, ckpt, it, cfg)
                write_curve(curve_path, rows)
                plot_curve(out)
    finally:
        if bar is not None:
            bar.close()
        try:  # where the time went, for `resloco bench train`
            tm = _worker_timing(env.env.timing_summary(), time.time() - t0)
            if tm is not None:
                write_json(os.path.join(out, "timing.json"), {
                    "workers": tm, "main": {"wall_s": time.time() - t0, "update_s": update_total, **cpu_since(cpu0)}})
        except Exception:  # noqa: BLE001 - a report, never a reason to lose the run's files
            pass
        if hasattr(env.env, "close"):
            env.env.close()
        elif getattr(env.env, "dataset", None) is not None:
            env.env.dataset.flush()
        if writer is not None:
            writer.close()
    return {"iterations": cfg.iterations, "wall_s": time.time() - t0, "curve": curve_path, "checkpoint": ckpt}


def _worker_timing(tm, wall_s: float) -> list[dict] | None:
    """The per-worker timing report from ``timing_summary`` (a list from worker processes, a dict from
    an env in this process, which gets ``wall_s``), or None where an answer is not one: a run stopped
    in the middle of a rollout (Ctrl-C, SIGTERM) gets the rollout's answer instead."""
    rows = tm if isinstance(tm, list) else [{**tm, "wall_s": wall_s}]
    return rows if all(isinstance(w, dict) and "step_s" in w for w in rows) else None


def _init_checkpoint(path: str, cfg: TrainConfig) -> dict:
    """The checkpoint a fresh run starts from (``train(init_from=)``), with a one-line error where it is
    missing or was trained with another joint interface (its networks' fit is checked on loading)."""
    ck = _load_run(path, "--init-from checkpoint")
    e2e = (ck.get("infos") or {}).get("end_to_end")
    if e2e is not None and e2e != asdict(cfg.env.e2e):
        raise ValueError(f"--init-from {path}: trained with the joint interface {e2e}; this run has "
                         f"{asdict(cfg.env.e2e)}")
    return ck


def _previous_init(out: str) -> str | None:
    """The checkpoint the run in ``out`` started from (its config.json's ``init_from``), or None."""
    try:
        return load_config(out).get("init_from")
    except (OSError, ValueError, AttributeError):
        return None


def _previous_gamma(out: str) -> float | None:
    """The discount the run in ``out`` was trained with (its config.json), or None if unknown."""
    try:
        return float(load_config(out)["train"]["ppo"]["gamma"])
    except (OSError, KeyError, TypeError, ValueError):
        return None


def _iteration(runner, env, num_steps: int, freeze_actor: bool = False, rollout: str = "sync",
               parts: dict[str, slice] = ActionSpace().slices(), estimator_opt=None) -> dict:
    """One PPO iteration: collect num_steps per env, then update (rsl_rl's algorithm, our loop). With
    ``freeze_actor`` the actor's network and action noise get no gradient (the critic learns; the
    observation normaliser keeps its statistics). ``rollout``: ``sync`` steps the envs from
    here (rsl_rl's ``act`` / ``process_env_step`` at every step); ``async`` has the workers run the whole
    rollout with copies of the actor and critic (``workers.collect``) and then replays it into rsl_rl's
    storage through the same ``process_env_step`` (time-out bootstrap included). ``estimator_opt``: the
    actor has a state estimator (baseline-RL); after the PPO update it is regressed on the rollout
    (:func:`~resloco.learn.estimator.fit_estimator`) with this optimizer."""
    alg = runner.alg
    alg.train_mode()
    obs = env.obs_now
    with torch.inference_mode():
        if rollout == "async":
            r = env.rollout(alg.actor, alg.critic, num_steps)
            tr = alg.transition
            for t in range(num_steps):
                tr.hidden_states = (alg.actor.get_hidden_state(), alg.critic.get_hidden_state())
                tr.observations = obs_dict(r["obs"][t], env.num_policy_obs)
                tr.actions = torch.from_numpy(r["actions"][t])
                tr.values = torch.from_numpy(r["values"][t])
                tr.actions_log_prob = torch.from_numpy(r["log_prob"][t])
                tr.distribution_params = tuple(torch.from_numpy(p[t]) for p in r["dist"])
                alg.process_env_step(None, torch.from_numpy(r["rewards"][t]), torch.from_numpy(r["dones"][t]),
                                     {"time_outs": torch.from_numpy(r["time_outs"][t])})
            obs = obs_dict(r["last_obs"], env.num_policy_obs)
        else:
            for _ in range(num_steps):
                actions = alg.act(obs)
                obs, rewards, dones, extras = env.step(actions)
                alg.process_env_step(obs, rewards, dones, extras)
        alg.compute_returns(obs)
    env.obs_now = obs
    t_update = time.perf_counter()
    batch = next(alg.storage.mini_batch_generator(1, 1))  # the whole rollout, for the update's statistics
    # a frozen actor gets no gradient, so its KL stays 0 and the adaptive schedule keeps the critic's rate
    params = list(alg.actor.parameters())
    trainable = [p.requires_grad for p in params]
    if freeze_actor:
        for p in params:
            p.requires_grad_(False)
    try:
        losses = dict(alg.update())
    finally:
        for p, t in zip(params, trainable):
            p.requires_grad_(t)
    if estimator_opt is not None:
        from resloco.learn.estimator import ESTIMATE_TARGETS, fit_estimator

        k = env.num_policy_obs
        targets = batch.observations["critic"][:, k:][:, ESTIMATE_TARGETS]
        losses.update(fit_estimator(alg.actor, estimator_opt, batch.observations["policy"].clone(),
                                    targets.clone(), alg.num_learning_epochs, alg.num_mini_batches))
    losses["update_s"] = time.perf_counter() - t_update
    losses.update(_update_stats(alg, batch, parts))
    return losses


STD_COLUMNS = {"footholds": "std_foothold", "phase": "std_phase", "dynamics": "std_dynamics", "joints": "std_joints",
               "targets": "std_targets"}
"""The curve's column for the mean action noise of each part of the action (``ActionSpace.PARTS``)."""


def _update_stats(alg, batch, parts: dict[str, slice] = ActionSpace().slices()) -> dict:
    """What the update did to the policy, over the whole rollout: mean KL(old ‖ new), the fraction of
    samples whose probability ratio left the clip range, the learning rate, the mean action noise of the
    foothold and phase actions."""
    with torch.inference_mode():
        alg.actor(batch.observations, stochastic_output=True)
        new = tuple(p.clone() for p in alg.actor.output_distribution_params)
        logp = alg.actor.get_output_log_prob(batch.actions)
        kl = alg.actor.get_kl_divergence(batch.old_distribution_params, new).mean()
        ratio = torch.exp(logp - batch.old_actions_log_prob.squeeze(-1))
        clipped = ((ratio - 1.0).abs() > alg.clip_param).float().mean()
        std = new[1].mean(dim=0)
    return {"kl": float(kl), "clip_fraction": float(clipped), "learning_rate": float(alg.learning_rate),
            **{STD_COLUMNS[name]: float(std[sl].mean()) for name, sl in parts.items()}}


def _validate(runner, cfg: TrainConfig, out: str, it: int) -> dict:
    """The current policy as its controller (res-all, or the variant trained) on the validation set
    (deterministic: the actor's mean)."""
    path = os.path.join(out, "val_policy.pt")
    _save(runner, path, it, cfg)
    name = cfg.env.variant
    res = evaluate((name,), out=os.path.join(out, "val"), seed=cfg.val_seed, n=cfg.val_episodes,
                   policy=path, jobs=max(1, min(cfg.workers, cfg.val_episodes)), duration=cfg.val_duration,
                   disturbances=cfg.val_disturbances, batch=-(-cfg.val_episodes // max(1, cfg.workers)),
                   verbose=False, ray=cfg.ray)
    return res[name]


def _validate_table2(cfg: TrainConfig, out: str) -> int:
    """Of ``cfg.val_table2`` seeded variants of Table II's push sequence, how many the policy just
    validated (``val_policy.pt``, as its controller) survives by the strict rule."""
    from resloco.experiments.robustness import RobustnessScenario, survival_of

    got = survival_of(RobustnessScenario(), cfg.val_table2, cfg.env.variant,
                      policy=os.path.join(out, "val_policy.pt"))
    return int(sum(got["success_strict"]))


def _save(runner, path: str, it: int, cfg: TrainConfig) -> None:
    """The runner's checkpoint; baseline-RL's also carries its joint interface (``end_to_end``: the PD
    gains, the action scale and bound, the policy period), which every later run of the policy uses."""
    runner.current_learning_iteration = it
    infos = {"resloco": stamp("pi_rf"), "rng": _rng_state()}
    if check_variant(cfg.env.variant).end_to_end:
        infos["end_to_end"] = asdict(cfg.env.e2e)
    atomic_write(path, lambda tmp: runner.save(tmp, infos=infos))


def _rng_state() -> dict:
    """The main process's torch and numpy random states (mini-batch shuffles, sampling), as tensors."""
    kind, keys, pos, has_gauss, cached = np.random.get_state()
    return {"torch": torch.get_rng_state(), "numpy_keys": torch.from_numpy(keys.astype(np.int64)),
            "numpy_pos": int(pos), "numpy_has_gauss": int(has_gauss), "numpy_cached": float(cached)}


def _set_rng_state(st: dict) -> None:
    torch.set_rng_state(st["torch"])
    np.random.set_state(("MT19937", st["numpy_keys"].numpy().astype(np.uint32), st["numpy_pos"],
                         st["numpy_has_gauss"], st["numpy_cached"]))


def _load_run(path: str, what: str = "--resume checkpoint") -> dict:
    """A training checkpoint (``checkpoint.pt`` of a run folder), loaded safely; ``what`` names it in
    errors."""
    return load_checkpoint(path, what, ("actor_state_dict", "critic_state_dict", "optimizer_state_dict", "iter"),
                           kind="pi_rf")

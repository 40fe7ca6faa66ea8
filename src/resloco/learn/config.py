"""The training configuration of ``resloco train``: PPO (Table IV and the recipe of ``docs/training.md``),
the curriculum, and the run."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from resloco.learn.env import EnvConfig
from resloco.sim.randomize import DISTURBANCES


@dataclass(frozen=True)
class PPOConfig:
    """Table IV of the paper, plus raisimGymTorch-style defaults where the paper is silent."""

    hidden_dims: tuple[int, ...] = (256, 128)
    activation: str = "lrelu"
    num_steps_per_env: int = 200
    num_mini_batches: int = 4
    num_learning_epochs: int = 4
    learning_rate: float = 5e-4
    """Initial learning rate; the adaptive schedule moves it to keep the KL near ``desired_kl``."""
    gamma: float = 0.996
    lam: float = 0.95
    clip_param: float = 0.2
    value_loss_coef: float = 0.5
    clip_value_loss: bool = False
    """rsl_rl's clipped value loss (V moves at most ``clip_param`` per update). Off: with returns of
    several units the clipped critic lagged the policy by many iterations."""
    entropy_coef: float = 0.0
    max_grad_norm: float = 0.5
    desired_kl: float = 0.01
    schedule: str = "adaptive"
    """Learning-rate schedule: rsl_rl's "adaptive" (KL-driven, ``desired_kl``) or "fixed" (Table IV's
    rate throughout)."""
    init_std: float = 0.15
    """Initial action noise of the twelve foothold actions (actions are in [−1, 1]; 0.15 is 1.5 cm). The
    controller holds a leg's foothold residual from lift-off to touchdown, so the noise moves each
    touchdown once instead of jittering the swing target at every tick."""
    phase_init_std: float | None = 0.5
    """Initial action noise of the four phase actions (None: ``init_std``). The controller applies their
    mean, held over a segment, so a segment's rate varies by 0.25·``dphi_scale`` per tick (1σ)."""
    phase_init_bias: float = 0.0
    """Initial mean of the four phase actions (in [−1, 1] before scaling; 0.5 runs the gait 1.3x as fast).
    A fresh run's output layer starts near zero (``last_layer_scale``), so this is where it starts; 0 is
    the zero residual, i.e. res-dyn."""
    critic_warmup: int = 20
    """PPO iterations at the start in which only the critic learns (the actor stays the initial
    residual): with an untrained critic the advantages are noise."""
    last_layer_scale: float = 0.01
    """The actor's output layer is initialised at this fraction of the default (see _small_last_layer)."""

    def __post_init__(self):
        if self.schedule not in ("fixed", "adaptive"):
            raise ValueError(f"PPO schedule {self.schedule!r} is not known; allowed: fixed, adaptive")

    def rsl_rl(self) -> dict:
        model = {"class_name": "MLPModel", "hidden_dims": list(self.hidden_dims), "activation": self.activation,
                 "obs_normalization": True}
        return {
            "num_steps_per_env": self.num_steps_per_env,
            "save_interval": 10**9,  # we checkpoint ourselves, atomically
            "obs_groups": {"actor": ["policy"], "critic": ["critic"]},
            "multi_gpu": None,
            "check_for_nan": True,
            "logger": "tensorboard",
            "algorithm": {"class_name": "PPO", "num_learning_epochs": self.num_learning_epochs,
                          "num_mini_batches": self.num_mini_batches, "clip_param": self.clip_param,
                          "gamma": self.gamma, "lam": self.lam, "value_loss_coef": self.value_loss_coef,
                          "entropy_coef": self.entropy_coef, "learning_rate": self.learning_rate,
                          "use_clipped_value_loss": self.clip_value_loss,
                          "max_grad_norm": self.max_grad_norm, "schedule": self.schedule,
                          "desired_kl": self.desired_kl},
            "actor": {**model, "distribution_cfg": {"class_name": "GaussianDistribution",
                                                    "init_std": self.init_std}},
            "critic": dict(model),
        }


@dataclass(frozen=True)
class CurriculumConfig:
    """Automatic curriculum over the Table I ranges (``RandomizationRanges.scaled``). After every PPO
    iteration the fall hazard, falls per episode length of walking (falls / env steps × episode length),
    moves the level: up by ``step`` below ``up_below``, down by ``step`` above ``down_above``."""

    enabled: bool = True
    start: float = 0.2
    step: float = 0.05
    up_below: float = 0.3
    down_above: float = 1.0

    def __post_init__(self):
        if not 0.0 <= self.start <= 1.0:
            raise ValueError(f"curriculum start={self.start!r} is invalid; allowed: 0 <= start <= 1")
        if not (0.0 < self.step <= 1.0 and 0.0 <= self.up_below < self.down_above):
            raise ValueError(f"curriculum step={self.step!r}, up_below={self.up_below!r}, "
                             f"down_above={self.down_above!r} are invalid; allowed: 0 < step <= 1, "
                             "0 <= up_below < down_above")

    def next_level(self, level: float, hazard: float) -> float:
        if not self.enabled:
            return 1.0
        if hazard < self.up_below:
            level += self.step
        elif hazard > self.down_above:
            level -= self.step
        return float(np.clip(round(level, 6), 0.0, 1.0))


ROLLOUTS = ("async", "sync")


@dataclass(frozen=True)
class TrainConfig:
    env: EnvConfig = field(default_factory=EnvConfig)
    ppo: PPOConfig = field(default_factory=PPOConfig)
    curriculum: CurriculumConfig = field(default_factory=CurriculumConfig)
    iterations: int = 500
    """PPO iterations; each is num_envs × num_steps_per_env policy steps (20 000 by default)."""
    workers: int = 2
    rollout: str = "async"
    """How a PPO rollout is collected (``learn.workers``): ``async``, each worker runs the policy on its own
    envs for the whole rollout; ``sync``, the main process runs the policy and every env step waits for all
    workers (how the shipped π_RF was trained)."""
    save_every: int = 5
    seed: int = 0
    val_every: int = 50
    """Every this many iterations, evaluate the deterministic policy as ``res-all`` on a fixed validation
    set (``resloco eval``'s draw with ``val_seed``) and keep the best in ``best.pt``; 0 disables. The
    training return is not the eval's success: it is measured on the noisy policy, includes pushes and
    off-centre payloads, and rewards tracking, so a run can improve its return while it loses on the eval."""
    val_episodes: int = 100
    val_seed: int = 2000
    """The validation set's seed (the held-out eval uses 1000, training draws its own)."""
    val_duration: float = 10.0
    ray: str | None = None
    """Run the workers as Ray actors on this cluster (``resloco.parallel.init_ray``: local, auto or an
    address), and the validation as Ray tasks; None: local processes."""
    val_disturbances: str = "none"
    """``resloco eval --disturbances``: none (Table I only) or train (also pushes and payload positions)."""

    def __post_init__(self):
        for name, ok, allowed in (("val_every", self.val_every >= 0, ">= 0"),
                                  ("val_episodes", self.val_episodes >= 1, ">= 1"),
                                  ("val_duration", self.val_duration > 0, "> 0")):
            if not ok:
                raise ValueError(f"train {name}={getattr(self, name)!r} is invalid; allowed: {allowed}")
        if self.rollout not in ROLLOUTS:
            raise ValueError(f"train rollout={self.rollout!r} is not known; allowed: {', '.join(ROLLOUTS)}")
        if self.val_disturbances not in DISTURBANCES:
            raise ValueError(f"train val_disturbances={self.val_disturbances!r} is not known; allowed: "
                             f"{', '.join(DISTURBANCES)}")

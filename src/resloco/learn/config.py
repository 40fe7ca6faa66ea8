"""The training configuration of ``resloco train``: the training env (:class:`EnvConfig`), PPO (Table IV
and the recipe of ``docs/training.md``), the curriculum, and the run. Plain dataclasses without torch, so
the command line is generated from them cheaply."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Literal

import numpy as np

from resloco.control.controller import ControllerConfig
from resloco.control.end_to_end import EndToEndConfig
from resloco.residual.footstep import DP_SCALE, DPHI_SCALE
from resloco.residual.variants import check_variant
from resloco.sim.randomize import DISTURBANCES, Disturbances, RandomizationRanges, first_push_time


@dataclass(frozen=True)
class EndToEndRewards:
    """baseline-RL's shaping terms, beside the tracking kernels, staying alive, the torque term and the
    failure reward it shares with the residual variants (``ResidualFootstepEnv._shaping_e2e``). Per
    second, like those: each tick earns 0.01 s of them. The vertical-velocity, roll/pitch-rate,
    action-rate, collision (shin) and air-time weights are legged_gym's base-config values (the ones its
    A1 task keeps); the tilt term is ours (legged_gym's base config weighs orientation 0)."""

    c_vz: float = -2.0
    """Weight of the squared vertical trunk velocity ((m/s)²)."""
    c_rp_rate: float = -0.05
    """Weight of the squared roll and pitch rates ((rad/s)²)."""
    c_tilt: float = -1.0
    """Weight of the squared horizontal part of gravity in the trunk frame (in g²): tilt."""
    c_action_rate: float = -0.01
    """Weight of the squared change of the action between ticks (actions in [−1, 1])."""
    c_shin: float = -1.0
    """Weight of a shin (calf) touching the ground (the strict fall rule's contact)."""
    r_air_time: float = 1.0
    """Weight of each foot's air time minus 0.5 s, at the tick it touches down, while the command is
    above 0.1 (m/s + rad/s)."""
    only_positive: bool = False
    """Clip each step's reward, all terms but the failure reward summed, at 0 (legged_gym's
    ``only_positive_rewards``): the shaping terms then cannot make an early fall pay."""


@dataclass(frozen=True)
class EnvConfig:
    num_envs: int = 100
    """Worlds simulated side by side (split over the workers)."""
    seed: int = 0
    """Seed of the episodes' draws (with the env index and the episode count)."""
    episode_length: int = 1000
    """Controller periods per episode (10 s at 100 Hz; :meth:`episode_steps` counts them in policy
    steps)."""
    ranges: RandomizationRanges = field(default_factory=lambda: RandomizationRanges(randomize_mpc_weights=True))
    """Table I's ranges; the MPC weights are drawn per episode too (the paper's proposed model)."""
    level: float = 1.0
    """Curriculum level in [0, 1]: episodes are drawn from ``ranges.scaled(level)``; training moves it
    (see ``CurriculumConfig``), evaluation keeps the full ranges."""
    command_level: float | None = None
    """The level the commands are drawn at, apart from the curriculum's (``ranges.scaled``): 1 draws
    Table I's full command range from the first episode while terrain, payload and the rest follow
    the curriculum (legged_gym's practice). None: the commands scale with the curriculum level."""
    controller: ControllerConfig = field(default_factory=ControllerConfig)
    dp_scale: tuple[float, float, float] = DP_SCALE
    """Foothold residual per unit action, x, y, z (m, yaw-aligned frame)."""
    dphi_scale: float = DPHI_SCALE
    """Phase residual per unit action (phase per 100 Hz tick)."""
    w_lin: float = 1.0
    """Weight of the planar-velocity tracking kernel exp(−‖v_xy − v*_xy‖²/σ_v) (per second)."""
    w_ang: float = 0.5
    """Weight of the yaw-rate tracking kernel exp(−(ω_z − ω*_z)²/σ_ω) (per second)."""
    sigma_v: float = 0.25
    """σ_v of the velocity kernel ((m/s)²): an error of 0.5 m/s earns e⁻¹ of the weight."""
    sigma_w: float = 0.25
    """σ_ω of the yaw-rate kernel ((rad/s)²)."""
    r_alive: float = 0.5
    """Reward for staying up (per second)."""
    c_state: float = -0.1
    """Weight of the paper's state term ‖W(x* − x)‖ (per second)."""
    c_torque: float = -0.005
    """Weight of the paper's torque term ‖τ‖ (per second, τ in N m)."""
    c_foothold: float = 0.0
    """Weight of the foothold residuals' size ‖δp_res‖ over the four legs, in force (per second, m): a
    price on moving the footholds off the heuristic when nothing calls for it (0: not in the reward)."""
    r_fail: float = -2.0
    """Reward of the step that ends in a failure (once, not scaled by the tick period)."""
    failure: Literal["fall", "collapse"] = "fall"
    """What ends an episode as a failure (:meth:`~resloco.sim.batch.BatchSim.fallen`): "fall", the
    evaluation's fall rule (a trunk, hip or thigh on the ground, roll or pitch beyond 1 rad, or the trunk
    below half its nominal height); "collapse", only the trunk on the ground, the same tilt or the trunk
    below a third of its nominal height (near legged_gym's termination on base contact), for the
    end-to-end baseline, whose joint PD alone holds the trunk at 0.21 m; a hip or thigh contact then
    costs ``c_shin`` as a shin contact does. Validation and every evaluation keep the fall rule."""
    cmd_ramp: float = 1.0
    """Seconds over which a freshly sampled command ramps in from zero (a joystick, not a step), after
    the controller's settling time."""
    terrain_size: float = 6.0
    """Half-extent of each world's terrain (m); coming within ``closed_loop.EXIT_MARGIN`` of a heightfield's
    edge ends the episode as a time-out (flat ground is unbounded)."""
    rebuild_every: int = 5
    """Rebuild a world with a fresh terrain every this many of its resets (terrain is compiled in)."""
    max_pushes: int = Disturbances.max_pushes
    """Random pushes per episode, 0 to this many (an addition to Table I: the robustness experiments push
    the robot, and the residual-dynamics dataset should contain pushes)."""
    push_force: float = Disturbances.push_force
    """Largest push (N, horizontal, random direction) at curriculum level 1; scaled by the level."""
    push_duration: tuple[float, float] = Disturbances.push_duration
    """Range of a push's duration (s)."""
    payload_pos_range: tuple[float, float] = Disturbances.payload_pos_range
    """Half-ranges (m) of the payload's x, y position in the trunk frame (z = 0.05), uniform, scaled by the
    curriculum level; an addition to Table I, whose payload sits at the trunk centre: the robustness
    scenario puts 6 kg on the head (x = 0.25), and π_RD cannot learn a pitch residual it never saw.
    (0, 0) keeps the centre."""
    stand_prob: float = 0.0
    """Probability that an episode's command is zero (the robot holds its place), drawn per episode from
    its own generator (the Table I draws are unchanged): an addition to Table I, whose uniform command
    almost never asks to stand (0.05 % of its draws lie within 0.1 m/s and 0.1 rad/s of zero on every
    axis), while the robustness scenario (Table II) holds its place under the payload and the pushes."""
    dataset_dir: str | None = None
    """Collect residual-dynamics samples (o_RD, f̂) here while training; None disables."""
    dataset_max_samples: int | None = None
    """Stop collecting after this many samples per writer (None: no limit)."""
    dataset_env_stride: int = 1
    """Record only every this-many-th env (whole episodes, so history windows stay consecutive)."""
    dataset_chunk: int = 50_000
    """Samples per on-disk chunk."""
    writer_id: int = 0
    """Dataset writer id (one per worker process)."""
    fused_leg_loop: bool = True
    """Run the nine leg-control ticks between two MPC ticks world by world in one compiled call
    (:mod:`resloco.control.fused`): the same controller and physics, about 1.5x the throughput, equal to
    the numpy path to ~1e-14 after an env step but not bitwise. False runs the batched numpy loop (the
    reference)."""
    e2e: EndToEndConfig = field(default_factory=EndToEndConfig)
    """baseline-RL's joint PD gains and action scale (other variants ignore it)."""
    e2e_rewards: EndToEndRewards = field(default_factory=EndToEndRewards)
    """baseline-RL's shaping terms (other variants ignore them)."""
    variant: str = "res-all"
    """The learned controller trained (:data:`resloco.residual.variants.VARIANTS`): its action space and
    residual dynamics. Each runs the compiled leg loop (baseline-RL's ticks are its joint PD)."""

    def __post_init__(self):
        for name, ok, allowed in (("num_envs", self.num_envs >= 1, ">= 1"),
                                  ("episode_length", self.episode_length >= 1, ">= 1"),
                                  ("r_fail", self.r_fail <= 0, "<= 0 (the reward of a fall tick)"),
                                  ("dataset_env_stride", self.dataset_env_stride >= 1, ">= 1"),
                                  ("level", 0.0 <= self.level <= 1.0, "0 to 1"),
                                  ("command_level", self.command_level is None
                                   or 0.0 <= self.command_level <= 1.0, "None or 0 to 1"),
                                  ("stand_prob", 0.0 <= self.stand_prob <= 1.0, "0 to 1")):
            if not ok:
                raise ValueError(f"env {name}={getattr(self, name)!r} is invalid; allowed: {allowed}")
        if self.failure not in ("fall", "collapse") or (self.failure == "collapse"
                                                        and not check_variant(self.variant).end_to_end):
            raise ValueError(f"env failure={self.failure!r} is invalid for variant {self.variant}; allowed: fall, "
                             "or collapse for baseline-RL")
        check_variant(self.variant)
        if self.dataset_dir is not None and check_variant(self.variant).rd != "analytic":
            raise ValueError(f"env dataset_dir records the analytic residual; variant {self.variant} has none")

    def policy_period(self) -> float:
        """Seconds per policy step: the controller's period, or baseline-RL's own
        (``EndToEndConfig.policy_period``)."""
        return self.e2e.policy_period if check_variant(self.variant).end_to_end else self.controller.mpc_period

    def episode_steps(self) -> int:
        """Policy steps per episode: ``episode_length`` periods of the controller (10 s), counted in
        policy steps (baseline-RL's 50 Hz policy steps half as many)."""
        return int(round(self.episode_length * self.controller.mpc_period / self.policy_period()))

    def first_push_time(self) -> float:
        """Earliest start of a random push (s): half a second after settling and the command ramp."""
        return first_push_time(self.controller.gait.settle_time, self.cmd_ramp)




@dataclass(frozen=True)
class PPOConfig:
    """Table IV of the paper, plus raisimGymTorch-style defaults where the paper is silent."""

    hidden_dims: tuple[int, ...] = (256, 128)
    """Hidden layers of the actor and of the critic (Table IV)."""
    activation: str = "lrelu"
    """Activation of the hidden layers (rsl_rl's name; leaky ReLU, Table IV)."""
    num_steps_per_env: int = 200
    """Policy steps per env in each PPO update (Table IV)."""
    num_mini_batches: int = 4
    """Mini-batches per epoch of an update."""
    num_learning_epochs: int = 4
    """Passes over the rollout in each update."""
    learning_rate: float = 5e-4
    """Initial learning rate; the adaptive schedule moves it to keep the KL near ``desired_kl``."""
    gamma: float = 0.996
    """Discount (Table IV)."""
    lam: float = 0.95
    """GAE λ (Table IV)."""
    clip_param: float = 0.2
    """PPO's ratio clip (Table IV)."""
    value_loss_coef: float = 0.5
    """Weight of the value loss beside the surrogate."""
    clip_value_loss: bool = False
    """rsl_rl's clipped value loss (V moves at most ``clip_param`` per update). Off: with returns of
    several units the clipped critic lagged the policy by many iterations."""
    entropy_coef: float = 0.0
    """Weight of the entropy bonus."""
    max_grad_norm: float = 0.5
    """Gradient-norm clip of each step."""
    desired_kl: float = 0.01
    """KL per update the adaptive schedule aims for."""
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
    target_init_std: float = 1.0
    """Initial action noise of baseline-RL's joint-target actions (1.0 is 0.25 rad at the default
    ``EndToEndConfig.action_scale``, legged_gym's)."""
    estimator_learning_rate: float = 1e-3
    """Learning rate (Adam) of baseline-RL's state estimator, regressed after every PPO update for as many
    epochs and mini-batches as PPO uses."""
    critic_warmup: int = 20
    """PPO iterations at the start in which only the critic learns (the actor stays the initial
    residual): with an untrained critic the advantages are noise."""
    last_layer_scale: float = 0.01
    """The actor's output layer is initialised at this fraction of the default
    (``learn.heads.small_last_layer``)."""

    def __post_init__(self):
        if self.schedule not in ("fixed", "adaptive"):
            raise ValueError(f"PPO schedule {self.schedule!r} is not known; allowed: fixed, adaptive")
        for name, ok, allowed in (("learning_rate", self.learning_rate > 0, "> 0"),
                                  ("gamma", 0.0 < self.gamma < 1.0, "0 < gamma < 1"),
                                  ("num_steps_per_env", self.num_steps_per_env >= 1, ">= 1"),
                                  ("init_std", self.init_std > 0, "> 0"),
                                  ("phase_init_std", self.phase_init_std is None or self.phase_init_std > 0, "> 0"),
                                  ("phase_init_bias", -1.0 <= self.phase_init_bias <= 1.0, "-1 to 1"),
                                  ("critic_warmup", self.critic_warmup >= 0, ">= 0")):
            if not ok:
                raise ValueError(f"PPO {name}={getattr(self, name)!r} is invalid; allowed: {allowed}")

    def rsl_rl(self, estimator: bool = False) -> dict:
        """rsl_rl's runner configuration. ``estimator``: the actor carries baseline-RL's concurrently
        trained state estimator (:class:`~resloco.learn.estimator.EstimatorMLPModel`)."""
        model = {"class_name": "MLPModel", "hidden_dims": list(self.hidden_dims), "activation": self.activation,
                 "obs_normalization": True}
        actor = dict(model)
        if estimator:
            actor.update(class_name="resloco.learn.estimator:EstimatorMLPModel",
                         estimator_dims=list(self.hidden_dims))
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
            "actor": {**actor, "distribution_cfg": {"class_name": "GaussianDistribution",
                                                    "init_std": self.init_std}},
            "critic": dict(model),
        }


E2E_UP_TRACKING = 1.05
"""baseline-RL's curriculum rises only while its tracking reward is at least this (70 % of the 1.5
maximum), i.e. once it walks: standing earns it only at the smallest commands (about level 0.4)."""


@dataclass(frozen=True)
class CurriculumConfig:
    """Automatic curriculum over the Table I ranges (``RandomizationRanges.scaled``). After every PPO
    iteration the fall hazard, falls per episode length of walking (falls / env steps × episode length),
    moves the level: up by ``step`` below ``up_below`` (and while the rollout's tracking reward is at
    least :meth:`tracking_floor`), down by ``step`` above ``down_above``."""

    enabled: bool = True
    start: float = 0.2
    step: float = 0.05
    up_below: float = 0.3
    down_above: float = 1.0
    up_tracking: float | None = None
    """The rollout's tracking reward (per second, at most w_lin + w_ang = 1.5) the level needs to go up.
    None: 0 (no condition) for the residual variants, whose MPC walks from the first step, and
    ``E2E_UP_TRACKING`` for baseline-RL, whose policy starts by standing: a standing robot does not fall,
    so on falls alone the curriculum reaches level 1 before it has learned to walk (the tracking reward
    of standing falls from 1.30 at level 0.2 to 0.50 at 0.75)."""

    def __post_init__(self):
        if not 0.0 <= self.start <= 1.0:
            raise ValueError(f"curriculum start={self.start!r} is invalid; allowed: 0 <= start <= 1")
        if not (0.0 < self.step <= 1.0 and 0.0 <= self.up_below < self.down_above):
            raise ValueError(f"curriculum step={self.step!r}, up_below={self.up_below!r}, "
                             f"down_above={self.down_above!r} are invalid; allowed: 0 < step <= 1, "
                             "0 <= up_below < down_above")
        if self.up_tracking is not None and not 0.0 <= self.up_tracking <= 1.5:
            raise ValueError(f"curriculum up_tracking={self.up_tracking!r} is invalid; allowed: 0 <= up_tracking "
                             "<= 1.5 (the tracking reward's maximum)")

    def tracking_floor(self, variant: str) -> float:
        """The tracking reward the level needs to rise, for this variant (see ``up_tracking``)."""
        if self.up_tracking is not None:
            return self.up_tracking
        return E2E_UP_TRACKING if variant == "baseline-RL" else 0.0

    def next_level(self, level: float, hazard: float, tracking: float = float("nan"), floor: float = 0.0) -> float:
        """The level after an iteration with this fall hazard and tracking reward (``floor``: the
        tracking reward it needs to go up)."""
        if not self.enabled:
            return 1.0
        if hazard < self.up_below and (floor <= 0.0 or tracking >= floor):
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
    val_table2: int = 5
    """With each validation, also Table II's scenario (6 kg on the head, four 60 N pushes) in this many
    seeded variants of the push sequence (``resloco experiment robustness``'s): the number survived by
    the strict rule is ``val_table2_strict`` in the curve (0 disables). It is logged, not used to pick
    ``best.pt``."""

    def __post_init__(self):
        for name, ok, allowed in (("val_every", self.val_every >= 0, ">= 0"),
                                  ("val_episodes", self.val_episodes >= 1, ">= 1"),
                                  ("val_duration", self.val_duration > 0, "> 0"),
                                  ("val_table2", self.val_table2 >= 0, ">= 0")):
            if not ok:
                raise ValueError(f"train {name}={getattr(self, name)!r} is invalid; allowed: {allowed}")
        for name, lo in (("iterations", 1), ("workers", 1), ("save_every", 1)):
            if getattr(self, name) < lo:
                raise ValueError(f"train {name}={getattr(self, name)!r} is invalid; allowed: >= {lo}")
        if self.workers > self.env.num_envs:
            raise ValueError(f"train workers={self.workers} must not exceed env.num_envs={self.env.num_envs}")
        if self.rollout not in ROLLOUTS:
            raise ValueError(f"train rollout={self.rollout!r} is not known; allowed: {', '.join(ROLLOUTS)}")
        if self.val_disturbances not in DISTURBANCES:
            raise ValueError(f"train val_disturbances={self.val_disturbances!r} is not known; allowed: "
                             f"{', '.join(DISTURBANCES)}")

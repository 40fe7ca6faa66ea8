"""The ``resloco`` command line as typed dataclasses, one per command: tyro generates the parser, the
help (every flag with its default and unit) and the type checks from them. Where a flag sets a field of a
config dataclass, its default is that field's default, and whole configs are nested (``resloco run
--ctl.gait.t-stance 0.25``, ``resloco train --ppo.gamma 0.99 --env.num-envs 50``), so defaults live in
one place. Vectors are written with commas (``--cmd 0.5,0,0``, ``--payload-pos -0.15,0,0.05``)."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Annotated, Literal

import numpy as np
import tyro
from tyro.constructors import PrimitiveConstructorSpec

from resloco.closed_loop import ESTIMATORS
from resloco.control.controller import ControllerConfig
from resloco.experiments.episode import EpisodeConfig
from resloco.learn.config import TrainConfig
from resloco.learn.fit_rd import FitConfig
from resloco.sim.terrain import TERRAIN_KINDS, TerrainConfig
from resloco.sim.world import WorldConfig

EXPERIMENTS = ("nominal", "robustness", "sweep", "rd-compare", "factors", "ablation", "weights", "ood", "learning")
BENCHES = ("control", "train", "eval")


def parse_floats(text: str, n: int | None, flag: str = "value") -> tuple[float, ...]:
    """``text`` as comma-separated finite numbers (exactly ``n`` of them unless ``n`` is None; an empty
    text is no numbers); a ValueError names the text and what is allowed."""
    try:
        vals = tuple(float(v) for v in text.split(",")) if text.strip() else ()
    except ValueError:
        vals = None
    if vals is None or (n is not None and len(vals) != n) or not all(np.isfinite(vals)):
        want = f"{n} comma-separated numbers" if n is not None else "comma-separated numbers"
        raise ValueError(f"{flag} {text!r} is malformed; expected {want}")
    return vals


def _commas(n: int | None, metavar: str) -> PrimitiveConstructorSpec:
    """One command-line token of ``n`` comma-separated numbers (any number if None)."""
    return PrimitiveConstructorSpec(
        nargs=1, metavar=metavar,
        instance_from_str=lambda args: parse_floats(args[0], n),
        is_instance=lambda v: isinstance(v, tuple) and (n is None or len(v) == n),
        str_from_instance=lambda v: [",".join(f"{x:g}" for x in v)])


Vec3 = Annotated[tuple[float, float, float], _commas(3, "X,Y,Z")]
PushSpec = Annotated[tuple[float, float, float, float, float], _commas(5, "T,FX,FY,FZ,DUR")]
Numbers = Annotated[tuple[float, ...], _commas(None, "A,B,...")]
Terrain = Literal[TERRAIN_KINDS]
Estimator = Literal[ESTIMATORS]
NoPrefix = tyro.conf.arg(name="")

_C, _E, _W, _T = ControllerConfig(), EpisodeConfig(), WorldConfig(), TerrainConfig()


@dataclass
class Run:
    """Simulate one episode and write summary.json, traces (npz), plots and, with --video, a video."""

    controller: str = "vanilla-mpc"
    """vanilla-mpc | res-dyn | res-all | res-const | resdyn-window | a learned baseline (fpos-phase, phase,
    fpos-phase-dynRL, jpos-dynRL, baseline-RL) with --policy, or with its shipped checkpoint (baseline-RL's
    Table I run; the others' Table III-preset run of seed 0)."""
    policy: str | None = None
    """Policy checkpoint of res-all (π_RF) or a learned baseline (default: the shipped one)."""
    rd: Literal["analytic", "learned"] = "analytic"
    """Residual dynamics: analytic, or learned (π_RD)."""
    rd_checkpoint: str | None = None
    """--rd learned: π_RD checkpoint (default: the shipped one)."""
    rd_source: Literal["commanded", "measured"] = "commanded"
    """Forces in the analytic residual."""
    terrain: Terrain = "flat"
    """Ground kind."""
    terrain_height: float = _T.height
    """h_env: largest height difference of a non-flat terrain (m)."""
    friction: float = _W.friction
    """Ground friction coefficient μ."""
    payload: float = 0.0
    """Payload mass (kg), from --payload-at on."""
    payload_pos: Vec3 = _W.payload_pos
    """Payload position in the trunk frame (m)."""
    payload_at: float = _W.payload_at
    """Time the payload attaches (s)."""
    push: tyro.conf.UseAppendAction[tuple[PushSpec, ...]] = ()
    """A push on the trunk: time (s), force x, y, z (N, world frame), duration (s); repeatable."""
    cmd: Vec3 = _E.cmd
    """Command v_x (m/s), v_y (m/s), ω_z (rad/s), yaw-aligned frame."""
    duration: float = _E.duration
    """Episode length (s)."""
    seed: int = 0
    """Seed of the terrain."""
    estimator: Estimator = "ground-truth"
    """State the controller sees: ground truth, or the KF estimator."""
    blind_footholds: bool = False
    """Footholds at the height of each leg's last lift-off, not chosen on the terrain's height map."""
    out: str = "runs/run"
    """Output folder."""
    video: bool = False
    """Also render a video (MUJOCO_GL=egl off-screen)."""
    ctl: ControllerConfig = field(default_factory=ControllerConfig)
    """The controller's configuration (gait, MPC, swing and stance control, residual timing)."""
    again: str | None = None
    """Re-run the run in this folder: its saved command line (config.json), with the flags given here
    on top (e.g. a new --out)."""


@dataclass
class Demo:
    """vanilla-mpc, res-dyn and res-all side by side on the payload + push scenario (or --course)."""

    out: str = "runs/demo"
    """Output folder (--course: runs/demo_course unless given)."""
    policy: str | None = None
    """π_RF checkpoint for res-all (default: the shipped one)."""
    course: bool = False
    """Instead: the nominal controller on flat, rough and stepped ground."""
    duration: float = 6.0
    """--course: seconds per terrain."""
    video: bool = True
    """Render the side-by-side video and its still."""
    quick: bool = False
    """The scenario only up to just after the first push."""


@dataclass
class Experiment:
    """Named, seeded experiments: the paper's tables and figures and our own checks."""

    name: tyro.conf.Positional[Literal[EXPERIMENTS]]
    """nominal | robustness (Table II, Fig. 4) | sweep | rd-compare | factors | ablation (Table III) |
    weights (Fig. 5) | ood (Fig. 6) | learning (Fig. 7, from the training runs under --runs)."""
    controllers: str | None = None
    """Comma-separated controller[:rd[:estimator]], e.g. res-all:learned:kf (default: the experiment's)."""
    episodes: int | None = None
    """Episodes per cell: factors (default 50), ablation (100), weights (10), ood (20)."""
    quick: bool = False
    """ablation, weights, ood: 4 episodes of 3 s per cell; learning: two tiny trainings each of res-all and
    phase (a check that the protocol runs)."""
    runs: str = "checkpoints/learning"
    """learning, ablation: the folder of the Table III-preset training runs, RUNS/VARIANT/seedK (one
    ``resloco train --out`` each); ablation runs each learned controller's RUNS/NAME/seedK/checkpoint.pt where
    it exists, else its shipped checkpoint ("" for the shipped ones only)."""
    run_seed: int = 0
    """ablation: the K of RUNS/NAME/seedK."""
    merge: str | None = None
    """ablation: comma-separated folders of finished ablation runs on the same episodes, merged into one
    Table III over the training seeds they hold (mean and each seed; pairs within a seed); runs nothing."""
    jobs: int = 2
    """ablation, weights, ood: processes."""
    ray: str | None = None
    """Run on Ray: local (start one here) | auto (join this machine's cluster) | HOST:PORT."""
    trunk_mass: float | None = None
    """ablation: M of the payload cells M_p = k·M (kg; default the model's trunk, 5.2)."""
    extra_policy: tyro.conf.UseAppendAction[tuple[str, ...]] = ()
    """weights: NAME=CKPT, one more panel running that π_RF checkpoint as res-all; repeatable."""
    rd_checkpoint: str | None = None
    """rd-compare, robustness: π_RD checkpoint (default: the shipped one)."""
    estimator: Estimator = "kf"
    """rd-compare: the state fed to π_RD."""
    against: Literal["learned", "window"] = "learned"
    """rd-compare: the estimate beside the analytic residual: π_RD, or resdyn-window's regression."""
    payload: float = 6.0
    """robustness: payload mass (kg)."""
    push_force: float = 60.0
    """robustness: push force (N)."""
    push_sweep: Numbers = (40.0, 60.0, 80.0, 100.0, 120.0)
    """robustness: push magnitudes (N) of the push-magnitude sweep, each on the --variants; "" for none."""
    variants: int = 5
    """robustness: seeded variants of the push sequence (shuffled order, magnitude x U[0.8, 1.2])."""
    heldout_variants: int = 20
    """robustness: further variants (seeds from 101 on) that training's validation never runs, so that
    a checkpoint kept for its Table II validation is tested on variants it was not chosen by; 0 for none."""
    out: str | None = None
    """Output folder (default: runs/NAME)."""
    policy: str | None = None
    """π_RF checkpoint for res-all (default: the shipped one)."""
    seeds: int = 20
    """nominal: seeds per terrain."""
    duration: float = 10.0
    """Episode length (s)."""


@dataclass
class Soak:
    """Randomised episodes over every controller, estimator and terrain: crashes, NaNs, QP failures."""

    episodes: int = 1000
    """Episodes in all."""
    duration: float = 3.0
    """Seconds per episode."""
    seed: int = 5000
    """Seed of the draws."""
    jobs: int = 2
    """Processes."""
    ray: str | None = None
    """Run on Ray: local | auto | HOST:PORT."""
    out: str = "runs/soak"
    """Output folder (soak.json, rewritten after every chunk)."""


@dataclass
class Bench:
    """Speed figures, each beside a baseline measured in the same run."""

    what: tyro.conf.Positional[Literal[BENCHES]] = "control"
    """control (MPC tick, closed-loop overhead) | train (PPO throughput against bare physics) | eval
    (episodes/s on the local pool and on Ray)."""
    json: str | None = None
    """Also write the figures to this JSON file."""
    worlds: int = 100
    """control: worlds of the closed loop; train: envs."""
    seconds: float = 1.0
    """control: simulated seconds timed."""
    workers: int = 2
    """train: worker processes."""
    repeats: int = 3
    """train: interleaved rounds (bare, fast, numpy)."""
    variant: str = "res-all"
    """train: the learned controller whose training is timed (``resloco train --env.variant``)."""


@dataclass
class Eval:
    """The held-out Table I evaluation set, per controller, with paired comparisons."""

    controllers: str = "vanilla-mpc,res-dyn,res-const,res-all"
    """Comma-separated controller[:rd[:estimator]], e.g. res-all,res-all:learned:kf."""
    rd_checkpoint: str | None = None
    """π_RD checkpoint for the :learned variants (default: the shipped one)."""
    episodes: int = 200
    """Episodes per controller."""
    seed: int = 1000
    """Seed of the evaluation set (validation in training uses 2000)."""
    policy: str | None = None
    """π_RF checkpoint for res-all (default: the shipped one)."""
    out: str = "runs/eval"
    """Output folder."""
    jobs: int = 1
    """Processes (the results do not depend on it)."""
    ray: str | None = None
    """Run on Ray: local | auto | HOST:PORT."""
    cmd_ramp: float | None = None
    """Seconds over which each command ramps in (default: the training env's, 1 s)."""
    disturbances: Literal["none", "train"] = "none"
    """none (Table I only) | train (also the training env's pushes and payload positions)."""


@dataclass
class Train:
    """Train the residual footstep policy π_RF (or a learned baseline, --env.variant) with PPO."""

    out: str = "runs/train"
    """Run folder (config.json, curve, checkpoints, TensorBoard log)."""
    resume: bool = False
    """Continue the run in --out from its checkpoint, with its saved config; flags given change it."""
    preset: Literal["table1", "table3"] = "table1"
    """Randomisation ranges: table1 (the paper's Table I) | table3 (Table I with the ablation's payload
    M_p in [0.9, 1.8]M and h_env in [0, 0.2] m); applied to a fresh run's --env.ranges."""
    phase_std: float | None = None
    """--resume: reset the phase actions' noise to this (a fresh run: --ppo.phase-init-std)."""
    phase_bias: float = 0.0
    """Mean of the four phase actions: a fresh run's initial value; with --resume added to the loaded
    policy's, then --ppo.critic-warmup critic-only iterations."""
    reset_head: bool = False
    """With --resume: re-initialise the actor's output layer (near-zero residual) first."""
    freeze_hidden: bool = False
    """PPO updates only the actor's output layer and its noise."""
    init_from: str | None = None
    """Start a fresh run from this checkpoint's actor and critic (a run of the same variant, e.g. one
    trained on easier ranges): fine-tuning; the iterations, optimizer and curriculum start afresh."""
    config: Annotated[TrainConfig, NoPrefix] = field(default_factory=TrainConfig)
    """The training configuration: the run, --env.* (the training env, its controller and ranges),
    --ppo.*, --curriculum.*."""


@dataclass
class FitRd:
    """Fit π_RD (the learned residual dynamics) on a dataset collected by ``resloco train --env.dataset-dir``."""

    out: str = "runs/fit_rd"
    """Run folder."""
    resume: bool = False
    """Continue the fit in --out from its checkpoint, with its saved config; a --lr given replaces the
    saved rate."""
    config: Annotated[FitConfig, NoPrefix] = field(default_factory=FitConfig)
    """The fit's configuration."""


@dataclass
class Export:
    """Export π_RF and / or π_RD to ONNX and check parity with PyTorch."""

    policy: str | None = None
    """π_RF checkpoint (resloco train)."""
    rd: str | None = None
    """π_RD checkpoint (resloco fit-rd)."""
    out: str = "runs/export"
    """Output folder."""


COMMANDS: dict[str, type] = {"run": Run, "demo": Demo, "experiment": Experiment, "eval": Eval, "train": Train,
                             "fit-rd": FitRd, "export": Export, "bench": Bench, "soak": Soak}
"""Command name -> its arguments."""

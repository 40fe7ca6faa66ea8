"""Controllers by name: the nominal controller composed with residual modules.

This sits above ``control`` and ``residual`` and below ``learn`` and ``experiments``, which both build
controllers by name."""

from __future__ import annotations

from pathlib import Path

from resloco.control.controller import Controller, ControllerConfig
from resloco.residual.dynamics import SOURCES, AnalyticResidual
from resloco.residual.footstep import ConstantFootstepResidual, PolicyFootstepResidual
from resloco.residual.learned import LearnedResidual, ShadowResidual
from resloco.residual.variants import VARIANTS, ActionResidual
from resloco.residual.window import WindowResidual

CONTROLLERS = ("vanilla-mpc", "res-dyn", "res-all", "res-const", "resdyn-window")
"""Available now; the learned ablation variants arrive later. ``res-const`` is res-dyn with the best
constant footstep residual (``BEST_CONSTANT_PHASE``, zero footholds): the reference a trained π_RF must
beat. ``resdyn-window`` is the nominal MPC with the online sliding-window residual
(:mod:`resloco.residual.window`) instead of the filtered analytic one."""
BEST_CONSTANT_PHASE = 1.0
"""Phase action of ``res-const`` (1.6x the nominal gait rate, the largest the action allows): the best of
the constant phase actions 0, 0.25, 0.5, 0.75, 1 on the validation episodes (98 % against 96 % for 0.75;
``benchmarks/constant_phase_sweep.py``, ``results/constant_phase_sweep.md``)."""
def shipped(rel: str) -> str:
    """A shipped file: ``rel`` under the repository this package is installed from (an editable install),
    else ``rel`` relative to the working directory."""
    path = Path(__file__).resolve().parents[2] / rel
    return str(path) if path.exists() else rel


DEFAULT_POLICY = shipped("checkpoints/res_footstep/checkpoint.pt")
"""π_RF used by res-all unless another checkpoint is given."""
DEFAULT_RD = shipped("checkpoints/res_dynamics/checkpoint.pt")
"""π_RD used by ``rd="learned"`` unless another checkpoint is given."""
RD_KINDS = ("analytic", "learned", "analytic+learned", "window+analytic")
"""Residual-dynamics implementations: the filtered analytic residual (privileged: needs the true state
change and the applied forces) or π_RD (proprioception only); "analytic+learned" drives with the
analytic residual and runs π_RD beside it on the same inputs (recorded as ``f_res_shadow``);
"window+analytic" (resdyn-window only) drives with the sliding-window estimate and runs the analytic
residual beside it."""


LEARNED_BASELINES = tuple(n for n in VARIANTS if n != "res-all")
"""The paper's learned baselines (:mod:`resloco.residual.variants`): controllers that need a policy
trained with ``resloco train --env.variant NAME`` (``--policy``, or the shipped one:
:func:`default_policy`)."""


def default_policy(name: str) -> str:
    """The shipped policy checkpoint of a learned variant: res-all's π_RF, ``checkpoints/NAME/`` (with
    ``_`` for ``-``; baseline-RL's, trained on Table I) where it exists, else the last iteration of the
    variant's Table III-preset run of seed 0, ``checkpoints/learning/NAME/seed0/checkpoint.pt``."""
    if name == "res-all":
        return DEFAULT_POLICY
    own = shipped(f"checkpoints/{name.replace('-', '_')}/checkpoint.pt")
    return own if Path(own).exists() else shipped(f"checkpoints/learning/{name}/seed0/checkpoint.pt")


def available_controllers() -> tuple[str, ...]:
    """Every controller that runs here: the ones of :data:`CONTROLLERS`, and each learned baseline whose
    shipped checkpoint exists."""
    return CONTROLLERS + tuple(n for n in LEARNED_BASELINES if Path(default_policy(n)).exists())


def check_controller(name: str) -> str:
    if name not in CONTROLLERS and name not in LEARNED_BASELINES:
        raise ValueError(f"controller {name!r} is not available; allowed: {', '.join(CONTROLLERS + LEARNED_BASELINES)}")
    return name


def check_rd(kind: str, source: str = "commanded") -> None:
    if kind not in RD_KINDS:
        raise ValueError(f"residual dynamics {kind!r} is not available; allowed: {', '.join(RD_KINDS)}")
    if source not in SOURCES:
        raise ValueError(f"residual force source {source!r} is not known; allowed: {', '.join(SOURCES)}")


def make_controller(name: str, num_envs: int, cfg: ControllerConfig = ControllerConfig(), rd: str = "analytic",
                    rd_source: str = "commanded", rd_cutoff: float = 10.0, policy: str | None = None,
                    rd_checkpoint: str | None = None) -> Controller:
    """The named controller. res-all carries its π_RF as ``ctl.footstep_policy`` (the episode runner
    feeds it at 100 Hz), res-const its constant residual, a learned baseline its policy (and, for the
    dynRL variants, an :class:`ActionResidual` as ``ctl.rd``); the others have ``footstep_policy = None``.
    baseline-RL is no :class:`Controller` but an :class:`~resloco.control.end_to_end.EndToEndController`
    with the same interface, carrying its policy the same way.
    ``ctl.action_space`` says how the policy's action reaches the controller (:func:`apply_action`)."""
    check_controller(name)
    check_rd(rd, rd_source)
    if name in LEARNED_BASELINES:
        path = policy or default_policy(name)
        if not Path(path).exists():
            raise ValueError(f"controller {name!r} needs a policy: {path!r} does not exist; train one with "
                             f"`resloco train --env.variant {name}` or pass --policy")
    if name in LEARNED_BASELINES and VARIANTS[name].end_to_end:
        from resloco.control.end_to_end import EndToEndController
        from resloco.learn.estimator import EndToEndPolicy

        pol = EndToEndPolicy(path, num_envs)
        e2e = EndToEndController(num_envs, cfg, pol.e2e)  # the joint interface it was trained with
        pol.ctl = e2e
        e2e.action_space = VARIANTS[name].actions
        e2e.footstep_policy = pol
        return e2e
    ctl = Controller(num_envs, cfg)
    ctl.footstep_policy = None
    ctl.action_space = VARIANTS["res-all"].actions
    if name in LEARNED_BASELINES:  # rd is the variant's own: none, or the policy's dynamics action
        v = VARIANTS[name]
        ctl.action_space = v.actions
        ctl.footstep_policy = PolicyFootstepResidual(path, num_envs, expected=v.actions.size)
        ctl.rd = ActionResidual(num_envs) if v.rd == "action" else None
        ctl.joint_residual = v.actions.joints
        return ctl
    if name == "res-all":
        ctl.footstep_policy = PolicyFootstepResidual(policy or DEFAULT_POLICY, num_envs)
    elif name == "res-const":
        ctl.footstep_policy = ConstantFootstepResidual(num_envs, phase_action=BEST_CONSTANT_PHASE)
    if rd == "window+analytic" and name != "resdyn-window":
        raise ValueError(f"residual dynamics {rd!r} is for resdyn-window only, not {name!r}")
    if name == "resdyn-window":
        ctl.rd = WindowResidual(num_envs, ctl.mass, ctl.inertia_b, dt=cfg.dt)
        if rd == "window+analytic":
            ctl.rd = ShadowResidual(ctl.rd, AnalyticResidual(num_envs, ctl.mass, ctl.inertia_b, dt=cfg.dt,
                                                            fc=rd_cutoff, source=rd_source))
    if name in ("res-dyn", "res-all", "res-const"):
        analytic = learned = None
        if rd in ("analytic", "analytic+learned"):
            analytic = AnalyticResidual(num_envs, ctl.mass, ctl.inertia_b, dt=cfg.dt, fc=rd_cutoff, source=rd_source)
        if rd in ("learned", "analytic+learned"):
            learned = LearnedResidual(rd_checkpoint or DEFAULT_RD, num_envs, ctl, decimation=cfg.decimation)
        if analytic is not None and learned is not None:
            ctl.rd = ShadowResidual(analytic, learned)
        else:
            ctl.rd = analytic if analytic is not None else learned
    return ctl

"""The learned controllers of the paper's comparison, as action spaces over one nominal controller.

Every learned variant is a policy on π_RF's observation (113) whose action, in [−1, 1], is cut into the
parts its action space has, in this order:

- footholds (12): δp_res per leg (x, y, z in the yaw-aligned frame), times ``DP_SCALE``;
- phase (4): δΦ_res per leg, times ``DPHI_SCALE`` per control tick;
- dynamics (6): the RL dynamics residual (the idea of Chen et al.), accelerations fed to the MPC's
  residual term instead of the analytic residual: v̇ (3, world frame, times ``DYN_SCALE[:3]`` m/s²)
  and ω̇ (3, body frame, times ``DYN_SCALE[3:]`` rad/s²), held from one MPC tick to the next;
- joints (12): joint-position residuals δq (times ``JOINT_SCALE`` rad) added to the leg controller's
  targets: a joint PD term ``JOINT_KP``·δq on every leg, swing and stance;
- targets (12): baseline-RL's joint-position targets around the standing pose, tracked by joint PD
  (:mod:`resloco.control.end_to_end`); the variant has no model-based controller under it.

A part the space lacks is zero, so the zero action is the variant's nominal controller: res-dyn for
res-all, vanilla-mpc for the other residual variants, standing still for baseline-RL.
:func:`apply_action` is the one place an action reaches the controller, in training, evaluation and
deployment alike.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from resloco.residual.footstep import DP_SCALE, DPHI_SCALE, scale_action

DYN_SCALE = (5.0, 5.0, 5.0, 20.0, 20.0, 20.0)
"""Bounds of the RL dynamics residual: v̇ (m/s², world frame), then ω̇ (rad/s², body frame). The
analytic residual of a 6 kg head payload is about 4 m/s² (v̇_z) and 15 rad/s² (ω̇_y) once filtered."""
JOINT_SCALE = 0.2
"""Bound of each joint-position residual (rad)."""
JOINT_KP = 20.0
"""Stiffness (N m/rad) with which a joint-position residual moves the leg's torque target."""


@dataclass(frozen=True)
class ActionSpace:
    """Which parts a learned variant's action has (module docstring), in the order listed."""

    footholds: bool = True
    phase: bool = True
    dynamics: bool = False
    joints: bool = False
    targets: bool = False

    PARTS = (("footholds", 12), ("phase", 4), ("dynamics", 6), ("joints", 12), ("targets", 12))

    @property
    def size(self) -> int:
        return sum(n for name, n in self.PARTS if getattr(self, name))

    def slices(self) -> dict[str, slice]:
        """Where each present part sits in the action vector."""
        out, k = {}, 0
        for name, n in self.PARTS:
            if getattr(self, name):
                out[name] = slice(k, k + n)
                k += n
        return out

    def split(self, a: np.ndarray) -> dict[str, np.ndarray]:
        """The action (N, size) as its parts (absent parts zero), unscaled, each clipped to [−1, 1] but
        baseline-RL's joint targets, which its controller bounds (``EndToEndConfig.action_clip``); the
        parts keep the action's dtype."""
        a = np.asarray(a)
        if a.ndim != 2 or a.shape[1] != self.size:
            raise ValueError(f"action of shape {a.shape} does not fit this action space; expected (N, {self.size})")
        out, k = {}, 0
        for name, n in self.PARTS:
            if getattr(self, name):
                part = a[:, k:k + n]
                out[name] = part if name == "targets" else np.clip(part, -1.0, 1.0)
                k += n
            else:
                out[name] = np.zeros((a.shape[0], n), dtype=a.dtype)
        return out


@dataclass(frozen=True)
class Variant:
    """A learned controller: its action space and the residual dynamics its MPC gets (``analytic``: the
    filtered analytic residual; ``action``: the policy's dynamics part; None: none). ``end_to_end``: no
    MPC at all; the policy drives the joints (baseline-RL)."""

    actions: ActionSpace
    rd: str | None
    doc: str
    end_to_end: bool = False


VARIANTS = {
    "res-all": Variant(ActionSpace(), "analytic", "footholds and phase, the analytic residual dynamics (the paper's)"),
    "fpos-phase": Variant(ActionSpace(), None, "footholds and phase, no residual dynamics"),
    "phase": Variant(ActionSpace(footholds=False), None, "phase only (after Yang et al.), heuristic footholds"),
    "fpos-phase-dynRL": Variant(ActionSpace(dynamics=True), "action",
                                "footholds, phase and the RL dynamics residual"),
    "jpos-dynRL": Variant(ActionSpace(footholds=False, phase=False, dynamics=True, joints=True), "action",
                          "joint-position residuals and the RL dynamics residual (after Chen et al.), fixed gait"),
    "baseline-RL": Variant(ActionSpace(footholds=False, phase=False, targets=True), None,
                           "end-to-end joint targets with a concurrently trained state estimator (after Ji et al.)",
                           end_to_end=True),
}
"""The learned variants by name: π_RF's res-all and the paper's learned baselines."""


def check_variant(name: str) -> Variant:
    if name not in VARIANTS:
        raise ValueError(f"variant {name!r} is not known; allowed: {', '.join(VARIANTS)}")
    return VARIANTS[name]


class ActionResidual:
    """Residual dynamics set by a policy (the ``dynamics`` part of its action): implements the
    controller's ``ResidualDynamics`` protocol, with v̇ and ω̇ rows (6:12) and zero rates (0:6)."""

    held_between_mpc_ticks = True
    """Its value changes only when the policy sets it: the compiled leg loop need not run it."""

    def __init__(self, num_envs: int):
        self.num_envs = num_envs
        self._f = np.zeros((num_envs, 12))

    def set(self, dyn: np.ndarray) -> None:
        """dyn (N, 6) in [−1, 1]: scaled by ``DYN_SCALE`` into the v̇ and ω̇ rows."""
        self._f[:, 6:12] = np.asarray(dyn, dtype=float) * np.asarray(DYN_SCALE)

    def reset(self, mask: np.ndarray | None = None) -> None:
        self._f[slice(None) if mask is None else np.asarray(mask, dtype=bool)] = 0.0

    def observe(self, x, u_w, feet_w, state=None) -> None:  # the policy sets the value; nothing to observe
        pass

    def value(self) -> np.ndarray:
        return self._f.copy()


def apply_action(ctl, a: np.ndarray, space: ActionSpace, dp_scale=DP_SCALE, dphi_scale: float = DPHI_SCALE) -> None:
    """Hand a learned variant's action (N, space.size) to the controller: footstep residuals, the RL
    dynamics residual (``ctl.rd``, an :class:`ActionResidual`) and joint-position residuals; or
    baseline-RL's joint targets to its :class:`~resloco.control.end_to_end.EndToEndController`."""
    parts = space.split(a)
    if space.targets:
        ctl.set_joint_targets(parts["targets"])
        return
    ctl.set_footstep_residual(*scale_action(np.concatenate([parts["footholds"], parts["phase"]], axis=1),
                                            dp_scale, dphi_scale))
    if space.dynamics:
        if not isinstance(ctl.rd, ActionResidual):
            raise ValueError("a dynamics action needs the controller's residual dynamics to be an ActionResidual")
        ctl.rd.set(parts["dynamics"])
    if space.joints:
        ctl.set_joint_residual(parts["joints"] * JOINT_SCALE, JOINT_KP)

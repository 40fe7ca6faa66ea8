"""Surgery on the actor's output layer ("head"): a near-zero initial residual, and the phase actions'
mean and noise set or shifted (for a fresh run and for ``resloco train --resume --reset-head /
--phase-bias / --phase-std``)."""

from __future__ import annotations

import numpy as np
import torch


def last_linear(actor) -> torch.nn.Linear:
    """The actor's output layer."""
    return [m for m in actor.mlp.modules() if isinstance(m, torch.nn.Linear)][-1]


def small_last_layer(actor, scale: float) -> None:
    """Shrink the actor's output layer so the initial residuals are ~0: a residual policy should start
    as the nominal controller. With the default initialisation the random mean residuals alone made the
    robot fall within ~2 s even on the easiest curriculum level."""
    last = last_linear(actor)
    with torch.no_grad():
        last.weight.mul_(scale)
        last.bias.zero_()


def shift_phase_bias(actor, shift: float, phase: slice | None) -> None:
    """Add ``shift`` to the mean of the phase actions (their output-layer biases; None: nothing)."""
    if phase is None:
        return
    with torch.no_grad():
        last_linear(actor).bias[phase] += shift


def set_action_std(actor, std: float, part: slice | None) -> None:
    """Set the action noise of one part of the action, e.g. the phase actions (None: nothing)."""
    if part is None:
        return
    phase = part
    d = actor.distribution
    with torch.no_grad():
        if hasattr(d, "std_param"):
            d.std_param[phase] = std
        else:
            d.log_std_param[phase] = float(np.log(std))

"""Helpers of the batched classes, whose arrays hold one row per world."""

from __future__ import annotations

import numpy as np


def world_mask(mask: np.ndarray | None, num_envs: int) -> np.ndarray:
    """The boolean row mask of a ``reset(mask)`` call: None means every world."""
    if mask is None:
        return np.ones(num_envs, dtype=bool)
    mask = np.asarray(mask, dtype=bool)
    if mask.shape != (num_envs,):
        raise ValueError(f"reset mask has shape {mask.shape}; allowed: ({num_envs},), one entry per world")
    return mask


def zero_rows(mask: np.ndarray, *arrays: np.ndarray) -> None:
    """Set the masked rows of each array to zero (False for boolean arrays)."""
    for a in arrays:
        a[mask] = 0

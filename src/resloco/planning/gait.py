"""Gait scheduler: per-leg phase Φ ∈ [0, 1) within the current stance or swing segment.

Paper (III.C): Φ_k = Φ_{k-1} + δt / T_step (+ δΦ_res). A leg that starts in stance has Φ = 0 and
T_step = T_stance; when Φ reaches 1 it wraps to 0 and the leg switches to swing (T_step = T_swing),
and so on. The residual δΦ (one per leg, per control tick) advances or delays a leg's phase.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from resloco.batch import world_mask

GAITS = {
    # name: per-leg offsets within one stance+swing cycle (fraction of the cycle), leg order FL FR RL RR
    "trot": (0.0, 0.5, 0.5, 0.0),
    "stand": None,
}


@dataclass(frozen=True)
class GaitConfig:
    name: str = "trot"
    """Gait pattern: "trot" (diagonal pairs) or "stand" (all feet always in stance)."""
    t_stance: float = 0.3
    """Stance duration T_stance (s)."""
    t_swing: float = 0.3
    """Swing duration T_swing (s)."""
    settle_time: float = 0.3
    """After a reset all four feet stay in stance at least this long (landing from the randomised initial
    height and attitude) before the gait starts; 0 starts trotting at once."""
    settle_tilt: float = 0.05
    """Settling goes on past ``settle_time`` while |roll| or |pitch| exceeds this (rad): a robot spawned
    15° tilted starts its trot level instead of 10° tilted (Controller.step extends the hold)."""
    settle_max: float = 1.0
    """Settling ends after this long (s) regardless of the attitude."""

    def __post_init__(self):
        if self.name not in GAITS:
            raise ValueError(f"gait {self.name!r} is not known; allowed: {', '.join(GAITS)}")
        if self.settle_time < 0:
            raise ValueError(f"settle_time {self.settle_time} must be >= 0")
        if self.settle_max < self.settle_time or self.settle_tilt < 0:
            raise ValueError(f"settle_max {self.settle_max} must be >= settle_time {self.settle_time} and "
                             f"settle_tilt {self.settle_tilt} >= 0")
        if self.t_stance <= 0 or self.t_swing <= 0:
            raise ValueError(f"gait durations must be > 0, got stance={self.t_stance}, swing={self.t_swing}")


class GaitScheduler:
    """Batched phase bookkeeping. Arrays: ``phase`` (N, 4) in [0, 1) within the current segment,
    ``segment_stance`` (N, 4) whether that segment is a stance segment, ``stance`` (N, 4) the contact
    the legs should have now (all True while settling after a reset), ``hold`` (N,) settle time left."""

    def __init__(self, num_envs: int, cfg: GaitConfig = GaitConfig()):
        self.cfg = cfg
        self.num_envs = num_envs
        self.phase = np.zeros((num_envs, 4))
        self.segment_stance = np.ones((num_envs, 4), dtype=bool)
        self.stance = np.ones((num_envs, 4), dtype=bool)
        self.hold = np.zeros(num_envs)
        self.held = np.zeros(num_envs)
        """Time spent settling since the last reset (s)."""
        self.rate_residual = np.zeros((num_envs, 4))
        self.reset()

    @property
    def rate_residual(self) -> np.ndarray:
        """Extra phase rate (1/s) the residual footstep module sets (δΦ per control tick / tick period),
        shape (N, 4). It only shapes the planning quantities (:attr:`time_left`,
        :meth:`effective_duration`, the contact plan); :meth:`step` applies δΦ itself. Set it whole: the
        effective durations are computed once here, not on every 1 kHz tick."""
        return self._rate_residual

    @rate_residual.setter
    def rate_residual(self, rate: np.ndarray) -> None:
        self._rate_residual = np.array(rate, dtype=float)
        r = self._rate_residual
        t_st, t_sw = self.cfg.t_stance, self.cfg.t_swing
        self._dur_stance = 1.0 / np.maximum(1.0 / t_st + r, 0.2 / t_st)
        self._dur_swing = 1.0 / np.maximum(1.0 / t_sw + r, 0.2 / t_sw)

    def reset(self, mask: np.ndarray | None = None) -> None:
        """Put the selected envs (all if ``mask`` is None) at the start of the gait cycle."""
        mask = world_mask(mask, self.num_envs)
        rate = self.rate_residual.copy()
        rate[mask] = 0.0
        self.rate_residual = rate
        offsets = GAITS[self.cfg.name]
        if offsets is None:
            self.phase[mask] = 0.0
            self.stance[mask] = True
            return
        T = self.cfg.t_stance + self.cfg.t_swing
        c = np.asarray(offsets) * T  # time into the cycle
        st = c < self.cfg.t_stance
        ph = np.where(st, c / self.cfg.t_stance, (c - self.cfg.t_stance) / self.cfg.t_swing)
        self.phase[mask] = ph
        self.segment_stance[mask] = st
        self.hold[mask] = self.cfg.settle_time
        self.held[mask] = 0.0
        self.stance[mask] = True if self.cfg.settle_time > 0 else st

    def extend_hold(self, unsettled: np.ndarray, dt: float) -> None:
        """Keep settling one more ``dt`` where ``unsettled`` (N,) and the hold is about to end, up to
        ``settle_max`` in all."""
        ext = unsettled & (self.hold > 1e-9) & (self.hold <= dt + 1e-9) & (self.held + dt < self.cfg.settle_max)
        self.hold[ext] += dt

    @property
    def segment_duration(self) -> np.ndarray:
        """T_step of the current segment per leg. Shape: (N, 4)."""
        return np.where(self.segment_stance, self.cfg.t_stance, self.cfg.t_swing)

    def effective_duration(self, stance: bool | np.ndarray) -> np.ndarray:
        """Duration of a stance (or swing) segment at the phase rate now in force, nominal + residual:
        1 / (1/T + rate_residual), the rate kept above a fifth of the nominal one. Shape: (N, 4)."""
        return np.where(stance, self._dur_stance, self._dur_swing)

    @property
    def time_left(self) -> np.ndarray:
        """Time until the current segment ends (after any settling) at the phase rate now in force (the
        nominal one while no residual is set). Shape: (N, 4)."""
        return (1.0 - self.phase) * self.effective_duration(self.segment_stance) + self.hold[:, None]

    def step(self, dt: float, dphi: np.ndarray | None = None) -> np.ndarray:
        """Advance by ``dt`` (+ ``dphi``, shape (N, 4)). Returns the legs that switched, (N, 4) bool."""
        if GAITS[self.cfg.name] is None:
            return np.zeros((self.num_envs, 4), dtype=bool)
        settling = self.hold > 1e-9
        self.held += np.where(settling, dt, 0.0)
        self.hold = np.maximum(self.hold - dt, 0.0)
        inc = dt / self.segment_duration
        if dphi is not None:
            inc = inc + dphi
        inc = np.where(settling[:, None], 0.0, inc)  # phases wait while settling
        self.phase = np.maximum(self.phase + inc, 0.0)
        wrapped = self.phase >= 1.0 - 1e-9  # tolerance: 300 steps of 1/300 must switch on time
        if wrapped.any():
            self.phase = np.where(wrapped, np.clip(self.phase - 1.0, 0.0, 0.999), self.phase)
            self.segment_stance = np.where(wrapped, ~self.segment_stance, self.segment_stance)
        stance = self.segment_stance | (self.hold > 1e-9)[:, None]
        switched = stance != self.stance
        self.stance = stance
        return switched

    def contact_plan(self, horizon: int, dt: float) -> np.ndarray:
        """Planned contact at t + k·dt for k = 0 … horizon-1 (nominal phase rate; a segment that ends
        inside the horizon is followed by the other one, so horizon·dt must be shorter than a segment).
        Shape: (N, horizon, 4) bool."""
        if GAITS[self.cfg.name] is None:
            return np.ones((self.num_envs, horizon, 4), dtype=bool)
        t = np.arange(horizon)[None, :, None] * dt  # (1, H, 1)
        seg = self.segment_stance[:, None, :]
        # one switch at most: the horizon (0.1 s) is shorter than any segment (0.3 s)
        flip = t >= self.time_left[:, None, :] - 1e-9
        settling = t < self.hold[:, None, None] - 1e-9
        return settling | np.where(flip, ~seg, seg)

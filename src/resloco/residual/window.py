"""Online residual dynamics over a sliding window (the paper's ``resdyn-window`` baseline, after Sun et
al., RA-L 2021): no offline learning, a regularised least-squares fit of the model discrepancy to the
recent states and inputs, refitted at every MPC tick.

The discrepancy samples are the analytic residual's (``AnalyticResidual.raw``: measured state change
minus the nominal SRBM), averaged over ``sample_period`` (10 raw 1 kHz samples per regression sample).
The last ``window`` seconds of (features, discrepancy) pairs are kept; at each MPC tick

    θ = argmin Σ_k ‖y_k − θᵀφ_k‖² + n·λ‖θ_feat‖²  (the bias unpenalised),     f̂ = θᵀφ_now,

per env and per residual row. Features φ (12, :func:`features`): a bias, roll and pitch (/0.1 rad), the
trunk velocity in the yaw-aligned frame (/0.5 m/s), the body rate (/1 rad/s), and the total commanded
ground force in the yaw-aligned frame (/ m·g). The translational rows (ṗ, v̇) use all features; the
rotational rows (Euler rates, ω̇) use the bias only, i.e. the window mean: their discrepancy is mostly
the legs' gait-periodic swing reaction, which a state feedback would pass on to the MPC (the analytic
residual filters these rows at 3 Hz for the same reason).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from resloco.batch import world_mask, zero_rows
from resloco.geometry import GRAVITY
from resloco.residual.dynamics import AnalyticResidual

NUM_FEATURES = 12
TRANSLATIONAL = np.r_[0:3, 6:9]
ROTATIONAL = np.r_[3:6, 9:12]


@dataclass(frozen=True)
class WindowConfig:
    """The sliding-window regression of the residual: a ridge fit of the discrepancy on SRBM features over
    the last ``window`` seconds, refitted at every MPC tick."""

    window: float = 0.5
    """Length of the regression window (s): the fit uses the last window / sample_period samples, so an
    old disturbance leaves the estimate after this long."""
    sample_period: float = 0.01
    """The 1 kHz discrepancy is averaged over this long into one regression sample (s)."""
    ridge: float = 0.1
    """λ on the feature weights (features are scaled to about unit size; the bias is not penalised), which
    keeps the fit defined while the features barely vary (standing still)."""
    clip: float = 50.0
    """Bound on each component of the estimate (the analytic residual's units: m/s², rad/s²)."""

    def __post_init__(self):
        for name in ("window", "sample_period"):
            if not getattr(self, name) > 0:
                raise ValueError(f"WindowConfig.{name}={getattr(self, name)!r} is invalid; allowed: > 0")
        if self.window < self.sample_period:
            raise ValueError(f"WindowConfig.window={self.window!r} is shorter than sample_period="
                             f"{self.sample_period!r}")
        if not (self.ridge > 0 and self.clip > 0):
            raise ValueError(f"WindowConfig ridge={self.ridge!r}, clip={self.clip!r} are invalid; allowed: ridge > 0, "
                             "clip > 0")


def features(x: np.ndarray, u_w: np.ndarray, mass: float) -> np.ndarray:
    """φ (N, NUM_FEATURES) of SRBM states x (N, 12) and ground forces u_w (N, 4, 3), world frame."""
    yaw = x[:, 5]
    c, s = np.cos(yaw), np.sin(yaw)

    def h(v):  # world -> yaw-aligned
        return np.c_[c * v[:, 0] + s * v[:, 1], -s * v[:, 0] + c * v[:, 1], v[:, 2]]

    f = u_w.sum(axis=1)
    return np.concatenate([np.ones((x.shape[0], 1)), x[:, 3:5] / 0.1, h(x[:, 6:9]) / 0.5, x[:, 9:12],
                           h(f) / (mass * GRAVITY)], axis=1)


def ridge_fit(phi: np.ndarray, y: np.ndarray, count: np.ndarray, ridge: float) -> np.ndarray:
    """θ (N, F, D) minimising Σ_k ‖y_k − θᵀφ_k‖² + n·λ‖θ_feat‖² over the first ``count`` samples of each
    env, the bias (feature 0, a column of ones) unpenalised: ridge regression on the centred features,
    the bias then fitted to the means. phi (N, W, F), y (N, W, D), count (N,)."""
    N, W, F = phi.shape
    valid = (np.arange(W)[None, :] < count[:, None]).astype(float)[..., None]  # (N, W, 1)
    n = np.maximum(count, 1)[:, None].astype(float)
    mp = (phi * valid).sum(axis=1) / n  # (N, F)
    my = (y * valid).sum(axis=1) / n  # (N, D)
    pc = (phi[:, :, 1:] - mp[:, None, 1:]) * valid
    yc = (y - my[:, None]) * valid
    A = np.einsum("nwf,nwg->nfg", pc, pc) / n[..., None] + ridge * np.eye(F - 1)[None]
    b = np.einsum("nwf,nwd->nfd", pc, yc) / n[..., None]
    th = np.linalg.solve(A, b)  # (N, F-1, D)
    bias = my - np.einsum("nf,nfd->nd", mp[:, 1:], th)
    return np.concatenate([bias[:, None], th], axis=1)


class WindowResidual:
    """Implements the controller's ``ResidualDynamics`` protocol (``observe`` at 1 kHz, ``value`` at the
    MPC ticks)."""

    def __init__(self, num_envs: int, mass: float, inertia_b: np.ndarray, dt: float = 0.001,
                 cfg: WindowConfig = WindowConfig()):
        self.cfg, self.num_envs, self.mass = cfg, num_envs, mass
        self.discrepancy = AnalyticResidual(num_envs, mass, inertia_b, dt=dt)
        self.block = max(1, int(round(cfg.sample_period / dt)))
        self.size = max(1, int(round(cfg.window / cfg.sample_period)))
        self.phi = np.zeros((num_envs, self.size, NUM_FEATURES))
        self.y = np.zeros((num_envs, self.size, 12))
        self.count = np.zeros(num_envs, dtype=int)
        self._head = 0
        self._acc_phi = np.zeros((num_envs, NUM_FEATURES))
        self._acc_y = np.zeros((num_envs, 12))
        self._n_acc = np.zeros(num_envs, dtype=int)
        self._phi_prev = np.zeros((num_envs, NUM_FEATURES))
        self._phi_now = np.zeros((num_envs, NUM_FEATURES))
        self._valid = np.zeros(num_envs, dtype=bool)

    def reset(self, mask: np.ndarray | None = None) -> None:
        mask = world_mask(mask, self.num_envs)
        self.discrepancy.reset(mask)
        zero_rows(mask, self.phi, self.y, self.count, self._acc_phi, self._acc_y, self._n_acc, self._valid)

    def observe(self, x: np.ndarray, u_w: np.ndarray, feet_w: np.ndarray, state=None) -> None:
        """The discrepancy of the step that ended at x, paired with the features at its start."""
        self.discrepancy.observe(x, u_w, feet_w, state)
        ok = self._valid.copy()
        self._acc_phi[ok] += self._phi_prev[ok]
        self._acc_y[ok] += self.discrepancy.raw[ok]
        self._n_acc[ok] += 1
        self._phi_prev = features(x, u_w, self.mass)
        self._phi_now = self._phi_prev
        self._valid[:] = True
        full = self._n_acc >= self.block
        if full.any():  # one regression sample per env whose block is complete, into its ring slot
            i = np.flatnonzero(full)
            slot = self.count[i] % self.size
            self.phi[i, slot] = self._acc_phi[i] / self._n_acc[i, None]
            self.y[i, slot] = self._acc_y[i] / self._n_acc[i, None]
            self.count[i] += 1
            self._acc_phi[i] = 0.0
            self._acc_y[i] = 0.0
            self._n_acc[i] = 0

    def value(self) -> np.ndarray:
        """f̂ (N, 12) from the window's fit at the current features; 0 before the first sample."""
        c = self.cfg
        n = np.minimum(self.count, self.size)
        theta = ridge_fit(self.phi, self.y, n, c.ridge)
        out = np.einsum("nf,nfd->nd", self._phi_now, theta)
        mean = self.y.sum(axis=1) / np.maximum(n, 1)[:, None]
        out[:, ROTATIONAL] = mean[:, ROTATIONAL]
        out[n == 0] = 0.0
        return np.clip(out, -c.clip, c.clip)

"""Analytic residual dynamics, low-pass filtered (paper III.D, eqs. resdyn-analytic and res-dyn).

At every 1 kHz step the discrepancy between the measured state change and the nominal SRBM is

    f_res,k−1 = (x_k − x_{k−1}) / δt − f_n(x_{k−1}, u_{k−1})        ∈ R¹²

and a first-order IIR low-pass keeps its slowly varying part (payloads, pushes held for a while, model
errors), rejecting impacts and leg-swing reactions:
    f̂_k = a f̂_{k−1} + (1 − a) f_res,k−1,      a = exp(−2π F_c / F_s),  F_c = 10 Hz, F_s = 1 kHz.

The MPC takes the latest f̂ as its constant residual term over the horizon.

Which u: ``source="commanded"`` uses the forces the MPC commanded for the stance legs (what the
controller believes it applied); ``source="measured"`` uses the foot contact forces the simulator
reports (the runner fills :attr:`AnalyticResidual.measured_forces` before each step). With commanded
forces the residual also absorbs force-tracking errors (torque limits, a stance foot that has not yet
touched down), which is exactly what the MPC, whose decision variables are commanded forces, has to
compensate; the README (section "Residual dynamics") has the comparison.
"""

from __future__ import annotations

import numpy as np

from resloco.batch import world_mask
from resloco.control.srbd import nominal_derivative

SOURCES = ("commanded", "measured")
ANGULAR_CUTOFF = 3.0
"""Cutoff (Hz) of the rotational components (Euler-rate and ω̇ rows). The paper filters all twelve at
F_c = 10 Hz. In our MuJoCo Go1 the legs are 60 % of the mass and the single rigid body explains little of
the trunk's angular acceleration (correlation 0.2-0.4 between ω̇ and I⁻¹τ while trotting): the ω̇ residual
is a gait-periodic 14 rad/s² (RMS) leg-swing reaction that a 10 Hz filter passes, and feeding it back
made res-dyn fall in 72 % of clean combined-command episodes that vanilla-mpc walks. At 3 Hz it walks
all of them and still holds the 6 kg head payload (docs/design.md, "Residual dynamics: 3 Hz"). ``None`` uses F_c."""


def iir_coefficient(fc: float, fs: float) -> float:
    """a = exp(−2π F_c / F_s)."""
    if fc <= 0 or fs <= 0:
        raise ValueError(f"filter needs F_c > 0 and F_s > 0, got F_c={fc}, F_s={fs}")
    return float(np.exp(-2.0 * np.pi * fc / fs))


class LowPass:
    """Batched first-order IIR low-pass. State shape: (N, dim). ``fc`` may be one cutoff or one per
    component."""

    def __init__(self, num_envs: int, dim: int, fc=10.0, fs: float = 1000.0):
        fcs = np.broadcast_to(np.asarray(fc, dtype=float), (dim,))
        self.a = np.array([iir_coefficient(float(f), fs) for f in fcs])
        self.y = np.zeros((num_envs, dim))

    def reset(self, mask: np.ndarray | None = None, value: float = 0.0) -> None:
        if mask is None:
            self.y[:] = value
        else:
            self.y[mask] = value

    def __call__(self, x: np.ndarray) -> np.ndarray:
        self.y = self.a * self.y + (1.0 - self.a) * x
        return self.y


class AnalyticResidual:
    """The analytic, filtered residual; implements the controller's ``ResidualDynamics`` protocol."""

    compiled_leg_loop = True
    """The compiled leg loop (:mod:`resloco.control.fused`) carries this residual's per-world form (with
    commanded forces), held equal to it by ``tests/test_fused.py``; subclasses do not inherit it."""

    def __init__(self, num_envs: int, mass: float, inertia_b: np.ndarray, dt: float = 0.001,
                 fc: float = 10.0, source: str = "commanded", clip: float = 200.0,
                 fc_angular: float | None = ANGULAR_CUTOFF):
        if source not in SOURCES:
            raise ValueError(f"residual force source {source!r} is not known; allowed: {', '.join(SOURCES)}")
        self.num_envs, self.mass, self.inertia_b, self.dt = num_envs, mass, inertia_b, dt
        self._inertia_inv = np.linalg.inv(inertia_b)
        self.source = source
        self.clip = clip
        fa = fc if fc_angular is None else fc_angular
        self.fc = np.array([fc] * 3 + [fa] * 3 + [fc] * 3 + [fa] * 3)
        self.filter = LowPass(num_envs, 12, fc=self.fc, fs=1.0 / dt)
        self.raw = np.zeros((num_envs, 12))
        self.measured_forces: np.ndarray | None = None
        self._x_prev = np.zeros((num_envs, 12))
        self._u_prev = np.zeros((num_envs, 4, 3))
        self._feet_prev = np.zeros((num_envs, 4, 3))
        self._valid = np.zeros(num_envs, dtype=bool)

    def reset(self, mask: np.ndarray | None = None) -> None:
        mask = world_mask(mask, self.num_envs)
        self.filter.reset(mask)
        self.raw[mask] = 0.0
        self._valid[mask] = False

    def observe(self, x: np.ndarray, u_w: np.ndarray, feet_w: np.ndarray, state=None) -> None:
        """x (N, 12) current SRBM state; u_w (N, 4, 3) the commanded stance forces applied since the
        previous call; feet_w (N, 4, 3) the contact points."""
        if self.source == "measured":
            if self.measured_forces is None:
                raise RuntimeError("source='measured' needs measured_forces set before each observe()")
            u_w = self.measured_forces
        dx = (x - self._x_prev) / self.dt
        dx[:, 3:6] = _wrap(x[:, 3:6] - self._x_prev[:, 3:6]) / self.dt
        f_n = nominal_derivative(self._x_prev, self._u_prev, self._feet_prev, self.mass, self.inertia_b,
                                 self._inertia_inv)
        raw = np.clip(dx - f_n, -self.clip, self.clip)
        raw[~self._valid] = 0.0
        self.raw = raw
        self.filter(raw)
        self._x_prev = x.copy()
        self._u_prev = np.array(u_w, copy=True)
        self._feet_prev = feet_w.copy()
        self._valid[:] = True

    def value(self) -> np.ndarray:
        """The filtered residual f̂ (N, 12)."""
        return self.filter.y.copy()


def _wrap(a: np.ndarray) -> np.ndarray:
    return (a + np.pi) % (2.0 * np.pi) - np.pi

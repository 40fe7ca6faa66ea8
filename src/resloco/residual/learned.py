"""The learned residual dynamics π_RD (paper III.D): the filtered analytic residual f̂ predicted from
proprioception only, so the deployed controller needs no privileged state.

Input: a history of h + 1 frames of o_RD at the 100 Hz control rate, newest first,

    o_RD,k = [φ (3, rad), ω_b (3, rad/s), θ (12, rad), θ̇ (12, rad/s), τ (12, N m), a_b (3, m/s²),
              f̂_{k−1} (12)] ∈ R⁵⁷,

where f̂_{k−1} is the module's own previous output at deployment (the analytic label while collecting) and
a_b the IMU's accelerometer (specific force, trunk frame) low-passed at ``ACC_CUTOFF`` = 10 Hz at 1 kHz, the
label's own filter. The accelerometer is our addition to the paper's o_RD ∈ R⁵⁴: without it the linear
rows of f̂ (an acceleration) are only inferable from joint torques and their history, and the closed-loop
held-out R² of v̇ stayed at 0.72-0.75 (docs/design.md).
Output: f̂_k ∈ R¹² in the units of the SRBM state derivative [ṗ, φ̇, v̇ (m/s²), ω̇ (rad/s²)]. The network is
the π_RF shape ([256, 128] LeakyReLU); input and output standardisation are buffers of the module, so the
exported ONNX graph takes raw units.
"""

from __future__ import annotations

import numpy as np

from resloco.batch import world_mask
from resloco.checkpoints import load_checkpoint
from resloco.residual.dynamics import LowPass

OBS_RD_DIM = 57
F_DIM = 12
F_SLOT = slice(OBS_RD_DIM - F_DIM, OBS_RD_DIM)
"""Where f̂_{k−1} sits inside one o_RD frame."""
ACC_SLOT = slice(OBS_RD_DIM - F_DIM - 3, OBS_RD_DIM - F_DIM)
"""Where the filtered accelerometer sits inside one o_RD frame."""
ACC_CUTOFF = 10.0
"""Cutoff (Hz) of the accelerometer's first-order low-pass, run at 1 kHz (the label's linear rows' filter)."""


class AccelerometerFilter:
    """The accelerometer as o_RD takes it: the specific force (trunk frame, m/s²) through the IIR of
    :class:`~resloco.residual.dynamics.LowPass` at ``ACC_CUTOFF``, updated at every 1 kHz reading. Shape
    (N, 3). Whoever produces the state (the training env, the evaluation's estimator) owns one, so the
    collection and the deployment filter identically."""

    def __init__(self, num_envs: int, dt: float = 0.001):
        self.lp = LowPass(num_envs, 3, fc=ACC_CUTOFF, fs=1.0 / dt)

    @property
    def y(self) -> np.ndarray:
        return self.lp.y

    def reset(self, acc_b: np.ndarray, mask: np.ndarray | None = None) -> None:
        """Start from the current reading (no transient from zero)."""
        if mask is None:
            self.lp.y = np.array(acc_b, dtype=float, copy=True)
        else:
            self.lp.y[mask] = acc_b[mask]

    def update(self, acc_b: np.ndarray) -> np.ndarray:
        return self.lp(acc_b)


def build_frame(state, tau: np.ndarray, f_prev: np.ndarray) -> np.ndarray:
    """o_RD (N, 57) from a RobotState (estimated or true) carrying the filtered accelerometer ``acc_b``,
    the last joint torques and f̂_{k−1}."""
    if getattr(state, "acc_b", None) is None:
        raise ValueError("o_RD needs the filtered accelerometer: RobotState.acc_b is None "
                         "(the state's producer must run an AccelerometerFilter)")
    return np.concatenate([state.rpy, state.omega_b, state.q, state.qd, tau, state.acc_b, f_prev], axis=1)


def make_net(history: int, hidden_dims=(256, 128)):
    """π_RD as a torch module mapping raw (N, (h+1)·54) to raw f̂ (N, 12)."""
    import torch

    class RDNet(torch.nn.Module):
        def __init__(self):
            super().__init__()
            n_in = (history + 1) * OBS_RD_DIM
            layers, dims = [], [n_in, *hidden_dims]
            for i in range(len(hidden_dims)):
                layers += [torch.nn.Linear(dims[i], dims[i + 1]), torch.nn.LeakyReLU()]
            layers.append(torch.nn.Linear(dims[-1], F_DIM))
            self.mlp = torch.nn.Sequential(*layers)
            self.register_buffer("in_mean", torch.zeros(n_in))
            self.register_buffer("in_std", torch.ones(n_in))
            self.register_buffer("out_mean", torch.zeros(F_DIM))
            self.register_buffer("out_std", torch.ones(F_DIM))
            self.history = history

        def normalized(self, x):
            return self.mlp((x - self.in_mean) / self.in_std)

        def forward(self, x):
            return self.normalized(x) * self.out_std + self.out_mean

    return RDNet()


def load_net(path: str):
    """(net, meta) from a ``resloco fit-rd`` checkpoint."""

    ck = load_checkpoint(path, "residual-dynamics checkpoint", ("state_dict", "history", "hidden_dims"),
                         "train one with `resloco fit-rd`", kind="pi_rd")
    width = int(ck.get("obs_rd_dim", ck["state_dict"]["in_mean"].numel() // (int(ck["history"]) + 1)))
    if width != OBS_RD_DIM:
        raise ValueError(f"residual-dynamics checkpoint {path!r} takes {width}-wide o_RD frames; this version "
                         f"needs {OBS_RD_DIM} (the accelerometer was added): refit it with `resloco fit-rd`")
    net = make_net(int(ck["history"]), tuple(ck["hidden_dims"]))
    net.load_state_dict(ck["state_dict"])
    net.eval()
    return net, ck


class LearnedResidual:
    """π_RD behind the controller's ``ResidualDynamics`` protocol. ``observe`` is called at 1 kHz; every
    ``decimation``-th call (the MPC ticks) it appends an o_RD frame built from the controller's state
    estimate and last torques and evaluates the network; ``value`` returns the latest prediction."""

    needs_accelerometer = True
    """The states it observes must carry ``acc_b`` (see :class:`AccelerometerFilter`)."""

    def __init__(self, checkpoint: str, num_envs: int, controller, decimation: int = 10):
        import torch

        self.net, meta = load_net(checkpoint)
        self.h = int(meta["history"])
        self.feedback = bool(meta.get("feedback", True))
        """Whether the network takes its own previous output (``resloco fit-rd --no-feedback`` zeroes it)."""
        self.num_envs, self.ctl, self.decimation = num_envs, controller, decimation
        self.hist = np.zeros((num_envs, self.h + 1, OBS_RD_DIM))
        self.f = np.zeros((num_envs, F_DIM))
        self._count = np.zeros(num_envs, dtype=np.int64)
        self._fresh = np.ones(num_envs, dtype=bool)
        self._torch = torch

    def reset(self, mask: np.ndarray | None = None) -> None:
        mask = world_mask(mask, self.num_envs)
        self.f[mask] = 0.0
        self._count[mask] = 0
        self._fresh[mask] = True

    def observe(self, x, u_w, feet_w, state) -> None:
        due = self._count % self.decimation == 0
        self._count += 1
        if not due.any():
            return
        tau = getattr(self.ctl, "last_tau", None)
        tau = np.zeros((self.num_envs, 12)) if tau is None else tau
        frame = build_frame(state, tau, self.f if self.feedback else np.zeros_like(self.f))
        hist = np.concatenate([frame[:, None], self.hist[:, :-1]], axis=1)
        fresh = self._fresh & due
        hist[fresh] = frame[fresh, None, :]  # an episode's first frame fills the whole history
        self.hist[due] = hist[due]
        self._fresh[due] = False
        with self._torch.inference_mode():
            inp = self._torch.from_numpy(self.hist[due].reshape(int(due.sum()), -1).astype(np.float32))
            self.f[due] = self.net(inp).numpy().astype(float)

    def value(self) -> np.ndarray:
        return self.f.copy()


class ShadowResidual:
    """Drives the controller with ``primary`` while ``shadow`` sees the same inputs; ``shadow_value`` is
    the shadow's output (used to compare π_RD with the analytic residual on the same run)."""

    def __init__(self, primary, shadow):
        self.primary, self.shadow = primary, shadow
        self.needs_accelerometer = any(getattr(m, "needs_accelerometer", False) for m in (primary, shadow))

    def reset(self, mask=None) -> None:
        self.primary.reset(mask)
        self.shadow.reset(mask)

    def observe(self, x, u_w, feet_w, state) -> None:
        self.primary.observe(x, u_w, feet_w, state)
        self.shadow.observe(x, u_w, feet_w, state)

    def value(self):
        return self.primary.value()

    def shadow_value(self):
        return self.shadow.value()

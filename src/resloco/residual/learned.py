"""The learned residual dynamics π_RD (paper III.D): the filtered analytic residual f̂ predicted from
proprioception only, so the deployed controller needs no privileged state.

Input: a history of h + 1 frames of o_RD at the 100 Hz control rate, newest first,

    o_RD,k = [φ (3, rad), ω_b (3, rad/s), θ (12, rad), θ̇ (12, rad/s), τ (12, N m), f̂_{k−1} (12)] ∈ R⁵⁴,

where f̂_{k−1} is the module's own previous output at deployment (the analytic label while collecting).
Output: f̂_k ∈ R¹² in the units of the SRBM state derivative [ṗ, φ̇, v̇ (m/s²), ω̇ (rad/s²)]. The network is
the π_RF shape ([256, 128] LeakyReLU); input and output standardisation are buffers of the module, so the
exported ONNX graph takes raw units.
"""

from __future__ import annotations

import os

import numpy as np

OBS_RD_DIM = 54
F_DIM = 12
F_SLOT = slice(OBS_RD_DIM - F_DIM, OBS_RD_DIM)
"""Where f̂_{k−1} sits inside one o_RD frame."""


def build_frame(state, tau: np.ndarray, f_prev: np.ndarray) -> np.ndarray:
    """o_RD (N, 54) from a RobotState (estimated or true), the last joint torques and f̂_{k−1}."""
    return np.concatenate([state.rpy, state.omega_b, state.q, state.qd, tau, f_prev], axis=1)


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
    import torch

    if not os.path.exists(path):
        raise ValueError(f"residual-dynamics checkpoint {path!r} does not exist; train one with `resloco fit-rd`")
    ck = torch.load(path, weights_only=False, map_location="cpu")
    net = make_net(int(ck["history"]), tuple(ck["hidden_dims"]))
    net.load_state_dict(ck["state_dict"])
    net.eval()
    return net, ck


class LearnedResidual:
    """π_RD behind the controller's ``ResidualDynamics`` protocol. ``observe`` is called at 1 kHz; every
    ``decimation``-th call (the MPC ticks) it appends an o_RD frame built from the controller's state
    estimate and last torques and evaluates the network; ``value`` returns the latest prediction."""

    def __init__(self, checkpoint: str, num_envs: int, controller, decimation: int = 10):
        import torch

        self.net, meta = load_net(checkpoint)
        self.h = int(meta["history"])
        self.num_envs, self.ctl, self.decimation = num_envs, controller, decimation
        self.hist = np.zeros((num_envs, self.h + 1, OBS_RD_DIM))
        self.f = np.zeros((num_envs, F_DIM))
        self._count = np.zeros(num_envs, dtype=np.int64)
        self._fresh = np.ones(num_envs, dtype=bool)
        self._torch = torch

    def reset(self, mask: np.ndarray | None = None) -> None:
        mask = np.ones(self.num_envs, dtype=bool) if mask is None else np.asarray(mask, dtype=bool)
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
        frame = build_frame(state, tau, self.f)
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

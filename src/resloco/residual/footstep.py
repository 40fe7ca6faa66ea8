"""The residual footstep module π_RF: its observation (shared by training and deployment) and a
checkpoint-backed policy that sets the controller's foothold and phase residuals at 100 Hz.

Observation (113), as the paper lists it: command (3), roll/pitch (yaw zeroed: heading carries no information)
(3), body rate (3), joint positions and velocities at k, k−1, k−2 (72), heuristic footholds in the
yaw-aligned frame relative to the trunk (12), phases (4), planned contact flags (4), joint torques (12).
Action (16) in [−1, 1]: δp_res = a[0:12]·dp_scale (yaw-aligned frame), δΦ_res = a[12:16]·dphi_scale.
"""

from __future__ import annotations

import numpy as np

from resloco.checkpoints import load_checkpoint, stamp
from resloco.planning.footstep import yaw_rotation

NUM_OBS = 113
NUM_ACTIONS = 16
DP_SCALE = (0.10, 0.10, 0.03)
"""Foothold residual bound per axis (m), yaw-aligned frame."""
DPHI_SCALE = 0.02
"""Phase residual bound per control tick."""


class ObservationBuilder:
    """Keeps the joint history and assembles the 113-d observation. Batched over N envs."""

    def __init__(self, num_envs: int):
        self.q_hist = np.zeros((num_envs, 3, 24))

    def reset(self, q: np.ndarray, qd: np.ndarray, mask: np.ndarray | None = None) -> None:
        mask = slice(None) if mask is None else mask
        self.q_hist[mask] = np.c_[q, qd][mask, None, :]

    def push(self, q: np.ndarray, qd: np.ndarray) -> None:
        """Record the joint state of a new control tick (call once per tick, before :meth:`build`)."""
        self.q_hist = np.concatenate([np.c_[q, qd][:, None], self.q_hist[:, :2]], axis=1)

    def build(self, cmd: np.ndarray, state, ctl, tau: np.ndarray) -> np.ndarray:
        """cmd (N, 3); state: RobotState; ctl: the Controller (footholds, gait); tau (N, 12)."""
        N = cmd.shape[0]
        Rz = yaw_rotation(state.rpy[:, 2])
        rel = np.matmul(ctl.heuristic_w - state.p_w[:, None, :], Rz)  # Rzᵀ·(p − p_base) per leg
        return np.concatenate([
            cmd, state.rpy * np.array([1.0, 1.0, 0.0]), state.omega_b, self.q_hist.reshape(N, 72),
            rel.reshape(N, 12), ctl.gait.phase, ctl.gait.stance.astype(float), tau,
        ], axis=1).astype(np.float32)


def scale_action(a: np.ndarray, dp_scale=DP_SCALE, dphi_scale: float = DPHI_SCALE):
    """Clip to [−1, 1] and scale: returns (δp (N, 4, 3), δΦ (N, 4))."""
    a = np.clip(a, -1.0, 1.0)
    return a[:, :12].reshape(-1, 4, 3) * np.asarray(dp_scale), a[:, 12:16] * dphi_scale


class PolicyFootstepResidual:
    """π_RF (or another learned variant's policy) from a ``resloco train`` checkpoint (rsl_rl actor:
    empirical normaliser + MLP, deterministic). ``num_actions``: the size of its output, ``expected``
    the size the caller's action space needs (a mismatch is a one-line error naming the file)."""

    def __init__(self, checkpoint: str, num_envs: int, hidden_dims=(256, 128), expected: int = NUM_ACTIONS):
        import torch

        sd = load_checkpoint(checkpoint, "policy checkpoint", ("actor_state_dict",),
                             "train one with `resloco train`", kind="pi_rf")["actor_state_dict"]
        layers, dims = [], [NUM_OBS, *hidden_dims]
        for i in range(len(hidden_dims)):
            layers += [torch.nn.Linear(dims[i], dims[i + 1]), torch.nn.LeakyReLU()]
        w_out = sd.get(f"mlp.{2 * len(hidden_dims)}.weight")
        self.num_actions = int(w_out.shape[0]) if w_out is not None else -1
        if self.num_actions != expected:
            raise ValueError(f"policy checkpoint {checkpoint!r} has {self.num_actions} actions; this controller "
                             f"needs {expected}")
        layers.append(torch.nn.Linear(dims[-1], self.num_actions))
        self.mlp = torch.nn.Sequential(*layers)
        self.mlp.load_state_dict({k[len("mlp."):]: v for k, v in sd.items() if k.startswith("mlp.")})
        self.mean = sd["obs_normalizer._mean"].reshape(-1).numpy()
        self.std = sd["obs_normalizer._std"].reshape(-1).numpy()
        self.mlp.eval()
        self.obs = ObservationBuilder(num_envs)
        self._torch = torch

    def action(self, obs: np.ndarray) -> np.ndarray:
        x = (obs - self.mean) / (self.std + 1e-2)
        with self._torch.inference_mode():
            return self.mlp(self._torch.from_numpy(x.astype(np.float32))).numpy()


class ConstantFootstepResidual:
    """A footstep residual that is the same action for every leg, state and tick: foothold actions
    ``foothold_action`` (x, y, z) and phase action ``phase_action``, in [−1, 1] before scaling. Has the
    interface of :class:`PolicyFootstepResidual` (``obs``, ``action``)."""

    def __init__(self, num_envs: int, phase_action: float = 0.0, foothold_action=(0.0, 0.0, 0.0)):
        for v in (phase_action, *foothold_action):
            if not -1.0 <= v <= 1.0:
                raise ValueError(f"constant action {v} is out of range; allowed: -1 to 1")
        self.obs = ObservationBuilder(num_envs)
        self._a = np.r_[np.tile(np.asarray(foothold_action, dtype=np.float32), 4),
                        np.full(4, phase_action, dtype=np.float32)]

    def action(self, obs: np.ndarray) -> np.ndarray:
        return np.broadcast_to(self._a, (obs.shape[0], NUM_ACTIONS)).copy()


def write_constant_policy(path: str, phase_action: float = 0.0, foothold_action=(0.0, 0.0, 0.0),
                          hidden_dims=(256, 128)) -> str:
    """Write a π_RF checkpoint whose action is constant (the same for every leg and state): foothold
    actions ``foothold_action`` (x, y, z) and phase action ``phase_action``, both in [−1, 1] before
    scaling. A probe of what a fixed residual does (``benchmarks/speed_probe.py``), loadable wherever a
    trained checkpoint is (``--policy``)."""
    import torch

    for v in (phase_action, *foothold_action):
        if not -1.0 <= v <= 1.0:
            raise ValueError(f"constant action {v} is out of range; allowed: -1 to 1")
    sd = {"obs_normalizer._mean": torch.zeros(1, NUM_OBS), "obs_normalizer._std": torch.ones(1, NUM_OBS)}
    dims = [NUM_OBS, *hidden_dims, NUM_ACTIONS]
    for i in range(len(dims) - 1):
        sd[f"mlp.{2 * i}.weight"] = torch.zeros(dims[i + 1], dims[i])
        sd[f"mlp.{2 * i}.bias"] = torch.zeros(dims[i + 1])
    last = f"mlp.{2 * (len(dims) - 2)}.bias"
    sd[last][:12] = torch.tensor(list(foothold_action) * 4, dtype=torch.float32)
    sd[last][12:16] = phase_action

    torch.save({"actor_state_dict": sd, "infos": {"resloco": stamp("pi_rf")}}, path)
    return path

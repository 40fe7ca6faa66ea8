"""`resloco export`: both learned modules as ONNX graphs that take raw sensor units (normalisation inside),
and a loader that runs them back with onnxruntime. The interface is documented in docs/deployment.md.

- ``pi_rf.onnx``: input ``obs`` (N, 113) float32, the π_RF observation; outputs ``dp_res`` (N, 12) m, the
  foothold residuals (leg-major FL, FR, RL, RR; x, y, z in the yaw-aligned frame) and ``dphi_res`` (N, 4),
  the phase residuals added at the next MPC tick. Bounds and scaling are inside the graph.
- ``pi_rd.onnx``: input ``o_rd`` (N, (h + 1)·57) float32, the o_RD frames newest first; output ``f_res``
  (N, 12), the residual of the SRBM state derivative fed to the MPC.
"""

from __future__ import annotations

import os
import warnings

import numpy as np

from resloco.files import atomic_write
from resloco.residual.footstep import DP_SCALE, DPHI_SCALE, NUM_OBS, PolicyFootstepResidual, scale_action
from resloco.residual.learned import OBS_RD_DIM, load_net


def _rf_module(policy: PolicyFootstepResidual, dp_scale=DP_SCALE, dphi_scale: float = DPHI_SCALE):
    import torch

    class RF(torch.nn.Module):
        def __init__(self):
            super().__init__()
            self.mlp = policy.mlp
            self.register_buffer("mean", torch.from_numpy(policy.mean.astype(np.float32)))
            self.register_buffer("den", torch.from_numpy((policy.std + 1e-2).astype(np.float32)))
            self.register_buffer("dp_scale", torch.tensor(list(dp_scale) * 4, dtype=torch.float32))
            self.dphi_scale = float(dphi_scale)

        def forward(self, obs):
            a = torch.clamp(self.mlp((obs - self.mean) / self.den), -1.0, 1.0)
            return a[:, :12] * self.dp_scale, a[:, 12:16] * self.dphi_scale

    return RF().eval()


def _export(module, example, path: str, inputs, outputs) -> None:
    import torch

    axes = {n: {0: "batch"} for n in (*inputs, *outputs)}
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        atomic_write(path, lambda tmp: torch.onnx.export(module, (example,), tmp, input_names=list(inputs),
                                                         output_names=list(outputs), dynamic_axes=axes,
                                                         dynamo=False, opset_version=17))


def export_onnx(out: str, policy: str | None = None, rd: str | None = None) -> dict[str, str]:
    """Write pi_rf.onnx (from a ``resloco train`` checkpoint) and / or pi_rd.onnx (from ``resloco fit-rd``)."""
    import torch

    if policy is None and rd is None:
        raise ValueError("export needs --policy and/or --rd")
    os.makedirs(out, exist_ok=True)
    paths = {}
    if policy is not None:
        m = _rf_module(PolicyFootstepResidual(policy, 1))
        paths["pi_rf"] = os.path.join(out, "pi_rf.onnx")
        _export(m, torch.zeros(1, NUM_OBS), paths["pi_rf"], ["obs"], ["dp_res", "dphi_res"])
    if rd is not None:
        net, meta = load_net(rd)
        paths["pi_rd"] = os.path.join(out, "pi_rd.onnx")
        _export(net, torch.zeros(1, (int(meta["history"]) + 1) * OBS_RD_DIM), paths["pi_rd"], ["o_rd"], ["f_res"])
    return paths


class OnnxModule:
    """An exported graph run with onnxruntime: ``module(x)`` returns its outputs as a tuple of arrays."""

    def __init__(self, path: str):
        import onnxruntime as ort

        if not os.path.exists(path):
            raise ValueError(f"ONNX file {path!r} does not exist; write it with `resloco export`")
        self._ort = ort.InferenceSession(path, providers=["CPUExecutionProvider"])
        self.input = self._ort.get_inputs()[0].name
        self.outputs = [o.name for o in self._ort.get_outputs()]

    def __call__(self, x: np.ndarray) -> tuple[np.ndarray, ...]:
        return tuple(self._ort.run(None, {self.input: np.asarray(x, dtype=np.float32)}))


def parity(paths: dict[str, str], policy: str | None = None, rd: str | None = None, n: int = 256,
           seed: int = 0) -> dict[str, float]:
    """Largest absolute difference between the ONNX graphs and the PyTorch modules on random inputs
    around the networks' own input statistics."""
    import torch

    rng = np.random.default_rng(seed)
    out = {}
    if "pi_rf" in paths and policy is not None:
        pol = PolicyFootstepResidual(policy, n)
        obs = (pol.mean + rng.standard_normal((n, NUM_OBS)) * pol.std).astype(np.float32)
        dp, dphi = scale_action(pol.action(obs))
        dp_o, dphi_o = OnnxModule(paths["pi_rf"])(obs)
        out["pi_rf"] = float(max(np.abs(dp.reshape(n, 12) - dp_o).max(), np.abs(dphi - dphi_o).max()))
    if "pi_rd" in paths and rd is not None:
        net, _ = load_net(rd)
        x = (net.in_mean.numpy() + rng.standard_normal((n, net.in_mean.numel())) * net.in_std.numpy())
        x = x.astype(np.float32)
        with torch.inference_mode():
            ref = net(torch.from_numpy(x)).numpy()
        out["pi_rd"] = float(np.abs(ref - OnnxModule(paths["pi_rd"])(x)[0]).max())
    return out

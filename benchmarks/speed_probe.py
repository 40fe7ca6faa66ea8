"""Probe: which commands the controller walks for 6 s on flat ground (10 commands up to 2 m/s).

    python benchmarks/speed_probe.py                 # vanilla-mpc, the 0.2 / 0.2 s gait, constant phase residuals

Each cell: ok or F<fall time> / rms_vel_error. A constant phase residual is a π_RF checkpoint whose
actor outputs a constant phase action (zero foothold residual), written to a temporary folder.
"""

import dataclasses
import os
import tempfile
import time

from resloco.control.controller import ControllerConfig
from resloco.experiments.episode import EpisodeConfig, run_episodes
from resloco.residual.footstep import write_constant_policy

CMDS = [(0.5, 0.0, 0.0), (1.0, 0.0, 0.0), (1.5, 0.0, 0.0), (2.0, 0.0, 0.0), (-1.0, 0.0, 0.0),
        (-1.5, 0.0, 0.0), (1.0, 0.0, 0.8), (1.5, 0.5, 0.0), (1.5, 0.0, -0.8), (0.0, 1.0, 0.0)]


def probe(name: str, controller: str = "vanilla-mpc", cfg: ControllerConfig = ControllerConfig(),
          policy: str | None = None) -> None:
    eps = [EpisodeConfig(cmd=c, duration=6.0, cmd_ramp=0.5, seed=i) for i, c in enumerate(CMDS)]
    t0 = time.time()
    s = [r["summary"] for r in run_episodes(eps, controller, ctrl_cfg=cfg, policy=policy)]
    cells = " ".join(("ok" if x["success"] else f"F{x['fall_time']:.1f}") + f"/{x.get('rms_vel_error') or 9:.2f}"
                     for x in s)
    print(f"{name:36s} {sum(x['success'] for x in s)}/{len(s)}  {cells}  ({time.time() - t0:.0f} s)", flush=True)


if __name__ == "__main__":
    base = ControllerConfig()
    print("commands:", CMDS)
    probe("vanilla-mpc", cfg=base)
    probe("vanilla-mpc, gait 0.2 / 0.2 s", cfg=dataclasses.replace(
        base, gait=dataclasses.replace(base.gait, t_stance=0.2, t_swing=0.2)))
    with tempfile.TemporaryDirectory() as tmp:
        for a in (0.5, 1.0):
            pol = write_constant_policy(os.path.join(tmp, f"phase_{a}.pt"), phase_action=a)
            probe(f"res-all, constant phase action {a}", "res-all", base, pol)
            old = dataclasses.replace(base, phase_residual_in_planner=False)
            probe("  the same, plans at the nominal rate", "res-all", old, pol)

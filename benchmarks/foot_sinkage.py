"""How far the Go1's feet sink into flat ground, by foot contact stiffness (``WorldConfig.foot_solref``).

    python benchmarks/foot_sinkage.py

res-dyn on flat ground (ground-truth state, elliptic cone) for 5 s: standing, standing and walking at
0.5 m/s with the robustness scenario's 6 kg payload on the head (x = 0.25 m), and the Table III command
(1 m/s turning at 1 rad/s). After the first second, every foot-ground contact's penetration (−dist, mm)
is collected; the table gives its median, 99th percentile and maximum, and the number of 100 Hz periods
that end with a calf (shin) within the contact margin, the strict fall rule's shin contact.
"""

from __future__ import annotations

import numpy as np

from resloco.closed_loop import ClosedLoop
from resloco.control.controller import ControllerConfig
from resloco.controllers import make_controller
from resloco.sim.batch import BatchSim
from resloco.sim.world import WorldConfig

CASES = (("standing", 0.0, (0.0, 0.0, 0.0)), ("6 kg head, standing", 6.0, (0.0, 0.0, 0.0)),
         ("6 kg head, 0.5 m/s", 6.0, (0.5, 0.0, 0.0)), ("1 m/s, 1 rad/s", 0.0, (1.0, 0.0, 1.0)))


def sinkage(solref: tuple[float, float], payload: float, cmd: tuple[float, float, float]) -> tuple:
    sim = BatchSim([WorldConfig(foot_solref=solref, payload_mass=payload, payload_pos=(0.25, 0.0, 0.05))])
    sim.reset()
    loop = ClosedLoop(sim, make_controller("res-dyn", 1, ControllerConfig()))
    loop.reset()
    w = sim.worlds[0]
    pen, shin = [], 0
    for k in range(500):
        loop.observe()
        loop.advance(np.array([cmd]) * np.clip((k - 50) / 50, 0.0, 1.0))
        if k >= 100:
            g = w.data.contact.geom[: w.data.ncon]
            foot = np.isin(g, w.foot_geoms).any(axis=1)
            pen.extend(-w.data.contact.dist[: w.data.ncon][foot] * 1000.0)
        shin += bool(w.bad_contact()[1])
    pen = np.asarray(pen)
    return float(np.median(pen)), float(np.percentile(pen, 99)), float(pen.max()), shin


def main() -> None:
    print("Foot penetration into flat ground (mm: median / p99 / max) and periods with a shin contact:\n")
    print("| foot solref | " + " | ".join(c[0] for c in CASES) + " |")
    print("| --- |" + " --- |" * len(CASES))
    for solref in ((0.02, 1.0), (0.01, 1.0)):
        cells = []
        for _, payload, cmd in CASES:
            med, p99, mx, shin = sinkage(solref, payload, cmd)
            cells.append(f"{med:.1f} / {p99:.1f} / {mx:.1f}, shin {shin}")
        tag = " (default)" if solref == WorldConfig().foot_solref else ""
        print(f"| ({solref[0]:g}, {solref[1]:g}){tag} | " + " | ".join(cells) + " |")


if __name__ == "__main__":
    main()

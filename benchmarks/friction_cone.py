"""How much sideways force a loaded point contact holds before it slides, by direction and friction cone.

    python benchmarks/friction_cone.py

A 1 kg sphere of the Go1 foot's radius and contact parameters, free to translate but not to rotate, rests
on a plane (friction 0.5, the simulator's impratio); a horizontal force at 0°, 22.5° and 45° to the
plane's x axis is raised in steps of 0.01 m g until the sphere slides. Prints the threshold F / (m g) for
MuJoCo's pyramidal and elliptic cones: an isotropic contact holds μ in every direction.
"""

from __future__ import annotations

import mujoco
import numpy as np

from resloco.robots import go1
from resloco.sim.world import WorldConfig

MU = 0.5


def threshold(cone: str, angle: float) -> float:
    w = WorldConfig()
    r, solimp = go1.FOOT_RADIUS, " ".join(str(v) for v in w.foot_solimp)
    solref = " ".join(str(v) for v in w.foot_solref)
    xml = f"""<mujoco><option cone="{cone}" impratio="{w.impratio}" timestep="0.001"/><worldbody>
      <geom type="plane" size="5 5 0.1" friction="{MU} 0.005 0.0001"/>
      <body pos="0.013 0.027 {r}"><joint type="slide" axis="1 0 0"/><joint type="slide" axis="0 1 0"/>
        <joint type="slide" axis="0 0 1"/>
        <geom type="sphere" size="{r}" mass="1" priority="1" friction="{MU} 0.005 0.0001" solimp="{solimp}"
              solref="{solref}"/>
      </body></worldbody></mujoco>"""
    m = mujoco.MjModel.from_xml_string(xml)
    g = -m.opt.gravity[2]
    for ratio in np.arange(0.30, 0.61, 0.01):
        d = mujoco.MjData(m)
        for _ in range(300):  # settle
            mujoco.mj_step(m, d)
        d.xfrc_applied[1, :2] = ratio * g * np.array([np.cos(angle), np.sin(angle)])
        for _ in range(500):
            mujoco.mj_step(m, d)
        if np.linalg.norm(d.qvel[:2]) > 0.02:
            return float(ratio)
    return float("nan")


def main() -> None:
    angles = (0.0, 22.5, 45.0)
    print(f"Force at which a loaded foot-sized sphere slides, F / (m g), friction {MU}:\n")
    print("| cone | " + " | ".join(f"{a:g}°" for a in angles) + " |")
    print("| --- |" + " --- |" * len(angles))
    for cone in ("pyramidal", "elliptic"):
        print(f"| {cone} | " + " | ".join(f"{threshold(cone, np.radians(a)):.2f}" for a in angles) + " |")


if __name__ == "__main__":
    main()

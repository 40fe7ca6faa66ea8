"""Contacts and constraint rows per world while trotting, by ground kind and heightfield spacing.

Four worlds per row (terrain seeds 0-3, h_env 0.1 m) trot at 0.5 m/s under the nominal controller; the
means are over the 1.5 s after the first second (the robot leaves the flat spawn disc within it). The
heightfield's vertex spacing is the one knob that changes how many contacts a foot sphere makes with the
ground (MuJoCo tests each grid prism under the sphere); a coarser grid also changes the ground itself.

    python benchmarks/terrain_contacts.py
"""

import numpy as np

from resloco.control.controller import Controller, ControllerConfig
from resloco.control.state import RobotState
from resloco.sim.batch import BatchSim
from resloco.sim.terrain import TerrainConfig
from resloco.sim.world import WorldConfig

ROWS = (("flat", 0.04), ("rough", 0.04), ("rough", 0.06), ("rough", 0.08),
        ("stepped", 0.04), ("stepped", 0.06), ("stepped", 0.08))


def main() -> None:
    print("| ground | spacing (m) | contacts | constraint rows | trunk height after 3.5 s (m) |")
    print("| --- | --- | --- | --- | --- |")
    for kind, spacing in ROWS:
        cfgs = [WorldConfig(terrain=TerrainConfig(kind=kind, height=0.1, seed=s, resolution=spacing))
                for s in range(4)]
        sim = BatchSim(cfgs)
        sim.reset()
        ctl = Controller(len(cfgs), ControllerConfig())
        ctl.reset(RobotState.from_mujoco(sim.qpos, sim.qvel, sim.leg_bias))
        cmd = np.tile((0.5, 0.0, 0.0), (len(cfgs), 1))
        ncon, nefc = [], []
        for k in range(2500):
            sim.step(ctl.step(RobotState.from_mujoco(sim.qpos, sim.qvel, sim.leg_bias), cmd * min(1.0, k / 500)))
            if k >= 1000:
                ncon.append(np.mean([w.data.ncon for w in sim.worlds]))
                nefc.append(np.mean([w.data.nefc for w in sim.worlds]))
        z = " / ".join(f"{w.data.qpos[2]:.2f}" for w in sim.worlds)
        print(f"| {kind} | {spacing:.2f} | {np.mean(ncon):.1f} | {np.mean(nefc):.1f} | {z} |")


if __name__ == "__main__":
    main()

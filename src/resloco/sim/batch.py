"""Many worlds in one process, stepped as a batch at 1 kHz.

Each world has its own model (terrains and payloads differ). The batch owns stacked numpy views of the
state the controller needs, refreshed after every step with one copy per world.
"""

from __future__ import annotations

import mujoco
import numpy as np

from resloco.robots import go1
from resloco.sim.world import CONTACT_BODY, CONTACT_SHIN, CONTACT_TRUNK, World, WorldConfig


class BatchSim:
    """Shapes: qpos (N, 19), qvel (N, 18), leg_bias (N, 12) joint-space gravity + Coriolis of the legs,
    imu (N, 13) = [accelerometer (3, trunk frame), gyro (3), position (3), quat (4, wxyz)]."""

    def __init__(self, configs: list[WorldConfig], imu_every_step: bool = False):
        """``imu_every_step``: copy the sensors inside the step loop (cheaper than :attr:`imu`'s own loop
        for a caller that reads them after every step)."""
        self.worlds = [World(c) for c in configs]
        self.imu_every_step = imu_every_step
        self.num_envs = len(self.worlds)
        self.dt = self.worlds[0].model.opt.timestep
        self.t = np.zeros(self.num_envs)
        self.qpos = np.zeros((self.num_envs, 19))
        self.qvel = np.zeros((self.num_envs, 18))
        self.leg_bias = np.zeros((self.num_envs, 12))
        self._imu = np.zeros((self.num_envs, 13))
        self._imu_stale = True
        self.tau = np.zeros((self.num_envs, 12))

    def reset(self, idx=None, rpy=None, dz=None) -> None:
        idx = range(self.num_envs) if idx is None else idx
        for i in idx:
            w = self.worlds[i]
            w.reset(rpy=(0.0, 0.0, 0.0) if rpy is None else rpy[i], dz=0.0 if dz is None else dz[i])
            self.t[i] = 0.0
            self._read(i)

    def _read(self, i: int) -> None:
        _, qp, qv, qb, _ = self.worlds[i].views
        self.qpos[i] = qp
        self.qvel[i] = qv
        self.leg_bias[i] = qb
        self._imu_stale = True

    def step(self, tau: np.ndarray, active: np.ndarray | None = None) -> None:
        """One physics step of every (active) world with joint torques tau (N, 12)."""
        self.tau[:] = tau
        qpos, qvel, bias, step, dt = self.qpos, self.qvel, self.leg_bias, mujoco.mj_step, self.dt
        t = self.t.tolist()  # python floats: the same IEEE sums as numpy's, without per-element boxing
        act = None if active is None else np.asarray(active, dtype=bool).tolist()
        imu = self._imu if self.imu_every_step else None
        for i, w in enumerate(self.worlds):
            if act is not None and not act[i]:
                continue
            if t[i] >= w.next_event:
                w.apply_events(t[i])
            ctrl, qp, qv, qb, sens = w.views
            ctrl[:] = tau[i]
            step(w.model, w.data)
            t[i] += dt
            qpos[i] = qp
            qvel[i] = qv
            bias[i] = qb
            if imu is not None:
                imu[i] = sens
        self.t[:] = t
        self._imu_stale = imu is None

    @property
    def imu(self) -> np.ndarray:
        """(N, 13) sensor readings after the latest step (read on demand: ground-truth runs never need them)."""
        if self._imu_stale:
            for i, w in enumerate(self.worlds):
                self._imu[i] = w.views[4]
            self._imu_stale = False
        return self._imu

    def bad_contact(self) -> tuple[np.ndarray, np.ndarray]:
        """(body, shin) ground contacts per world, each (N,) bool; see World.bad_contact."""
        f = self.contact_flags()
        return (f & CONTACT_BODY) > 0, (f & CONTACT_SHIN) > 0

    def contact_flags(self) -> np.ndarray:
        """(N,) int: :meth:`World.contact_flags` of each world."""
        return np.array([w.contact_flags() for w in self.worlds], dtype=np.int64).reshape(self.num_envs)

    def fallen(self, p_w: np.ndarray, rpy: np.ndarray, rule: str = "fall") -> tuple[np.ndarray, np.ndarray]:
        """The fall test, (fallen, shin contact), each (N,) bool; p_w (N, 3) and rpy (N, 3) the trunk's
        position and attitude. ``rule`` "fall" (every evaluation's): a trunk, hip or thigh geom on the
        ground, |roll| or |pitch| > 1 rad, or the trunk origin lower than half the nominal height above the
        terrain under it. "collapse" (a training option of the end-to-end baseline, near legged_gym's
        base-contact termination): a trunk geom on the ground, the same tilt, or the trunk origin lower than
        a third of the nominal height (a Go1 without torque comes to rest on its thighs at 0.08 m, its trunk
        off the ground); a hip or thigh on the ground then counts as a shin contact."""
        f = self.contact_flags()
        shin = (f & CONTACT_SHIN) > 0
        if rule not in ("fall", "collapse"):
            raise ValueError(f"fall rule {rule!r} is unknown; allowed: fall, collapse")
        ground = np.array([w.cfg.terrain.height_at_point(float(p[0]), float(p[1]))
                           for w, p in zip(self.worlds, p_w)])
        tilt = (np.abs(rpy[:, 0]) > 1.0) | (np.abs(rpy[:, 1]) > 1.0)
        if rule == "collapse":
            low = p_w[:, 2] - ground < go1.NOMINAL_HEIGHT / 3.0
            return low | tilt | ((f & CONTACT_TRUNK) > 0), shin | ((f & CONTACT_BODY) > 0)
        low = p_w[:, 2] - ground < 0.5 * go1.NOMINAL_HEIGHT
        return low | tilt | ((f & CONTACT_BODY) > 0), shin

    def foot_contact_forces(self) -> np.ndarray:
        """Measured ground forces on the feet, world frame, (N, 4, 3) (:meth:`World.foot_contact_forces`)."""
        return np.array([w.foot_contact_forces() for w in self.worlds]).reshape(self.num_envs, 4, 3)

"""Closed-loop episodes: N worlds + one batched controller (+ optional estimator), with traces and the
summary metrics (``docs/design.md``, "Metrics").

Metric definitions (refinements written down here):
- ``rms_vel_error`` = sqrt(mean_t (e_vx² + e_vy² + e_ωz²)), v of the trunk in the yaw-aligned frame,
  sampled at 100 Hz from t = 1 s to the end or the fall; the robot first settles on four feet for
  ``gait.settle_time`` (0.3 s, longer while it is tilted, up to ``gait.settle_max``), then the command
  ramps in over 0.5 s.
- ``rms_vel_error_cycle``: the same with the error averaged over one gait cycle (0.6 s) first, i.e.
  tracking without the trot's own lateral sway (reported beside, not instead of, rms_vel_error).
- ``rms_roll`` likewise over roll (roll* = 0).
- A fall: a trunk, hip or thigh geom touches the ground, |roll| or |pitch| > 1 rad, or the trunk origin
  lower than half the nominal height above the terrain under it. Checked at 100 Hz. A calf (shin) that
  brushes a step edge while the robot stays up is not a fall; ``success_strict`` also counts it
  (the literal "any non-foot body"), and ``shin_contact_time`` says when it first happened.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np

from resloco.control.controller import ControllerConfig
from resloco.control.state import RobotState
from resloco.controllers import check_controller, make_controller
from resloco.estimation.contact import MomentumContactDetector
from resloco.estimation.kalman import LinearKF
from resloco.geometry import matrix_from_quat, rpy_from_matrix
from resloco.planning.footstep import yaw_rotation
from resloco.residual.learned import AccelerometerFilter
from resloco.residual.variants import apply_action
from resloco.robots import go1
from resloco.sim.batch import BatchSim
from resloco.sim.world import WorldConfig

ESTIMATORS = ("ground-truth", "kf")
RECORD_EVERY = 10  # ticks (100 Hz traces)


@dataclass(frozen=True)
class EpisodeConfig:
    world: WorldConfig = field(default_factory=WorldConfig)
    cmd: tuple[float, float, float] = (0.5, 0.0, 0.0)
    """Command [v_x, v_y, ω_z] in the yaw-aligned frame (m/s, m/s, rad/s)."""
    duration: float = 10.0
    seed: int = 0
    init_rpy: tuple[float, float, float] = (0.0, 0.0, 0.0)
    init_dz: float = 0.0
    cmd_ramp: float = 0.5
    """Seconds over which the command ramps in from zero after the settling time (a joystick, not a
    step); the acceleration is |cmd| / cmd_ramp."""
    mpc_weights: tuple[float, float, float, float] | None = None
    """MPC cost weights (w_p, w_φ, w_v, w_ω) of this episode (None: the controller config's)."""


def check_estimator(name: str) -> str:
    if name not in ESTIMATORS:
        raise ValueError(f"estimator {name!r} is not known; allowed: {', '.join(ESTIMATORS)}")
    return name


class Estimator:
    """Ground truth, or the estimator a real Go1 could run: IMU orientation and gyro, the momentum-
    observer contact detector (fused with the gait plan), and the linear KF for position and velocity."""

    def __init__(self, kind: str, sim: BatchSim, gait, accelerometer: bool = False):
        """``accelerometer``: also attach the filtered accelerometer (``RobotState.acc_b``, for π_RD)."""
        self.kind = check_estimator(kind)
        self.sim, self.gait = sim, gait
        self.acc = None
        if accelerometer:
            self.acc = AccelerometerFilter(sim.num_envs, sim.dt)
        self.kf = self.detector = None
        self.contact = np.ones((sim.num_envs, 4), dtype=bool)
        if kind == "kf":
            self.kf = LinearKF(sim.num_envs, dt=sim.dt)
            self.detector = MomentumContactDetector(sim.num_envs, dt=sim.dt)

    def truth(self) -> RobotState:
        s = self.sim
        return RobotState.from_mujoco(s.qpos, s.qvel, s.leg_bias)

    def reset(self) -> None:
        if self.acc is not None:
            self.acc.reset(self.sim.imu[:, 0:3])
        if self.kf is not None:
            st = self.truth()
            feet = st.p_w[:, None] + np.einsum("nij,nlj->nli", st.R_wb, go1.foot_position_b(st.q.reshape(-1, 4, 3)))
            self.kf.reset(st.p_w, st.v_w, feet)
            self.detector.reset()

    def state(self) -> RobotState:
        """The state the controller sees; call once per 1 kHz tick (the accelerometer filter steps here)."""
        acc_f = None if self.acc is None else self.acc.update(self.sim.imu[:, 0:3]).copy()
        if self.kf is None:
            st = self.truth()
            st.acc_b = acc_f
            return st
        s = self.sim
        R = matrix_from_quat(s.imu[:, 9:13])
        gyro, acc = s.imu[:, 3:6], s.imu[:, 0:3]
        q, qd = s.qpos[:, 7:], s.qvel[:, 6:]
        self.contact, _ = self.detector.update(q, qd, s.tau, R, planned_contact=self.gait.stance, acc_b=acc)
        p, v = self.kf.update(R, gyro, acc, q, qd, self.detector.contact_prob)
        return RobotState(p_w=p.copy(), R_wb=R, rpy=rpy_from_matrix(R), v_w=v.copy(), omega_b=gyro.copy(),
                          q=q.copy(), qd=qd.copy(), leg_bias=s.leg_bias.copy(), acc_b=acc_f)


def run_episodes(episodes: list[EpisodeConfig], controller: str = "vanilla-mpc",
                 ctrl_cfg: ControllerConfig = ControllerConfig(), estimator: str = "ground-truth",
                 record: bool = True, progress: bool = False, rd: str = "analytic",
                 rd_source: str = "commanded", policy: str | None = None,
                 rd_checkpoint: str | None = None) -> list[dict]:
    """Run all episodes as one batch (same duration: the longest; shorter ones stop early).
    Returns one result dict per episode: ``summary`` (the metrics above) and ``trace`` (arrays) if recorded."""
    check_controller(controller)
    N = len(episodes)
    sim = BatchSim([e.world for e in episodes])
    sim.reset(rpy=[e.init_rpy for e in episodes], dz=[e.init_dz for e in episodes])
    ctl = make_controller(controller, N, ctrl_cfg, rd=rd, rd_source=rd_source, policy=policy,
                          rd_checkpoint=rd_checkpoint)
    ctl.terrains = [e.world.terrain for e in episodes]
    for i, e in enumerate(episodes):
        if e.mpc_weights is not None:
            ctl.mpc.set_weights(e.mpc_weights, np.arange(N) == i)
    pol = ctl.footstep_policy
    shadow = hasattr(ctl.rd, "shadow_value")
    measured = getattr(ctl.rd, "source", None) == "measured"
    est = Estimator(estimator, sim, ctl.gait, accelerometer=getattr(ctl.rd, "needs_accelerometer", False))
    est.reset()
    ctl.reset(est.truth())
    cmd_full = np.array([e.cmd for e in episodes], dtype=float)
    dur = np.array([e.duration for e in episodes])
    ramp = np.array([max(e.cmd_ramp, 1e-6) for e in episodes])
    n_ticks = int(round(dur.max() / sim.dt))
    alive = np.ones(N, dtype=bool)
    fall_time = np.full(N, np.nan)
    shin_time = np.full(N, np.nan)
    left_time = np.full(N, np.nan)
    keys = ("t", "p", "rpy", "v_h", "omega", "cmd", "stance", "phase", "foothold", "heuristic", "u", "tau",
            "f_res", "v_est", "qpos", "feet", "dphi", "dp_res")
    tr: dict[str, list] = {k: [] for k in keys}
    terrains = [e.world.terrain for e in episodes]
    wall0 = time.perf_counter()
    bad_ticks = np.zeros(N, dtype=int)
    it = range(n_ticks)
    if progress:
        from tqdm import tqdm

        it = tqdm(it, desc="simulating", unit="ms", mininterval=1.0)
    for k in it:
        t = k * sim.dt
        cmd = cmd_full * np.clip(ctl.walk_time / ramp, 0.0, 1.0)[:, None]
        st = est.state()
        if measured:
            ctl.rd.measured_forces = sim.foot_contact_forces()
        if pol is not None and k % ctl.cfg.decimation == 0:  # π_RF at 100 Hz, as in training
            if k == 0:
                pol.obs.reset(st.q, st.qd)
            else:
                pol.obs.push(st.q, st.qd)
            apply_action(ctl, pol.action(pol.obs.build(cmd, st, ctl, sim.tau)), ctl.action_space)
        if est.kf is not None and k % ctl.cfg.decimation == 0:
            ctl.map_offset = est.truth().p_w - st.p_w  # the height map is robot-centric: aligned with the estimate
        tau = ctl.step(st, cmd)
        finite = np.isfinite(tau).all(axis=1)
        if not finite.all():  # never hand the simulator a NaN: that env's motors go limp for the tick
            tau = np.where(finite[:, None], tau, 0.0)
            bad_ticks += ~finite
        sim.step(tau, active=alive)
        if k % RECORD_EVERY == 0:
            truth = est.truth() if estimator != "ground-truth" else st
            fallen, shin = sim.fallen(truth.p_w, truth.rpy)
            shin_time[shin & alive & np.isnan(shin_time)] = t
            # leaving the terrain ends an episode (there is no ground beyond it), without a fall
            off = np.array([not tc.is_flat and np.abs(p[:2]).max() > tc.size - 0.3
                            for tc, p in zip(terrains, truth.p_w)])
            left_time[off & alive & ~fallen] = t
            alive &= ~off
            newly = fallen & alive
            fall_time[newly] = t
            alive &= ~fallen
            alive &= t < dur
            if record:
                Rz = yaw_rotation(truth.rpy[:, 2])
                v_h = np.einsum("nji,nj->ni", Rz, truth.v_w)
                for key, val in (("t", np.full(N, t)), ("p", truth.p_w), ("rpy", truth.rpy), ("v_h", v_h),
                                 ("omega", truth.omega_b), ("cmd", cmd), ("stance", ctl.gait.stance),
                                 ("phase", ctl.gait.phase), ("foothold", ctl.foothold_w),
                                 ("heuristic", ctl.heuristic_w), ("u", ctl.u_w), ("tau", tau),
                                 ("f_res", ctl.f_res), ("v_est", st.v_w), ("qpos", sim.qpos),
                                 ("feet", ctl.feet_w), ("dphi", ctl.dphi_res), ("dp_res", ctl.dp_res_h)):
                    tr[key].append(np.array(val, copy=True))
                if shadow:
                    tr.setdefault("f_res_shadow", []).append(ctl.rd.shadow_value())
            if not alive.any():
                break
    wall = time.perf_counter() - wall0
    sim_time = (k + 1) * sim.dt
    stats = ctl.mpc.stats
    results = []
    trace = {key: np.stack(v, axis=1) for key, v in tr.items()} if record and tr["t"] else None
    for i, e in enumerate(episodes):
        res = {"summary": None, "trace": None}
        tr_i = {key: v[i] for key, v in trace.items()} if trace is not None else None
        summary = {
            "controller": controller, "estimator": estimator, "seed": e.seed,
            "rd": (rd if controller != "vanilla-mpc" else None),
            "success": bool(np.isnan(fall_time[i])),
            "fall_time": None if np.isnan(fall_time[i]) else float(fall_time[i]),
            "success_strict": bool(np.isnan(fall_time[i]) and np.isnan(shin_time[i])),
            "shin_contact_time": None if np.isnan(shin_time[i]) else float(shin_time[i]),
            "left_terrain_time": None if np.isnan(left_time[i]) else float(left_time[i]),
            "mpc_solve_ms": float(np.median(stats.solve_s) * 1e3) if stats.solve_s else None,
            "mpc_build_ms": float(np.median(stats.build_s) * 1e3) if stats.build_s else None,
            "mpc_failures": int(stats.failures),
            "nonfinite_torque_ticks": int(bad_ticks[i]),
            "realtime_factor": float(sim_time * N / wall),
        }
        if tr_i is not None:
            summary.update(_tracking_metrics(tr_i, fall_time[i], e.duration))
        res["summary"], res["trace"] = summary, tr_i
        results.append(res)
    return results


def _tracking_metrics(tr: dict, fall_time: float, duration: float) -> dict:
    t = tr["t"]
    end = fall_time if not np.isnan(fall_time) else duration
    end = min(end, t[-1] + 1e-9)
    sel = (t >= 1.0) & (t < end)
    if not sel.any():
        return {"rms_vel_error": None, "rms_roll": None, "rms_pitch": None, "est_vel_error": None}
    e = np.c_[tr["v_h"][sel, :2] - tr["cmd"][sel, :2], tr["omega"][sel, 2] - tr["cmd"][sel, 2]]
    ev = tr["v_est"][sel] - _world_vel(tr, sel)
    # the same error averaged over one gait cycle (0.6 s): tracking without the trot's own sway
    w = min(len(e), int(round(0.6 / (t[1] - t[0])))) if len(t) > 1 else 1
    e_cycle = np.stack([np.convolve(e[:, i], np.ones(w) / w, mode="valid") for i in range(3)], axis=1)
    return {
        "rms_vel_error": float(np.sqrt((e**2).sum(axis=1).mean())),
        "rms_vel_error_cycle": float(np.sqrt((e_cycle**2).sum(axis=1).mean())),
        "mean_vel_error": [float(v) for v in e.mean(axis=0)],
        "rms_roll": float(np.sqrt((tr["rpy"][sel, 0] ** 2).mean())),
        "rms_pitch": float(np.sqrt((tr["rpy"][sel, 1] ** 2).mean())),
        "est_vel_error": float(np.sqrt((ev**2).sum(axis=1).mean())),
        "distance": float(np.linalg.norm(tr["p"][sel][-1, :2] - tr["p"][sel][0, :2])),
    }


def _world_vel(tr: dict, sel: np.ndarray) -> np.ndarray:
    Rz = yaw_rotation(tr["rpy"][sel, 2])
    return np.einsum("nij,nj->ni", Rz, tr["v_h"][sel])

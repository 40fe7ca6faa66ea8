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
  lower than half the nominal height above the terrain under it. Checked at the end of every 0.01 s
  control period (:meth:`resloco.closed_loop.ClosedLoop.status`, the rule training uses). A calf (shin) that
  brushes a step edge while the robot stays up is not a fall; ``success_strict`` also counts it
  (the literal "any non-foot body"), and ``shin_contact_time`` says when it first happened.
- Leaving a heightfield terrain (the trunk within ``EXIT_MARGIN`` = 0.5 m of its edge) ends the episode
  without a fall (``left_terrain_time``); it counts as a success.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np

from resloco.closed_loop import ClosedLoop, check_estimator
from resloco.control.controller import ControllerConfig
from resloco.controllers import check_controller, make_controller
from resloco.planning.footstep import yaw_rotation
from resloco.residual.variants import apply_action
from resloco.sim.batch import BatchSim
from resloco.sim.world import WorldConfig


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


def run_episodes(episodes: list[EpisodeConfig], controller: str = "vanilla-mpc",
                 ctrl_cfg: ControllerConfig = ControllerConfig(), estimator: str = "ground-truth",
                 record: bool = True, progress: bool = False, rd: str = "analytic",
                 rd_source: str = "commanded", policy: str | None = None,
                 rd_checkpoint: str | None = None, leg_loop: str = "compiled") -> list[dict]:
    """Run all episodes as one batch (same duration: the longest; shorter ones stop early) through
    :class:`~resloco.closed_loop.ClosedLoop`, the loop training runs. Returns one result dict per
    episode: ``summary`` (the metrics above) and ``trace`` (arrays, 100 Hz) if recorded."""
    check_controller(controller)
    check_estimator(estimator)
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
    loop = ClosedLoop(sim, ctl, estimator, leg_loop,
                      accelerometer=getattr(ctl.rd, "needs_accelerometer", False))
    st = loop.reset()
    cmd_full = np.array([e.cmd for e in episodes], dtype=float)
    dur = np.array([e.duration for e in episodes])
    ramp = np.array([e.cmd_ramp for e in episodes])
    period = ctl.cfg.mpc_period
    n_periods = int(round(dur.max() / period))
    alive = np.ones(N, dtype=bool)
    fall_time = np.full(N, np.nan)
    shin_time = np.full(N, np.nan)
    left_time = np.full(N, np.nan)
    keys = ("t", "p", "rpy", "v_h", "omega", "cmd", "stance", "phase", "foothold", "heuristic", "u", "tau",
            "f_res", "v_est", "qpos", "feet", "dphi", "dp_res")
    tr: dict[str, list] = {k: [] for k in keys}
    wall0 = time.perf_counter()
    it = range(n_periods)
    if progress:
        from tqdm import tqdm

        it = tqdm(it, desc="simulating", unit="period", mininterval=1.0)
    m = 0
    for m in it:
        cmd = loop.command(cmd_full, ramp)
        if pol is not None:  # π_RF at 100 Hz, as in training
            if m == 0:
                pol.obs.reset(st.q, st.qd)
            else:
                pol.obs.push(st.q, st.qd)
            apply_action(ctl, pol.action(pol.obs.build(cmd, st, ctl, sim.tau)), ctl.action_space)
        tau = loop.advance(cmd, active=alive)
        st = loop.observe()
        t = (m + 1) * period
        truth = loop.truth() if estimator != "ground-truth" else st
        fallen, shin, off = loop.status(truth)
        shin_time[shin & alive & np.isnan(shin_time)] = t
        # leaving the terrain ends an episode (there is no ground beyond it), without a fall
        left_time[off & alive & ~fallen] = t
        alive &= ~off
        fall_time[fallen & alive] = t
        alive &= ~fallen
        alive &= t < dur - 1e-9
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
    sim_time = (m + 1) * period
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
            "nonfinite_torque_ticks": int(loop.bad_ticks[i]),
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

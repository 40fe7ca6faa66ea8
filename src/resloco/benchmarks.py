"""`resloco bench`: speed of the control loop, each beside a baseline measured in the same run.

- ``mpc_tick_ms``: median MPC tick per env (build + solve) with the chosen solver, from the closed loop
  of N worlds (the batched part of the build is shared by the N envs);
  ``mpc_tick_ms_osqp`` / ``mpc_tick_ms_proxsuite``: the same recorded QPs solved by the other solvers
  (build time added), with their max deviation from the chosen solver's solution.
- ``overhead_ratio``: wall time of the closed loop / bare ``mj_step`` of the same worlds from the same
  state, replaying the same torques, for the same simulated time. Both are timed while trotting at
  0.5 m/s, after 1 s of untimed start-up (settling on four feet, command ramp).
- ``realtime_factor_1`` / ``realtime_factor_100``: simulated seconds per wall second, summed over worlds.
- ``mpc_tick_ms_compiled`` / ``overhead_ratio_compiled``: the same closed loop with ``MPCConfig.compiled``
  (the per-world QPs assembled and solved in one compiled call), run after the numpy one.
- ``overhead_ratio_closed_loop`` / ``mpc_tick_ms_closed_loop``: the same for
  :class:`~resloco.closed_loop.ClosedLoop`, the loop that training, ``resloco eval`` and the experiments
  step (compiled leg loop and MPC, one 100 Hz period at a time), against bare ``mj_step`` replaying the
  torques it applied at every step; ``rounds`` interleaved pairs (loop, bare), the median reported with
  the spread.
- ``ldp_overhead_ratio_closed_loop`` / ``ldp_mpc_tick_ms_closed_loop``: the same, in the same rounds, with
  the QPs handed to daqp in their least-distance form (``MPCConfig.ldp``).
- ``*_one_blas_thread``: the same two, in the same rounds, with every BLAS library on one thread
  (:func:`resloco.parallel.one_thread`, what training workers and evaluation jobs run); the figures
  above keep the libraries' own thread pools.
- ``residual_dynamics``: the cost of res-dyn's analytic residual and resdyn-window's sliding-window
  regression per world and MPC tick, beside the MPC tick of the same closed loop (:func:`residual_cost`).
"""

from __future__ import annotations

import copy
import platform
import time
from dataclasses import replace

import mujoco
import numpy as np
from threadpoolctl import threadpool_limits

from resloco.closed_loop import ClosedLoop
from resloco.control import qp
from resloco.control.controller import Controller, ControllerConfig
from resloco.control.state import RobotState
from resloco.controllers import make_controller
from resloco.sim.batch import BatchSim
from resloco.sim.world import WorldConfig


class _Recorder:
    """Wraps qp.solve to keep a sample of the QPs the MPC solved."""

    def __init__(self, keep_every: int = 7, limit: int = 300):
        self.problems: list = []
        self.keep_every, self.limit, self.count = keep_every, limit, 0
        self._orig = qp.solve

    def __enter__(self):
        def rec(name, *args):
            self.count += 1
            if self.count % self.keep_every == 0 and len(self.problems) < self.limit:
                self.problems.append(tuple(np.array(a, copy=True) if a is not None else None for a in args[:7]))
            return self._orig(name, *args)

        qp.solve = rec
        return self

    def __exit__(self, *exc):
        qp.solve = self._orig


def _closed_loop(num_worlds: int, seconds: float, cmd=(0.5, 0.0, 0.0), warmup: float = 1.0,
                 cfg: ControllerConfig = ControllerConfig(), name: str | None = None, time_rd: bool = False):
    """Trot for ``warmup`` s untimed (settling, command ramp), then time ``seconds`` of trotting.
    Returns the wall time, the torques applied while timed, the controller, and copies of the worlds'
    data at the start of the timed part (for the bare replay). ``name``: a controller of
    :mod:`resloco.controllers` instead of the bare nominal controller; ``time_rd``: its residual dynamics
    wrapped in a timer (:class:`_TimedResidual`) for the timed part."""
    sim = BatchSim([WorldConfig() for _ in range(num_worlds)])
    sim.reset()
    ctl = Controller(num_worlds, cfg) if name is None else make_controller(name, num_worlds, cfg)
    ctl.reset(RobotState.from_mujoco(sim.qpos, sim.qvel, sim.leg_bias))
    c = np.tile(cmd, (num_worlds, 1))
    for k in range(int(warmup / sim.dt)):
        sim.step(ctl.step(RobotState.from_mujoco(sim.qpos, sim.qvel, sim.leg_bias), c * min(1.0, k / 500)))
    snapshot = [copy.copy(w.data) for w in sim.worlds]
    ctl.mpc.stats = type(ctl.mpc.stats)()
    if time_rd:
        ctl.rd = _TimedResidual(ctl.rd)
    n = int(seconds / sim.dt)
    taus = np.zeros((n, num_worlds, 12))
    t0 = time.perf_counter()
    for k in range(n):
        tau = ctl.step(RobotState.from_mujoco(sim.qpos, sim.qvel, sim.leg_bias), c)
        sim.step(tau)
        taus[k] = tau
    wall = time.perf_counter() - t0
    return wall, taus, ctl, [(w.model, d) for w, d in zip(sim.worlds, snapshot)]


def _bare(worlds, taus: np.ndarray, run: int = 1) -> float:
    """Bare mj_step of the same worlds from the same state, replaying the same torques: ``run`` steps of
    one world, then the next (1: the worlds in turn, as the numpy loop steps them; 10: one control
    period per world, as the compiled leg loop does, which keeps a world's data in the cache)."""
    t0 = time.perf_counter()
    for k0 in range(0, len(taus), run):
        for i, (m, d) in enumerate(worlds):
            for tau in taus[k0:k0 + run]:
                d.ctrl[:] = tau[i]
                mujoco.mj_step(m, d)
    return time.perf_counter() - t0


def _compiled_loop(num_worlds: int, seconds: float, cmd=(0.5, 0.0, 0.0), warmup: float = 1.0,
                   cfg: ControllerConfig | None = None):
    """As :func:`_closed_loop`, on the loop that training, eval and the experiments run
    (:class:`~resloco.closed_loop.ClosedLoop`: compiled leg loop and MPC), 100 Hz periods; the torques of
    every physics step are logged for the bare replay. Returns :func:`_closed_loop`'s four and the worlds'
    final qpos (N, 19)."""
    sim = BatchSim([WorldConfig() for _ in range(num_worlds)])
    sim.reset()
    ctl = Controller(num_worlds, cfg or ControllerConfig())
    loop = ClosedLoop(sim, ctl, "ground-truth", "compiled")
    if loop.fused is None:
        raise RuntimeError(f"the compiled leg loop does not run here: {loop.why_numpy}")
    loop.reset()
    c = np.tile(cmd, (num_worlds, 1))
    dec = loop.decimation
    for k in range(int(warmup / (sim.dt * dec))):
        loop.advance(c * min(1.0, k / 50))
        loop.observe()
    snapshot = [copy.copy(w.data) for w in sim.worlds]
    ctl.mpc.stats = type(ctl.mpc.stats)()
    n = int(seconds / (sim.dt * dec))
    loop.fused.log_torques(n * dec)
    t0 = time.perf_counter()
    for _ in range(n):
        loop.advance(c)
        loop.observe()
    wall = time.perf_counter() - t0
    if not (loop.fused.tau_logged == n * dec).all():
        raise RuntimeError("the torque log missed steps: the bare replay would not match")
    return wall, loop.fused.tau_log, ctl, [(w.model, d) for w, d in zip(sim.worlds, snapshot)], sim.qpos.copy()


def _solver_comparison(problems, build_ms: float) -> dict:
    out = {}
    ref = [qp.solve("daqp", *p)[0] for p in problems]
    for name in qp.SOLVERS:
        times, dev = [], []
        for p, x_ref in zip(problems, ref):
            t0 = time.perf_counter()
            x, ok, _ = qp.solve(name, *p)
            times.append(time.perf_counter() - t0)
            dev.append(np.abs(x - x_ref).max() if ok else np.inf)
        out[name] = {"solve_ms": float(np.median(times) * 1e3), "tick_ms": float(np.median(times) * 1e3 + build_ms),
                     "max_dev_N": float(np.max(dev)), "median_dev_N": float(np.median(dev))}
    return out


class _TimedResidual:
    """Wraps a controller's residual dynamics, summing the time spent in ``observe`` and ``value``."""

    def __init__(self, rd):
        self.rd, self.seconds, self.values = rd, 0.0, 0

    def __getattr__(self, name):
        return getattr(self.rd, name)

    def observe(self, *args, **kwargs):
        t0 = time.perf_counter()
        self.rd.observe(*args, **kwargs)
        self.seconds += time.perf_counter() - t0

    def value(self):
        t0 = time.perf_counter()
        out = self.rd.value()
        self.seconds += time.perf_counter() - t0
        self.values += 1
        return out


def residual_cost(num_worlds: int = 100, seconds: float = 0.5) -> dict:
    """Time per world and MPC tick (its 10 observations at 1 kHz and the value at the MPC tick) of the
    residual dynamics of res-dyn (the filtered analytic residual) and resdyn-window (the sliding-window
    regression), each in its own closed loop of ``num_worlds`` trotting worlds, beside the MPC tick of
    the same run."""
    out = {}
    for name in ("res-dyn", "resdyn-window"):
        _, _, ctl, _ = _closed_loop(num_worlds, seconds, name=name, time_rd=True)
        st, timed = ctl.mpc.stats, ctl.rd
        ms = 1e3 * timed.seconds / max(1, timed.values) / num_worlds
        out[name] = {"rd_ms_per_world_tick": float(ms),
                     "mpc_tick_ms": float(np.median(np.asarray(st.build_s) + np.asarray(st.solve_s)) * 1e3)}
    out["window_over_analytic"] = out["resdyn-window"]["rd_ms_per_world_tick"] / out["res-dyn"]["rd_ms_per_world_tick"]
    return out


def bench_control(num_worlds: int = 100, seconds: float = 1.0, rounds: int = 5) -> dict:
    c0 = ControllerConfig()
    reference = replace(c0, mpc=replace(c0.mpc, compiled=False))  # the numpy MPC, solver by solver
    wall1, taus1, ctl1, _ = _closed_loop(1, max(seconds, 2.0), cfg=reference)
    st = ctl1.mpc.stats
    tick = np.asarray(st.build_s) + np.asarray(st.solve_s)
    with _Recorder(keep_every=max(1, num_worlds // 3)) as rec:
        wallN, tausN, ctlN, snapshot = _closed_loop(num_worlds, seconds, cfg=reference)
    bareN = _bare(snapshot, tausN)
    stN = ctlN.mpc.stats
    tickN = np.asarray(stN.build_s) + np.asarray(stN.solve_s)
    solvers = _solver_comparison(rec.problems, float(np.median(stN.build_s) * 1e3))

    compiled = replace(c0, mpc=replace(c0.mpc, compiled=True))
    _closed_loop(2, 0.05, cfg=compiled)  # compile the kernel outside the timing
    wallC, tausC, ctlC, snapC = _closed_loop(num_worlds, seconds, cfg=compiled)
    bareC = _bare(snapC, tausC)
    stC = ctlC.mpc.stats
    _compiled_loop(2, 0.05, warmup=0.1)  # compile the leg loop outside the timing
    ldp = replace(c0, mpc=replace(c0.mpc, ldp=True))
    # arms: (MPC form, BLAS threads); None keeps the libraries' own pools, 1 is what workers and eval jobs run
    arms = {(form, threads): ([], []) for form in ("qp", "ldp") for threads in (None, 1)}
    for _ in range(rounds):  # the host's speed drifts within a minute: (loop, bare) pairs, median over them
        for (form, threads), (rs, ts) in arms.items():
            with threadpool_limits(limits=threads, user_api="blas"):
                wallL, tausL, ctlL, snapL, _ = _compiled_loop(num_worlds, seconds, cfg=ldp if form == "ldp" else c0)
                rs.append(wallL / _bare(snapL, tausL, run=ctlL.cfg.decimation))
            stL = ctlL.mpc.stats
            ts.append(float(np.median(np.asarray(stL.build_s) + np.asarray(stL.solve_s)) * 1e3))
    ratios, ticks = arms[("qp", None)]
    ratios_ldp, ticks_ldp = arms[("ldp", None)]
    return {
        "machine": f"{platform.processor() or platform.machine()}, {__import__('os').cpu_count()} cores",
        "solver": ControllerConfig().mpc.solver,
        "mpc_tick_ms": float(np.median(tickN) * 1e3),
        "mpc_tick_ms_single_world": float(np.median(tick) * 1e3),
        "mpc_tick_ms_compiled": float(np.median(np.asarray(stC.build_s) + np.asarray(stC.solve_s)) * 1e3),
        "overhead_ratio_compiled": float(wallC / bareC),
        "overhead_ratio_closed_loop": float(np.median(ratios)),
        "overhead_ratio_closed_loop_rounds": {"median": float(np.median(ratios)), "min": float(min(ratios)),
                                              "max": float(max(ratios)), "values": [float(r) for r in ratios]},
        "mpc_tick_ms_closed_loop": float(np.median(ticks)),
        "mpc_tick_ms_closed_loop_rounds": [float(t) for t in ticks],
        "ldp_overhead_ratio_closed_loop": float(np.median(ratios_ldp)),
        "ldp_overhead_ratio_closed_loop_rounds": [float(r) for r in ratios_ldp],
        "ldp_mpc_tick_ms_closed_loop": float(np.median(ticks_ldp)),
        "ldp_mpc_tick_ms_closed_loop_rounds": [float(t) for t in ticks_ldp],
        **{f"{'ldp_' if form == 'ldp' else ''}{key}_one_blas_thread": float(np.median(arms[(form, 1)][i]))
           for form in ("qp", "ldp")
           for i, key in enumerate(("overhead_ratio_closed_loop", "mpc_tick_ms_closed_loop"))},
        "mpc_tick_ms_osqp": solvers["osqp"]["tick_ms"],
        "mpc_tick_ms_proxsuite": solvers["proxsuite"]["tick_ms"],
        "solvers_on_recorded_qps": solvers,
        "qps_compared": len(rec.problems),
        "overhead_ratio": float(wallN / bareN),
        "closed_loop_s": float(wallN),
        "bare_mujoco_s": float(bareN),
        "realtime_factor_1": float(taus1.shape[0] * 1e-3 / wall1),
        f"realtime_factor_{num_worlds}": float(num_worlds * seconds / wallN),
        "bare_realtime_factor_" + str(num_worlds): float(num_worlds * seconds / bareN),
        "num_worlds": num_worlds,
        "simulated_seconds": seconds,
        "residual_dynamics": residual_cost(num_worlds, min(seconds, 0.5)),
    }

"""Closed-loop smoke tests with physical thresholds (short, flat ground)."""

from dataclasses import replace

import numpy as np
import pytest

from resloco.control.controller import ControllerConfig
from resloco.experiments.episode import EpisodeConfig, run_episodes
from resloco.experiments.evaluate import eval_set
from resloco.planning.gait import GaitConfig
from resloco.robots import go1


def test_trot_three_seconds_without_falling_and_moves_forward():
    res = run_episodes([EpisodeConfig(cmd=(0.5, 0.0, 0.0), duration=3.0)])[0]
    s, tr = res["summary"], res["trace"]
    assert s["success"], s
    assert s["mpc_failures"] == 0
    late = tr["t"] > 1.5
    assert np.mean(tr["v_h"][late, 0]) > 0.35  # tracks the 0.5 m/s command to within 30 %
    assert np.max(np.abs(tr["rpy"][:, :2])) < 0.15
    assert np.all(tr["p"][:, 2] > 0.22)
    # the gait really trots: diagonal pairs share contact state
    np.testing.assert_array_equal(tr["stance"][:, 0], tr["stance"][:, 3])
    assert 0.3 < tr["stance"][:, 0].mean() < 0.7


@pytest.mark.parametrize("estimator", ["ground-truth", "kf"])
def test_standing_still(estimator):
    cfg = ControllerConfig(gait=GaitConfig("stand"))
    res = run_episodes([EpisodeConfig(cmd=(0.0, 0.0, 0.0), duration=2.0)], ctrl_cfg=cfg, estimator=estimator)[0]
    s, tr = res["summary"], res["trace"]
    assert s["success"]
    late = tr["t"] > 1.0
    drift = np.linalg.norm(tr["p"][late][-1, :2] - tr["p"][0, :2])
    assert drift < 0.03
    height = tr["p"][late, 2]
    assert np.all(np.abs(height - go1.NOMINAL_HEIGHT) < 0.03)
    assert s["rms_vel_error"] < 0.02


def test_batch_worlds_are_independent():
    """Two identical worlds in one batch give the same trajectory as one world alone."""
    one = run_episodes([EpisodeConfig(duration=1.0)])[0]["trace"]
    two = run_episodes([EpisodeConfig(duration=1.0), EpisodeConfig(duration=1.0, cmd=(0.0, 0.3, 0.0))])
    np.testing.assert_allclose(two[0]["trace"]["p"], one["p"], atol=1e-9)
    assert not np.allclose(two[1]["trace"]["p"], one["p"])


def test_faster_trot_holds_one_and_a_half_metres_per_second():
    """With a 0.2 / 0.2 s trot the nominal controller reaches and holds 1.5 m/s (the paper's 0.3 s stance
    would sweep the feet past the knee limit at this speed)."""

    c0 = ControllerConfig()
    fast = replace(c0, gait=replace(c0.gait, t_stance=0.2, t_swing=0.2))
    ep = EpisodeConfig(cmd=(1.5, 0.0, 0.0), duration=4.0, cmd_ramp=1.0)
    res = run_episodes([ep], ctrl_cfg=fast)[0]
    s, tr = res["summary"], res["trace"]
    assert s["success"]
    late = tr["t"] > 2.5
    assert abs(tr["v_h"][late, 0].mean() - 1.5) < 0.15


def test_tilted_dropped_start_settles_level_then_walks():
    """Table I's worst start: 15° roll and pitch, 10 cm above the nominal height. The robot lands,
    stays on four feet until level, then trots; the residual stays off while it settles."""
    ep = EpisodeConfig(cmd=(0.5, 0.0, 0.0), duration=3.0, init_rpy=(0.26, -0.26, 0.0), init_dz=0.1)
    res = run_episodes([ep], controller="res-dyn")[0]
    s, tr = res["summary"], res["trace"]
    assert s["success"], s
    four = tr["stance"].all(axis=1)
    start = np.argmin(four)  # first sample with a foot in swing: the trot began
    assert 0.3 <= tr["t"][start] <= 1.0 + 0.02
    assert np.abs(tr["rpy"][start, :2]).max() < 0.08  # it began level (settle_tilt 0.05 at 1 kHz)
    assert np.all(tr["f_res"][:start] == 0.0)
    late = tr["t"] > 2.0
    assert np.mean(tr["v_h"][late, 0]) > 0.3
    assert np.abs(tr["rpy"][late, :2]).max() < 0.15


def test_phase_residual_speeds_up_the_whole_plan(tmp_path):
    """A constant phase residual (1.3x the nominal rate) is a faster gait for every planner: the robot
    holds 1.5 m/s, which the nominal 0.3 s trot cannot (it falls within 2 s)."""
    from resloco.residual.footstep import write_constant_policy

    pol = write_constant_policy(str(tmp_path / "phase.pt"), phase_action=0.5)
    ep = EpisodeConfig(cmd=(1.5, 0.0, 0.0), duration=4.0, cmd_ramp=1.0)
    res = run_episodes([ep], controller="res-all", policy=pol)[0]
    s, tr = res["summary"], res["trace"]
    assert s["success"], s
    late = tr["t"] > 2.5
    assert abs(tr["v_h"][late, 0].mean() - 1.5) < 0.2
    stance = tr["stance"][tr["t"] > 1.5, 0].astype(int)
    starts = np.flatnonzero(np.diff(stance) == 1)
    period = np.diff(starts).mean() * 0.01  # traces at 100 Hz
    assert period == pytest.approx(0.6 / 1.3, abs=0.03)


@pytest.mark.parametrize("vy", [0.5, -0.5])
def test_walks_sideways_without_lag(vy):
    """±0.5 m/s sideways: the mean lateral velocity is within 0.05 m/s of the command (the LIP neutral
    point and the integrated position reference) and the sagittal sway stays small."""
    res = run_episodes([EpisodeConfig(cmd=(0.0, vy, 0.0), duration=4.0)])[0]
    s, tr = res["summary"], res["trace"]
    assert s["success"], s
    late = tr["t"] > 2.0
    assert abs(tr["v_h"][late, 1].mean() - vy) < 0.05
    assert np.sqrt(np.mean(tr["v_h"][late, 0] ** 2)) < 0.12


def test_residual_dynamics_holds_a_head_payload_in_place():
    """6 kg on the head (0.25 m ahead of the trunk origin), trotting in place: with the analytic residual
    the robot neither falls nor creeps forward (mean planar speed < 0.05 m/s) and keeps its pitch."""
    from resloco.sim.world import WorldConfig

    world = WorldConfig(payload_mass=6.0, payload_pos=(0.25, 0.0, 0.05), payload_at=1.0)
    res = run_episodes([EpisodeConfig(world=world, cmd=(0.0, 0.0, 0.0), duration=5.0)], controller="res-dyn")[0]
    s, tr = res["summary"], res["trace"]
    assert s["success"], s
    sel = np.flatnonzero(tr["t"] >= 2.0)
    drift = np.linalg.norm(tr["p"][sel[-1], :2] - tr["p"][sel[0], :2]) / (tr["t"][sel[-1]] - tr["t"][sel[0]])
    assert drift < 0.05
    assert np.abs(tr["rpy"][sel, 1]).max() < 0.1


def test_table_three_command_holds_on_flat_ground():
    """1 m/s while turning at 1 rad/s (the paper's Table III command): no fall, and the reference turning
    with the command keeps the centripetal lag small (mean v_y error < 0.1 m/s)."""
    res = run_episodes([EpisodeConfig(cmd=(1.0, 0.0, 1.0), duration=5.0)])[0]
    s, tr = res["summary"], res["trace"]
    assert s["success"], s
    late = tr["t"] > 2.0
    assert abs(tr["v_h"][late, 1].mean()) < 0.1
    assert abs(tr["omega"][late, 2].mean() - 1.0) < 0.05


@pytest.mark.parametrize("controller", ["vanilla-mpc", "res-dyn"])
def test_episodes_on_the_compiled_and_the_numpy_leg_loop_agree(controller):
    """run_episodes steps the same ClosedLoop as training: its compiled leg loop follows the numpy one
    through settling, the ramp and the first trot steps (a floating-point order apart, not bitwise)."""
    eps = [EpisodeConfig(cmd=(0.6, 0.2, 0.3), duration=1.0), EpisodeConfig(cmd=(-0.3, 0.0, -0.5), duration=0.6)]
    fast = run_episodes(eps, controller=controller, leg_loop="compiled")
    slow = run_episodes(eps, controller=controller, leg_loop="numpy")
    for a, b in zip(fast, slow):
        assert a["trace"]["t"].shape == b["trace"]["t"].shape
        np.testing.assert_allclose(a["trace"]["p"], b["trace"]["p"], atol=1e-6)
        assert a["summary"]["success"] and b["summary"]["success"]
    tr = fast[1]["trace"]
    assert len(tr["t"]) == 100 and np.isclose(tr["t"][0], 0.01)  # 100 Hz samples over the batch's 1 s
    after = tr["t"] > 0.6 + 1e-9  # the shorter episode ended at 0.6 s: its world is no longer stepped
    assert np.ptp(tr["p"][after], axis=0).max() == 0.0 and np.ptp(tr["p"][~after], axis=0).max() > 0.01
    assert np.linalg.norm(fast[0]["trace"]["p"][-1, :2] - fast[0]["trace"]["p"][0, :2]) > 0.1


def test_closed_loop_falls_back_to_numpy_and_freezes_inactive_worlds():
    from resloco.closed_loop import ClosedLoop
    from resloco.controllers import make_controller
    from resloco.sim.batch import BatchSim
    from resloco.sim.world import WorldConfig

    for estimator, leg_loop in (("kf", "compiled"), ("ground-truth", "compiled"), ("ground-truth", "numpy")):
        sim = BatchSim([WorldConfig(), WorldConfig()])
        sim.reset()
        ctl = make_controller("res-dyn", 2)
        loop = ClosedLoop(sim, ctl, estimator, leg_loop)
        assert (loop.fused is None) == (estimator == "kf" or leg_loop == "numpy"), (estimator, leg_loop)
        if estimator == "kf":
            assert "state source" in loop.why_numpy
        loop.reset()
        cmd = np.tile([0.3, 0.0, 0.0], (2, 1))
        frozen = sim.qpos[1].copy()
        for _ in range(20):
            loop.advance(loop.command(cmd, 0.5), active=np.array([True, False]))
            loop.observe()
        np.testing.assert_array_equal(sim.qpos[1], frozen)
        assert sim.t[1] == 0.0 and abs(sim.t[0] - 0.2) < 1e-9
    with pytest.raises(ValueError, match="leg loop 'fast' is not known; allowed: compiled, numpy"):
        ClosedLoop(sim, ctl, "ground-truth", "fast")


def test_one_exit_rule_heightfields_have_an_edge_flat_ground_does_not():
    from resloco.closed_loop import EXIT_MARGIN, ClosedLoop
    from resloco.controllers import make_controller
    from resloco.sim.batch import BatchSim
    from resloco.sim.terrain import TerrainConfig
    from resloco.sim.world import WorldConfig

    rough = TerrainConfig(kind="rough", size=3.0)
    sim = BatchSim([WorldConfig(), WorldConfig(terrain=rough), WorldConfig(terrain=rough)])
    sim.reset()
    loop = ClosedLoop(sim, make_controller("vanilla-mpc", 3), "ground-truth", "numpy")
    st = loop.reset()
    st.p_w[:, 0] = [100.0, 3.0 - EXIT_MARGIN + 0.01, 3.0 - EXIT_MARGIN - 0.01]
    _, _, off = loop.status(st)
    np.testing.assert_array_equal(off, [False, True, False])


def test_compiled_leg_loop_torque_log_replays_the_run():
    """The torques the compiled loop logs are the ones it applied: replaying them with bare mj_step from
    a snapshot of the worlds reproduces the final state bit for bit (the bench's bare baseline)."""
    import copy

    import mujoco

    from resloco.benchmarks import _compiled_loop

    wall, taus, ctl, worlds, final = _compiled_loop(2, 0.1, warmup=0.6)
    assert taus.shape == (100, 2, 12) and np.abs(taus).max() > 1.0
    start = np.array([d.qpos.copy() for _, d in worlds])
    replay = [(m, copy.copy(d)) for m, d in worlds]
    for tau in taus:
        for i, (m, d) in enumerate(replay):
            d.ctrl[:] = tau[i]
            mujoco.mj_step(m, d)
    np.testing.assert_array_equal(np.array([d.qpos for _, d in replay]), final)
    assert np.abs(final[:, 0] - start[:, 0]).min() > 0.005  # the robots walked during the logged period


def test_blind_footholds_stay_on_flat_ground_through_late_touchdowns():
    # held-out episode 24 (seed 1000): flat plane, friction 0.4, 4.5 kg, a fast diagonal command; π_RF's
    # late touchdowns used to raise the blind footholds' ground estimate step after step (one foot's
    # target 0.1 m up by 3 s, a fall at 3.3 s). The ground is taken at lift-off, where the foot stood.
    ep = replace(eval_set(1000, 25, 10.0)[24], duration=3.5)
    assert ep.world.terrain.is_flat
    res = run_episodes([ep], "res-all")[0]
    tr = res["trace"]
    assert res["summary"]["success"]
    late = tr["t"] > 1.0
    assert np.abs(tr["heuristic"][late][..., 2] - go1.FOOT_RADIUS).max() < 0.03


def _contact_forces_by_mujoco(w) -> np.ndarray:
    """The oracle: mj_contactForce per foot-ground contact, rotated to the world, summed per foot."""
    import mujoco

    out, f6 = np.zeros((4, 3)), np.zeros(6)
    for c in range(w.data.ncon):
        con = w.data.contact[c]
        for side, sign in ((0, -1.0), (1, 1.0)):
            hit = np.flatnonzero(w.foot_geoms == con.geom[side])
            if hit.size and con.geom[1 - side] in w.ground_geoms:
                mujoco.mj_contactForce(w.model, w.data, c, f6)
                out[hit[0]] += sign * (con.frame.reshape(3, 3).T @ f6[:3])
    return out


@pytest.mark.parametrize("cone", ["elliptic", "pyramidal"])
def test_foot_contact_forces_match_mujoco_per_contact(cone):
    """The feet's measured ground forces while trotting on rough ground carry the weight (about m g in
    total, each foot's pushing up) and equal MuJoCo's mj_contactForce, contact by contact."""
    from resloco.closed_loop import ClosedLoop
    from resloco.control.controller import Controller
    from resloco.sim.batch import BatchSim
    from resloco.sim.terrain import TerrainConfig
    from resloco.sim.world import WorldConfig

    sim = BatchSim([WorldConfig(cone=cone), WorldConfig(cone=cone, terrain=TerrainConfig("rough", 0.06, seed=2))])
    sim.reset()
    ctl = Controller(2)
    loop = ClosedLoop(sim, ctl)
    loop.reset()
    totals = []
    for k in range(150):
        loop.advance(np.array([[0.5, 0.0, 0.0]] * 2))
        loop.observe()
        if k >= 50:  # after settling, every period's last tick
            f = sim.foot_contact_forces()
            for i, w in enumerate(sim.worlds):
                np.testing.assert_allclose(f[i], _contact_forces_by_mujoco(w), rtol=1e-12, atol=1e-9)
            assert np.all(f[..., 2] > -1e-6)
            totals.append(f[..., 2].sum(axis=1))
    weight = sim.worlds[0].model.body_mass.sum() * 9.81
    np.testing.assert_allclose(np.mean(totals, axis=0), weight, rtol=0.15)

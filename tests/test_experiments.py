import numpy as np
import pytest

from resloco.experiments.robustness import RobustnessScenario, phase_table
from resloco.sim.world import Push


def test_phase_table_marks_the_phase_of_the_fall():
    sc = RobustnessScenario()
    t = np.arange(0, sc.duration, 0.01)
    rpy = np.zeros((len(t), 3))
    rpy[:, 0] = 0.02
    tr = {"t": t, "rpy": rpy}
    assert phase_table(tr, {"fall_time": None}, sc) == {"A": "0.0200", "B": "0.0200", "C": "0.0200"}
    fell_b = phase_table(tr, {"fall_time": sc.t_payload + 1.0}, sc)
    assert fell_b == {"A": "0.0200", "B": "failed", "C": "-"}
    fell_c = phase_table(tr, {"fall_time": sc.t_pushes[0] + 1.0}, sc)
    assert fell_c["C"] == "failed" and fell_c["B"] == "0.0200"


def test_pushes_of_the_scenario():
    sc = RobustnessScenario(push_force=50.0)
    pushes = sc.pushes()
    assert [p.force for p in pushes] == [(0.0, 50.0, 0.0), (0.0, -50.0, 0.0), (50.0, 0.0, 0.0), (-50.0, 0.0, 0.0)]
    assert Push.parse("4,0,60,0,0.1") == Push(4.0, (0.0, 60.0, 0.0), 0.1)
    with pytest.raises(ValueError, match="4,0"):
        Push.parse("4,0")


def test_factor_rows_rebuild_the_eval_set():
    from resloco.experiments.evaluate import eval_set
    from resloco.experiments.factors import FACTORS, with_factors

    eps = eval_set(1000, 6)
    assert [with_factors(e, tuple(FACTORS)) for e in eps] == eps  # all put back: the eval set itself
    clean = [with_factors(e, ()) for e in eps]
    assert all(c.init_rpy == (0.0, 0.0, 0.0) and c.world.payload_mass == 0.0 and c.world.terrain.is_flat
               and c.world.friction == 0.8 for c in clean)
    assert np.allclose([c.cmd for c in clean], 0.5 * np.array([e.cmd for e in eps]))
    one = with_factors(eps[0], ("friction",))
    assert one.world.friction == eps[0].world.friction and one.init_dz == 0.0
    with pytest.raises(ValueError, match="factor 'wind' is not known"):
        with_factors(eps[0], ("wind",))


def test_eval_set_with_the_training_disturbances():
    from resloco.experiments.evaluate import eval_set

    plain, dist = eval_set(1000, 30), eval_set(1000, 30, disturbances="train")
    assert dist == eval_set(1000, 30, disturbances="train")  # seeded
    assert all(e.world.pushes == () and e.world.payload_pos == (0.0, 0.0, 0.05) for e in plain)
    # the same Table I draws, with the pushes and payload positions added
    assert [(e.cmd, e.world.terrain, e.world.payload_mass) for e in dist] == \
        [(e.cmd, e.world.terrain, e.world.payload_mass) for e in plain]
    pushes = [p for e in dist for p in e.world.pushes]
    assert 20 < len(pushes) < 70  # 0-3 per episode, 1.5 on average
    assert all(np.hypot(*p.force[:2]) <= 80.0 and 0.1 <= p.duration <= 0.3 and 1.8 <= p.time <= 10.0
               for p in pushes)
    pos = np.array([e.world.payload_pos for e in dist])
    assert np.abs(pos[:, 0]).max() <= 0.25 and np.abs(pos[:, 1]).max() <= 0.10 and np.abs(pos[:, 0]).max() > 0.1
    with pytest.raises(ValueError, match="'wind' is not known; allowed: none, train"):
        eval_set(1000, 2, disturbances="wind")


def test_eval_jobs_do_not_change_results(tmp_path):
    from resloco.experiments.evaluate import evaluate

    kw = dict(controllers=("vanilla-mpc",), n=2, batch=1, duration=1.2)
    one = evaluate(out=str(tmp_path / "a"), jobs=1, **kw)["vanilla-mpc"]
    two = evaluate(out=str(tmp_path / "b"), jobs=2, **kw)["vanilla-mpc"]
    strip = lambda r: [{k: v for k, v in s.items() if k not in ("realtime_factor", "mpc_solve_ms", "mpc_build_ms")}  # noqa: E731
                       for s in r["episodes"]]
    assert strip(one) == strip(two)
    assert len(one["episodes"]) == 2 and set(one["success_by_abs_vx"]) == {"0-0.7", "0.7-1.2", "1.2-inf"}
    # overall, speed, fast-by-direction and terrain tables
    assert (tmp_path / "b" / "eval.md").read_text().count("vanilla-mpc") == 4


def test_success_by_terrain_counts_each_kind():
    from resloco.experiments.evaluate import variant_stats

    summ = [{"success": ok, "success_strict": ok, "rms_vel_error": 0.1} for ok in (True, False, True, True)]
    r = variant_stats(summ, np.zeros(4), ["flat", "flat", "rough", "stepped"])
    assert r["success_by_terrain"] == {"flat": 0.5, "rough": 1.0, "stepped": 1.0}
    assert "success_by_terrain" not in variant_stats(summ, np.zeros(4))


def test_fast_commands_are_split_by_direction():
    from resloco.experiments.evaluate import eval_markdown, variant_stats

    summ = [{"success": ok, "success_strict": ok, "rms_vel_error": 0.1} for ok in (True, False, True, False, True)]
    vx = np.array([1.5, 1.9, -1.3, -2.0, 0.5])
    r = variant_stats(summ, np.abs(vx), vx_signed=vx)
    assert r["success_fast_by_direction"] == {"forward": 0.5, "backward": 0.5}
    r2 = variant_stats([dict(s, success=i != 1) for i, s in enumerate(summ)], np.abs(vx), vx_signed=vx)
    assert r2["success_fast_by_direction"] == {"forward": 0.5, "backward": 1.0}
    md = eval_markdown({"a": r2}, {}, np.abs(vx), "head", vx_signed=vx)
    assert "| controller | forward (2) | backward (2) |" in md and "| a | 50 % | 100 % |" in md


def test_paired_comparison_counts_discordant_episodes():
    from resloco.experiments.evaluate import paired_comparisons, sign_test_p

    def ep(oks, strict=None):
        strict = oks if strict is None else strict
        return {"episodes": [{"success": o, "success_strict": s} for o, s in zip(oks, strict)]}

    res = {"a": ep([True, False, False, True]), "b": ep([True, True, True, False], [False, True, False, False])}
    c = paired_comparisons(res)["b"]
    assert (c["only_this"], c["only_first"]) == (2, 1)
    assert (c["only_this_strict"], c["only_first_strict"]) == (1, 2)
    assert sign_test_p(2, 1) == 1.0
    assert sign_test_p(10, 0) == pytest.approx(2 / 1024)
    assert paired_comparisons({"a": ep([True])}) == {}
    # the RMS error over the episodes both survived (episodes 0 and 3 here), the others left out
    rms = {"a": [0.2, 9.0, 9.0, 0.4], "b": [0.3, 0.1, 0.1, 0.2]}
    oks = ep([True, False, True, True])["episodes"]
    res = {k: {"episodes": [dict(e, rms_vel_error=r) for e, r in zip(oks, rms[k])]} for k in ("a", "b")}
    res["b"]["episodes"][2]["success"] = False
    c = paired_comparisons(res)["b"]
    assert c["both_success"] == 2 and c["lower_this_both"] == 1
    assert c["rms_this_both"] == pytest.approx(0.25) and c["rms_first_both"] == pytest.approx(0.3)
    assert paired_comparisons({"a": ep([False]), "b": ep([True])})["b"]["rms_this_both"] is None


def test_push_sequence_variants_are_seeded_shuffles_of_the_scenario():
    from resloco.experiments.robustness import RobustnessScenario

    sc = RobustnessScenario()
    assert sc.variant(0) is sc
    vs = [sc.variant(k) for k in range(1, 6)]
    assert vs[0] == sc.variant(1)  # seeded
    for v in vs:
        assert sorted(v.directions) == sorted(sc.directions)
        assert 0.8 * sc.push_force <= v.push_force <= 1.2 * sc.push_force
        assert v.t_pushes == sc.t_pushes and v.payload_mass == sc.payload_mass
    assert len({v.directions for v in vs}) > 1 and len({v.push_force for v in vs}) == 5


def test_heldout_variants_are_not_the_validation_ones_and_their_interval_is_wilsons():
    from resloco.experiments.robustness import HELDOUT_FIRST, RobustnessScenario, wilson
    from resloco.learn.config import TrainConfig

    sc = RobustnessScenario()
    val = {sc.variant(k) for k in range(1, TrainConfig().val_table2 + 1)}
    held = {sc.variant(k) for k in range(HELDOUT_FIRST, HELDOUT_FIRST + 20)}
    assert len(held) == 20 and not val & held
    # the textbook value: 8 of 10 gives 0.490-0.943; the interval always holds the point estimate
    lo, hi = wilson(8, 10)
    assert (round(lo, 3), round(hi, 3)) == (0.490, 0.943)
    for k in range(21):
        lo, hi = wilson(k, 20)
        assert 0.0 <= lo <= k / 20 <= hi <= 1.0
    assert wilson(0, 20)[0] == 0.0 and wilson(20, 20)[1] == 1.0


def _gait_trace(stance_times, dt=0.01, t_end=4.0):
    """A synthetic 100 Hz trace: leg 0 in stance over the given (start, end) intervals, leg 1 opposite."""
    t = np.arange(0.0, t_end, dt)
    st = np.zeros((t.size, 4), bool)
    for a, b in stance_times:
        st[(t >= a - 1e-9) & (t < b - 1e-9), 0] = True
    st[:, 3] = st[:, 0]
    st[:, 1] = st[:, 2] = ~st[:, 0]
    return {"t": t, "stance": st, "dp_res": np.zeros((t.size, 4, 3)), "dphi": np.zeros((t.size, 4))}


def test_push_reactions_measure_the_stance_change_and_the_foothold_residual():
    from resloco.experiments.robustness import RobustnessScenario, reactions, stance_segments

    # 0.3 s stances until 2.1 s, then one of 0.2 s right after the push at 2.15 s
    iv = [(0.3 + 0.6 * k, 0.6 + 0.6 * k) for k in range(3)] + [(2.2, 2.4), (2.7, 3.0)]
    tr = _gait_trace(iv)
    segs = stance_segments(tr)
    got = {(round(s, 3), round(d, 3)) for s, d in segs}
    assert {(0.9, 0.3), (1.5, 0.3), (2.2, 0.2), (2.4, 0.3)} <= got  # legs 0/3 and legs 1/2
    assert all(s > 0 for s, _ in segs) and (0.0, 0.3) not in got  # the cut first segment is left out
    tr["dp_res"][(tr["t"] >= 2.25) & (tr["t"] < 2.3), 2, :2] = (0.03, 0.04)  # 5 cm on one leg
    sc = RobustnessScenario(t_payload=2.0, t_pushes=(2.15,), duration=4.0)
    r = reactions(tr, sc)
    assert r["stance_A"] == pytest.approx(0.3)
    p = r["pushes"][0]
    assert p["stance_change"] == pytest.approx(0.2 / 0.3 - 1.0)
    assert p["max_dp_xy"] == pytest.approx(0.05)
    assert r["rms_dp_xy_A"] == 0.0


def test_payload_cells_read_m_p_as_the_trunk_total_mass():
    from resloco.experiments.ablation import ablation_set, payload_for, table3_train_ranges, trunk_mass

    m = trunk_mass()
    assert m == pytest.approx(5.204, abs=0.01)
    assert payload_for(1.75) == pytest.approx(0.75 * m) and payload_for(1.0, trunk=4.0) == 0.0
    eps = ablation_set(2.0, n=3)
    assert all(e.world.payload_mass == pytest.approx(m) for e in eps)
    assert all(e.world.terrain.kind == "rough" and e.world.terrain.height == 0.2 for e in eps)
    assert all(e.cmd == (1.0, 0.0, 1.0) for e in eps)
    # the cells share their draws: only the payload differs
    other = ablation_set(1.75, n=3)
    assert [e.world.friction for e in eps] == [e.world.friction for e in other]
    r = table3_train_ranges()
    assert r.payload_mass == pytest.approx((-0.1 * m, 0.8 * m)) and r.bumpiness == (0.0, 0.2)


def test_ablation_takes_each_learned_row_from_its_table3_run(tmp_path, monkeypatch):
    from resloco.controllers import CONTROLLERS
    from resloco.experiments import ablation, evaluate

    for name in ("phase", "res-all"):
        d = tmp_path / name / "seed1"
        d.mkdir(parents=True)
        (d / "checkpoint.pt").write_bytes(b"")
    (tmp_path / "fpos-phase" / "seed0").mkdir(parents=True)  # a run without a checkpoint is not used
    pol = ablation.table3_policies(str(tmp_path), seed=1)
    assert pol == {"phase": str(tmp_path / "phase" / "seed1" / "checkpoint.pt"),
                   "res-all": str(tmp_path / "res-all" / "seed1" / "checkpoint.pt")}
    assert ablation.table3_policies(str(tmp_path), seed=0) == {} and ablation.table3_policies(None) == {}
    monkeypatch.setattr(ablation, "available_controllers", lambda: CONTROLLERS)  # nothing shipped
    rows = ablation.table3_controllers(pol)
    # the paper's row order, the model-based rows always, phase because it has a run, fpos-phase not
    assert rows == ["res-all", "phase", "vanilla-mpc", "resdyn-window", "res-dyn", "res-const"]
    # run_variants hands each controller its own checkpoint, the others the common one
    seen = []
    monkeypatch.setattr(evaluate, "_run_batch", lambda task: seen.append((task[0][0], task[2])) or [{}] * len(task[1]))
    eps = ablation.ablation_set(2.0, n=2)
    evaluate.run_variants(["phase", "res-all:learned", "vanilla-mpc"], eps, policy="common.pt", policies=pol, batch=2)
    assert seen == [("phase", pol["phase"]), ("res-all", pol["res-all"]), ("vanilla-mpc", "common.pt")]


def _fake_ablation(folder, rows: dict, policies: dict, episodes: int = 4) -> None:
    """An ablation.json with the given per-controller success lists (the same in every cell)."""
    import numpy as np

    from resloco.experiments.evaluate import variant_stats
    from resloco.files import write_json

    def stats(ok):
        return variant_stats([{"success": bool(o), "success_strict": bool(o) and i % 2 == 0,
                               "rms_vel_error": 0.2 + 0.01 * i} for i, o in enumerate(ok)], np.ones(len(ok)))

    cells = {k: {"payload_kg": 1.0, "stats": {c: stats(ok) for c, ok in rows.items()}} for k in ("1.75", "2")}
    write_json(str(folder / "ablation.json"),
               {"cells": cells, "episodes": episodes, "seed": 3000, "policies": policies})


def test_ablation_merge_pairs_each_training_seed_with_res_all_of_the_same_seed(tmp_path):
    import json

    from resloco.cli import main

    runs = "checkpoints/learning"
    p = {f"{n}{s}": f"{runs}/{n}/seed{s}/checkpoint.pt" for n in ("res-all", "phase") for s in (0, 1)}
    a, b, c, d = (tmp_path / x for x in "abcd")
    for f in (a, b, c, d):
        f.mkdir()
    _fake_ablation(a, {"vanilla-mpc": [0, 0, 0, 1], "res-all": [1, 1, 1, 1]}, {"res-all": None})  # shipped res-all
    _fake_ablation(b, {"res-all": [1, 1, 1, 0], "phase": [1, 0, 0, 0]},
                   {"res-all": p["res-all0"], "phase": p["phase0"]})
    _fake_ablation(c, {"res-all": [1, 1, 0, 0], "phase": [0, 1, 1, 1]},
                   {"res-all": p["res-all1"], "phase": p["phase1"]})
    # res-all seed 0 again, one episode flipped: a copy, not a third seed
    _fake_ablation(d, {"res-all": [1, 1, 1, 1]}, {"res-all": p["res-all0"]})
    out = tmp_path / "m"
    assert main(["experiment", "ablation", "--merge", ",".join(map(str, (a, b, c, d))), "--out", str(out)]) == 0
    r = json.loads((out / "ablation_seeds.json").read_text())
    rows = r["rows"]
    assert list(rows) == ["res-all", "phase", "vanilla-mpc"]  # the paper's row order
    assert rows["res-all"]["seeds"] == rows["phase"]["seeds"] == [0, 1] and rows["vanilla-mpc"]["seeds"] == [None]
    cell = rows["phase"]["cells"]["2"]
    assert cell["success_rate"] == pytest.approx((0.25 + 0.75) / 2)
    assert cell["per_seed"]["0"]["success_rate"] == 0.25 and cell["per_seed"]["1"]["success_rate"] == 0.75
    # seed 0 against res-all seed 0 of its own run (b), seed 1 against res-all seed 1
    assert (cell["paired_vs_res_all"]["0/0"]["only_this"], cell["paired_vs_res_all"]["0/0"]["only_first"]) == (0, 2)
    assert (cell["paired_vs_res_all"]["1/1"]["only_this"], cell["paired_vs_res_all"]["1/1"]["only_first"]) == (2, 1)
    # a model-based row is paired against every res-all seed
    assert set(rows["vanilla-mpc"]["cells"]["2"]["paired_vs_res_all"]) == {"-/0", "-/1"}
    across = cell["paired_across_seeds"]["0/1"]
    assert (across["only_this"], across["only_first"]) == (1, 3)
    assert r["flips"] == {"res-all seed 0": 1} and len(r["left_out"]) == 1 and "shipped" in r["left_out"][0]
    assert r["ordering"]["2"]["highest_success"] == ["res-all"]
    md = (out / "table3.md").read_text()
    assert "| phase | 0, 1 |" in md and "[25, 75]" in md and "0.277 (39%)" in md
    # runs on other episodes are refused, in one line
    _fake_ablation(d, {"res-all": [1, 1]}, {"res-all": p["res-all0"]}, episodes=2)
    assert main(["experiment", "ablation", "--merge", f"{b},{d}", "--out", str(out)]) == 2


def test_ablation_and_weights_quick_modes_write_their_tables(tmp_path):
    import json

    from resloco.cli import main

    out = tmp_path / "ab"
    code = main(["experiment", "ablation", "--quick", "--episodes", "2", "--controllers", "vanilla-mpc,resdyn-window",
                 "--jobs", "1", "--out", str(out)])
    assert code == 0
    md = (out / "table3.md").read_text()
    assert "| vanilla-mpc |" in md and "0.314 (41%)" in md and "slope median" in md
    res = json.loads((out / "ablation.json").read_text())
    assert set(res["cells"]) == {"1.75", "2", "2.25"}
    for cell in res["cells"].values():
        assert len(cell["stats"]["resdyn-window"]["episodes"]) == 2
    out = tmp_path / "w"
    code = main(["experiment", "weights", "--quick", "--episodes", "1", "--controllers", "vanilla-mpc", "--jobs", "1",
                 "--out", str(out)])
    assert code == 0
    grid = json.loads((out / "weights.json").read_text())["grid"]["vanilla-mpc"]
    assert len(grid) == 9 and (out / "fig5.png").stat().st_size > 0


def test_episode_mpc_weights_reach_the_mpc():
    from resloco.experiments.episode import EpisodeConfig, run_episodes

    base = EpisodeConfig(cmd=(0.5, 0.0, 0.0), duration=1.5)
    a = run_episodes([base, EpisodeConfig(cmd=(0.5, 0.0, 0.0), duration=1.5, mpc_weights=(30, 30, 0.1, 0.1))])
    # the same episode with other weights plans other forces
    assert not np.allclose(a[0]["trace"]["u"], a[1]["trace"]["u"])
    one = run_episodes([base])[0]
    np.testing.assert_allclose(one["trace"]["u"], a[0]["trace"]["u"], atol=1e-9)


def test_soak_runs_every_controller_and_records_what_breaks(tmp_path):
    import json

    from resloco.cli import main
    from resloco.controllers import CONTROLLERS
    from resloco.experiments.soak import _soak_batch, soak_set

    items = soak_set(10, duration=0.5)
    assert {c for c, _, _ in items} == set(CONTROLLERS) and {e for _, e, _ in items} == {"ground-truth", "kf"}
    assert main(["soak", "--episodes", "5", "--duration", "0.5", "--jobs", "1", "--out", str(tmp_path)]) == 0
    s = json.loads((tmp_path / "soak.json").read_text())
    assert s["crashes"] == 0 and s["nonfinite_torque_episodes"] == 0
    assert sum(c["episodes"] for c in s["per_controller"].values()) == 5
    # a batch that raises is recorded, not raised
    bad = _soak_batch((("no-such-controller", "kf"), [0], [items[0][2]]))
    assert bad[0]["crash"].startswith("ValueError")


def test_ood_quick_mode_writes_its_table_and_figure(tmp_path):
    import json

    from resloco.cli import main

    out = tmp_path / "ood"
    code = main(["experiment", "ood", "--quick", "--episodes", "2", "--controllers", "vanilla-mpc", "--jobs", "1",
                 "--out", str(out)])
    assert code == 0
    res = json.loads((out / "ood.json").read_text())
    assert set(res["cells"]) == {"0", "1.5", "3"} and res["legs"] == ["FR", "RR"]
    assert all(len(c["vanilla-mpc"]["episodes"]) == 2 for c in res["cells"].values())
    assert "| vanilla-mpc |" in (out / "ood.md").read_text() and (out / "fig6.png").stat().st_size > 0
    cell = res["cells"]["3"]["vanilla-mpc"]
    base = res["cells"]["0"]["vanilla-mpc"]["rms_vel_error_success_mean"]
    if cell["rms_vel_error_success_mean"] is not None and base is not None:
        assert cell["rms_vel_error_change"] == pytest.approx(cell["rms_vel_error_success_mean"] - base)
    traces = np.load(out / "ood_traces.npz")
    v, t = traces["vanilla-mpc|3|v"], traces["vanilla-mpc|3|t"]
    assert v.shape == (len(t), 2) and t[-1] == pytest.approx(3.0)  # the quick mode's 3 s
    assert np.abs(traces["vanilla-mpc|0|v"][-50:, 0] - 0.6).mean() < 0.3  # walks towards the command
    assert (out / "fig6_traces.png").stat().st_size > 0
    assert res["paired_vs_res_all"] == {}  # no res-all to pair with
    # with res-all: the paired table, from paired_against's figures
    from resloco.experiments.evaluate import paired_against
    from resloco.experiments.ood import _ood_md

    cells = {m: {"vanilla-mpc": c["vanilla-mpc"], "res-all": c["vanilla-mpc"]} for m, c in res["cells"].items()}
    paired = {m: paired_against(c, "res-all") for m, c in cells.items()}
    md = _ood_md(cells, ["vanilla-mpc", "res-all"], 2, 3.0, paired)
    assert "2 episodes of 3 s per cell" in md and "Paired against res-all" in md
    assert md.count("0 / 0, p = 1.000 (0 / 0, 1.000)") == 3  # a controller against itself never differs


def test_leg_payloads_load_the_right_legs_and_pull_the_robot_towards_them():
    """1.5 kg on each right thigh: the model is 3 kg heavier and, standing, the robot rolls to the right
    (positive roll about x puts the right side down) by several degrees; without the load it stays level."""
    from resloco.control.controller import ControllerConfig
    from resloco.experiments.episode import EpisodeConfig, run_episodes
    from resloco.planning.gait import GaitConfig
    from resloco.sim.world import World, WorldConfig

    loaded = WorldConfig(leg_payloads=(("FR", 1.5), ("RR", 1.5)))
    assert abs(World(loaded).model.body_mass.sum() - World(WorldConfig()).model.body_mass.sum() - 3.0) < 1e-9
    with pytest.raises(ValueError, match="leg payload"):
        WorldConfig(leg_payloads=(("XX", 1.0),))
    stand = ControllerConfig(gait=GaitConfig("stand"))
    res = run_episodes([EpisodeConfig(world=WorldConfig(), cmd=(0, 0, 0), duration=1.5),
                        EpisodeConfig(world=loaded, cmd=(0, 0, 0), duration=1.5)], ctrl_cfg=stand)
    roll = [r["trace"]["rpy"][-50:, 0].mean() for r in res]
    assert res[1]["summary"]["success"]
    assert abs(roll[0]) < 0.01 and roll[1] > 0.04, roll


def test_the_local_pool_keeps_its_workers_between_calls():
    import os

    from resloco.parallel import Backend

    b = Backend(jobs=2)
    first = set(b.map(_pid, list(range(6))))
    second = set(b.map(_pid, list(range(6))))
    assert os.getpid() not in first and len(first) <= 2 and second <= first


def _pid(_):
    import os
    import time

    time.sleep(0.05)
    return os.getpid()


def test_learning_curves_are_averaged_over_seeds_and_timed_to_90_percent(tmp_path):
    """Two synthetic seeds of one variant: the mean's final value, its range, the steps at which the mean
    first reaches 90 % of it, the steps to curriculum level 1, and the validation points the seeds share."""
    from resloco.experiments.learning import find_runs, learning_experiment, smooth, steps_to_fraction
    from resloco.learn.curves import write_curve

    np.testing.assert_allclose(smooth(np.array([1.0, 3.0, 5.0, 7.0]), 2), [1.0, 2.0, 4.0, 6.0])
    assert steps_to_fraction(np.arange(5.0), np.array([0.0, 0.5, 0.95, 1.0, 1.0])) == 2.0
    assert steps_to_fraction(np.arange(3.0), np.zeros(3)) is None
    for seed, scale in ((0, 1.0), (1, 0.8)):
        last = 99 if seed == 0 else 79  # seed 1 has one validation point fewer
        rows = [{"iteration": i, "policy_steps": (i + 1) * 1000, "tracking_reward": scale * min(1.0, i / 50),
                 "level": min(1.0, 0.2 + 0.01 * i * (1 + seed)),
                 "val_success": 0.5 + 0.1 * seed + 0.002 * i if i % 20 == 19 and i <= last else "",
                 "val_rms_vel_error": 0.4 - 0.001 * i + 0.1 * seed if i % 20 == 19 and i <= last else ""}
                for i in range(100)]
        (tmp_path / "runs" / "phase" / f"seed{seed}").mkdir(parents=True)
        write_curve(str(tmp_path / "runs" / "phase" / f"seed{seed}" / "curve.csv"), rows)
    assert list(find_runs(str(tmp_path / "runs"))) == ["phase"]
    res = learning_experiment(str(tmp_path / "out"), root=str(tmp_path / "runs"), verbose=False)["phase"]
    assert res["seeds"] == 2 and res["final"] == pytest.approx(0.9)
    assert (res["final_low"], res["final_high"]) == (pytest.approx(0.8), pytest.approx(1.0))
    # the smoothed mean reaches 0.81 at about iteration 45 + the 10-iteration lag / 2
    assert 45_000 < res["steps_to_90"] < 55_000
    # level 1 at iteration 80 for seed 0 and 40 for seed 1
    assert res["steps_to_level_1"] == [81_000.0, 41_000.0]
    assert res["val_success_end"] == [pytest.approx(0.698), pytest.approx(0.758)]
    val = res["validation"]
    # the shared validation steps end at seed 1's last point, iteration 79
    assert val["steps"] == [20_000.0, 40_000.0, 60_000.0, 80_000.0]
    assert val["success_mean"][-1] == pytest.approx(0.5 + 0.05 + 0.002 * 79)
    assert (val["success_end_low"], val["success_end_high"]) == (pytest.approx(0.658), pytest.approx(0.758))
    assert val["rms_mean"][0] == pytest.approx(0.4 - 0.019 + 0.05)
    # 90 % of the final 0.708 is 0.637: reached at iteration 59 (0.668), not at 39 (0.628)
    assert val["steps_to_90"] == 60_000.0
    md = (tmp_path / "out" / "learning.md").read_text()
    assert "| phase | 2 |" in md and "0.08 M, 0.04 M" in md
    assert (tmp_path / "out" / "fig7.png").stat().st_size > 0
    with pytest.raises(ValueError, match="no training runs"):
        learning_experiment(str(tmp_path / "out2"), root=str(tmp_path / "none"), verbose=False)


def test_a_seed_still_in_training_is_left_out_while_its_variant_has_a_finished_one(tmp_path):
    """fpos-phase seed 1 at 30 of 100 iterations would cut seed 0's curve to 30 iterations: it is left out
    and listed; phase, whose only seed is in training, is still shown."""
    import json

    from resloco.experiments.learning import find_runs, learning_experiment
    from resloco.learn.curves import write_curve

    for variant, seed, done in (("fpos-phase", 0, 100), ("fpos-phase", 1, 30), ("phase", 0, 40)):
        run = tmp_path / "runs" / variant / f"seed{seed}"
        run.mkdir(parents=True)
        write_curve(str(run / "curve.csv"), [{"iteration": i, "policy_steps": (i + 1) * 1000,
                                              "tracking_reward": 0.5, "level": 1.0} for i in range(done)])
        (run / "config.json").write_text(json.dumps({"train": {"iterations": 100}}))
    pending: dict = {}
    runs = find_runs(str(tmp_path / "runs"), in_training=pending)
    assert runs == {"fpos-phase": [str(tmp_path / "runs" / "fpos-phase" / "seed0")],
                    "phase": [str(tmp_path / "runs" / "phase" / "seed0")]}
    assert pending == {str(tmp_path / "runs" / "fpos-phase" / "seed1"): (30, 100)}
    res = learning_experiment(str(tmp_path / "out"), root=str(tmp_path / "runs"), verbose=False)
    assert res["fpos-phase"]["seeds"] == 1 and res["fpos-phase"]["steps"][-1] == 100_000
    assert res["phase"]["steps"][-1] == 40_000
    md = (tmp_path / "out" / "learning.md").read_text()
    assert "`fpos-phase/seed1` (30/100 iterations)" in md


def test_a_run_started_from_another_runs_checkpoint_is_read_after_it(tmp_path):
    """baseline-RL's layout: seed0 started (--init-from) from a flat-ground run of 50 iterations. Its curve
    begins with that run's tracking reward and counts its steps; the level and the validation are seed0's
    own (the first stage's level of 1 does not count as reaching the curriculum's end)."""
    import json

    from resloco.experiments.learning import learning_experiment, run_stages
    from resloco.learn.curves import write_curve

    flat, run = tmp_path / "runs" / "baseline-RL" / "flat" / "seed0", tmp_path / "runs" / "baseline-RL" / "seed0"
    flat.mkdir(parents=True)
    run.mkdir(parents=True)
    write_curve(str(flat / "curve.csv"), [{"iteration": i, "policy_steps": (i + 1) * 1000, "tracking_reward": 0.4,
                                           "level": 1.0} for i in range(50)])
    write_curve(str(run / "curve.csv"), [{"iteration": i, "policy_steps": (i + 1) * 1000, "tracking_reward": 1.0,
                                          "level": min(1.0, 0.2 + 0.01 * i), "val_success": 0.9 if i == 49 else ""}
                                         for i in range(100)])
    (run / "config.json").write_text(json.dumps({"train": {"iterations": 100},
                                                 "init_from": str(flat / "checkpoint.pt")}))
    assert run_stages(str(run)) == [str(flat), str(run)]
    res = learning_experiment(str(tmp_path / "out"), root=str(tmp_path / "runs"), verbose=False)
    assert list(res) == ["baseline-RL"]  # the flat folder is a stage, not a seed
    r = res["baseline-RL"]
    assert r["steps"][0] == 1000 and r["steps"][-1] == 150_000 and r["final"] == pytest.approx(1.0)
    assert r["mean"][0] == pytest.approx(0.4)
    assert r["earlier_stages"] == [{"stages": [str(flat)], "steps": 50_000.0}]
    assert r["steps_to_level_1"] == [50_000.0 + 81_000.0]
    first = [s for s, lv in zip(r["steps"], r["level_mean"]) if lv is not None][0]
    assert 51_000 <= first < 52_000
    assert r["validation"]["steps"] == [100_000.0]
    assert f"start from an earlier run (`{flat}`; 0.05 M)" in (tmp_path / "out" / "learning.md").read_text()
    # strict JSON: no NaN where the level is missing
    json.loads((tmp_path / "out" / "learning.json").read_text(), parse_constant=lambda c: pytest.fail(c))


def test_learning_quick_mode_trains_and_writes_its_table(tmp_path):
    from resloco.cli import main

    out = tmp_path / "learning"
    assert main(["experiment", "learning", "--quick", "--controllers", "phase", "--out", str(out)]) == 0
    assert "| phase | 2 |" in (out / "learning.md").read_text() and (out / "fig7.png").stat().st_size > 0

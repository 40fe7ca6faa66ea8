"""Foothold selection on the height map: unit checks on a stepped field, and a closed-loop walk over
5 cm blocks without shin contact."""

import numpy as np
import pytest

from resloco.planning.foothold_map import FootholdMapConfig, relief_grid, select_footholds
from resloco.robots import go1
from resloco.sim.terrain import TerrainConfig

STEPPED = TerrainConfig(kind="stepped", height=0.05, seed=3, size=3.0)


def _edge_point(tc: TerrainConfig) -> np.ndarray:
    """The vertex at the foot (or the top) of a block edge, a rise or drop of more than 3 cm to the next
    vertex along x (MuJoCo's heightfield ramps over that one cell), away from the spawn disc."""
    g = tc.grid
    jump = np.abs(np.diff(g, axis=1))
    X, Y = np.meshgrid(tc.axis[:-1], tc.axis)
    jump[np.hypot(X, Y) < 1.0] = 0.0
    r, c = np.argwhere(jump > 0.03)[0]
    return np.array([tc.axis[c], tc.axis[r]])


def test_offsets_are_nearest_first_and_inside_the_radius():
    cfg = FootholdMapConfig(search_radius=0.06, search_step=0.02)
    off = cfg.offsets()
    d = np.hypot(off[:, 0], off[:, 1])
    assert np.all(off[0] == 0.0)
    assert np.all(np.diff(d) >= -1e-12)
    assert d.max() <= 0.06 + 1e-9
    assert len(off) == 29  # grid points of a 2 cm lattice within 6 cm


def test_foothold_at_a_block_edge_moves_to_flat_ground_and_sits_on_it():
    cfg = FootholdMapConfig()
    xy = _edge_point(STEPPED)
    feet = np.zeros((1, 4, 3))
    feet[0, :, :2] = xy + np.array([[0.0, 0.0], [0.0, 0.6], [0.0, 1.2], [-0.2, -0.4]])
    rel = relief_grid(STEPPED, cfg.relief_radius)
    out = select_footholds([STEPPED], feet, cfg)[0]
    moved = np.hypot(*(out[:, :2] - feet[0, :, :2]).T)
    assert moved.max() <= cfg.search_radius + 1e-9
    for p in out:
        c = int(round((p[0] + STEPPED.size) / STEPPED.spacing))
        r = int(round((p[1] + STEPPED.size) / STEPPED.spacing))
        assert rel[r, c] <= cfg.max_relief
        assert p[2] == pytest.approx(STEPPED.height_at_point(p[0], p[1]) + go1.FOOT_RADIUS)
    # the foot at the edge had the ramp in its neighbourhood: it moved away from it
    assert moved[0] > 0.0
    ramp = xy + np.array([0.5 * STEPPED.spacing, 0.0])
    assert np.hypot(*(out[0, :2] - ramp)) > np.hypot(*(feet[0, 0, :2] - ramp)) + 0.02
    # flat ground and no terrain leave the footholds alone
    np.testing.assert_array_equal(select_footholds([TerrainConfig(), None], np.ones((2, 4, 3)), cfg),
                                  np.ones((2, 4, 3)))


def test_foothold_in_the_middle_of_a_block_stays():
    cfg = FootholdMapConfig()
    rel = relief_grid(STEPPED, cfg.relief_radius)
    r, c = np.argwhere(relief_grid(STEPPED, 0.12) == 0.0)[len(rel) // 2]
    p = np.array([[[STEPPED.axis[c], STEPPED.axis[r], 0.3]] * 4])
    out = select_footholds([STEPPED], p, cfg)
    np.testing.assert_allclose(out[0, :, :2], p[0, :, :2])
    assert out[0, 0, 2] == pytest.approx(STEPPED.grid[r, c] + go1.FOOT_RADIUS)


def test_bad_map_config_is_refused():
    with pytest.raises(ValueError, match="search_radius"):
        FootholdMapConfig(search_radius=-0.1)


def test_walk_over_blocks_without_shin_contact():
    """5 cm blocks at 0.5 m/s, three seeds on which blind footholds (each leg's previous touchdown
    height) brush a shin or fall: with the height map every foot lands on flat ground, no shin touches."""
    from resloco.experiments.episode import EpisodeConfig, run_episodes
    from resloco.sim.world import WorldConfig

    eps = [EpisodeConfig(world=WorldConfig(terrain=TerrainConfig(kind="stepped", height=0.05, seed=s)),
                         duration=6.0, seed=s) for s in (3, 4, 5)]
    for res in run_episodes(eps):
        s, tr = res["summary"], res["trace"]
        assert s["success_strict"], s
        assert tr["p"][-1, 0] > 2.0  # it walked across several blocks


def test_map_offset_aligns_the_map_with_a_drifted_estimate():
    """With the state estimate off by d (true = estimate + d), footholds planned in the estimate's frame
    come out exactly as the true-frame selection shifted back by d: the map stays under the robot."""
    cfg = FootholdMapConfig()
    d = np.array([[0.07, -0.05, 0.02]])
    xy = _edge_point(STEPPED)
    true = np.zeros((1, 4, 3))
    true[0, :, :2] = xy + np.array([[0.0, 0.0], [0.1, 0.3], [-0.3, 0.5], [0.2, -0.2]])
    want = select_footholds([STEPPED], true, cfg) - d[:, None, :]
    got = select_footholds([STEPPED], true - d[:, None, :], cfg, map_offset=d)
    np.testing.assert_allclose(got, want, atol=1e-12)

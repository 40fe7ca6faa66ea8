from __future__ import annotations

import mujoco
import numpy as np
import pytest

from resloco.sim.randomize import RandomizationRanges, sample_batch, sample_episode
from resloco.sim.terrain import TerrainConfig

SMALL = dict(size=2.0, resolution=0.04)


def _compile(cfg: TerrainConfig, friction: float = 0.7, ball_radius: float | None = None):
    spec = mujoco.MjSpec()
    cfg.add_to(spec, friction)
    if ball_radius is not None:
        body = spec.worldbody.add_body(name="ball")
        body.add_freejoint()
        body.add_geom(type=mujoco.mjtGeom.mjGEOM_SPHERE, size=[ball_radius], mass=0.1)
    m = spec.compile()
    return m, mujoco.MjData(m)


@pytest.mark.parametrize("kind", ["rough", "stepped"])
@pytest.mark.parametrize("height", [0.02, 0.1])
def test_max_height_difference_is_height(kind, height):
    g = TerrainConfig(kind=kind, height=height, seed=3, **SMALL).grid
    assert g.max() - g.min() == pytest.approx(height, abs=1e-6)


def test_stairs_profile():
    cfg = TerrainConfig(kind="stairs", height=0.1, step_width=0.4, size=6.0)
    x = np.array([0.0, 0.9, 1.1, 1.5, 1.9, 4.3, 5.5])
    np.testing.assert_allclose(cfg.height_at(x, np.zeros_like(x)), [0, 0, 0.1, 0.2, 0.3, 0.8, 0.8], atol=1e-9)


@pytest.mark.parametrize("kind", ["rough", "stepped", "stairs"])
def test_spawn_area_flat_at_zero(kind):
    cfg = TerrainConfig(kind=kind, height=0.1, seed=1, flat_radius=0.5, **SMALL)
    rng = np.random.default_rng(0)
    r, a = 0.5 * np.sqrt(rng.uniform(size=500)), rng.uniform(0, 2 * np.pi, 500)
    h = cfg.height_at(r * np.cos(a), r * np.sin(a))
    assert np.abs(h).max() < 5e-3
    assert cfg.height_at(0.0, 0.0) == pytest.approx(0.0, abs=1e-12)


def test_rough_is_not_flat_outside_spawn():
    cfg = TerrainConfig(kind="rough", height=0.1, seed=1, **SMALL)
    x = np.linspace(1.2, 1.9, 50)
    assert np.ptp(cfg.height_at(x, x)) > 0.01


@pytest.mark.parametrize("kind", ["rough", "stepped", "stairs", "flat"])
def test_height_at_matches_mujoco_ray(kind):
    cfg = TerrainConfig(kind=kind, height=0.08, seed=7, **SMALL)
    m, d = _compile(cfg)
    mujoco.mj_forward(m, d)
    xy = np.random.default_rng(1).uniform(-1.95, 1.95, size=(20, 2))
    geomid = np.zeros(1, np.int32)
    for x, y in xy:
        dist = mujoco.mj_ray(m, d, np.array([x, y, 5.0]), np.array([0.0, 0.0, -1.0]), None, 1, -1, geomid)
        assert geomid[0] == 0
        assert 5.0 - dist == pytest.approx(float(cfg.height_at(x, y)), abs=1e-5)  # exact up to float32
        assert cfg.height_at_point(float(x), float(y)) == pytest.approx(float(cfg.height_at(x, y)), abs=1e-12)


@pytest.mark.parametrize("kind", ["rough", "stepped"])
def test_height_at_matches_mujoco_sphere_contact(kind):
    cfg = TerrainConfig(kind=kind, height=0.1, seed=2, **SMALL)
    m, d = _compile(cfg, ball_radius=0.01)
    for x, y in np.random.default_rng(2).uniform(-1.9, 1.9, size=(20, 2)):
        d.qpos[:3] = [x, y, float(cfg.height_at(x, y)) + 0.01 - 0.002]  # 2 mm into the ground
        d.qpos[3:7] = [1.0, 0.0, 0.0, 0.0]
        mujoco.mj_forward(m, d)
        assert d.ncon >= 1
        c = d.contact[0]
        assert tuple(c.geom) == (0, 1)  # ground first, normal from ground to ball
        p = c.pos - 0.5 * c.dist * c.frame[:3]  # contact point on the ground surface
        assert p[2] == pytest.approx(float(cfg.height_at(p[0], p[1])), abs=3e-3)


def test_ground_geom_and_friction():
    for kind, gtype in (("flat", mujoco.mjtGeom.mjGEOM_PLANE), ("rough", mujoco.mjtGeom.mjGEOM_HFIELD)):
        m, _ = _compile(TerrainConfig(kind=kind, **SMALL), friction=0.55)
        gid = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_GEOM, "ground")
        assert m.geom_type[gid] == gtype
        np.testing.assert_allclose(m.geom_friction[gid], [0.55, 0.005, 0.0001])


def test_terrain_deterministic_per_seed():
    a = TerrainConfig(kind="rough", seed=4, **SMALL).grid
    b = TerrainConfig(kind="rough", seed=4, **SMALL).grid
    c = TerrainConfig(kind="rough", seed=5, **SMALL).grid
    np.testing.assert_array_equal(a, b)
    assert np.abs(a - c).max() > 1e-3
    s4 = TerrainConfig(kind="stepped", seed=4, **SMALL).grid
    s5 = TerrainConfig(kind="stepped", seed=5, **SMALL).grid
    assert np.abs(s4 - s5).max() > 1e-3


@pytest.mark.parametrize(
    "kwargs, text",
    [
        (dict(kind="lava"), "'lava'"),
        (dict(height=-0.01), "-0.01"),
        (dict(height=0.5), "0.5"),
        (dict(resolution=0.0), "resolution=0.0"),
        (dict(step_width=-1.0), "step_width=-1.0"),
    ],
)
def test_terrain_config_validation(kwargs, text):
    with pytest.raises(ValueError, match=text):
        TerrainConfig(**kwargs)


def _flat(e) -> np.ndarray:
    t = e.terrain
    w = e.mpc_weights or ()
    return np.concatenate(
        [e.cmd, [e.friction, e.payload_mass], e.com_offset, e.init_rpy, [e.init_dz, t.height, t.seed], w]
    )


def test_dr_samples_within_ranges():
    r = RandomizationRanges(randomize_mpc_weights=True)
    eps = sample_batch(0, 300, r)
    cmd = np.array([e.cmd for e in eps])
    assert np.all(np.abs(cmd) <= [2.0, 1.0, 1.0]) and np.all(np.abs(cmd).max(0) > [1.8, 0.9, 0.9])
    fr = np.array([e.friction for e in eps])
    assert fr.min() >= 0.4 and fr.max() <= 1.0
    pm = np.array([e.payload_mass for e in eps])
    assert pm.min() >= -1.0 and pm.max() <= 5.0 and pm.min() < 0.0
    assert np.abs([e.com_offset for e in eps]).max() <= 0.05
    assert np.abs([e.init_rpy for e in eps]).max() <= np.deg2rad(15.0) + 1e-12
    dz = np.array([e.init_dz for e in eps])
    assert dz.min() >= 0.0 and dz.max() <= 0.1
    kinds = {e.terrain.kind for e in eps}
    assert kinds == {"flat", "rough", "stepped"}
    h = np.array([e.terrain.height for e in eps if e.terrain.kind != "flat"])
    assert h.min() >= 0.0 and h.max() <= 0.1
    w = np.array([e.mpc_weights for e in eps])
    assert np.all((w[:, :2] >= 10) & (w[:, :2] <= 30)) and np.all((w[:, 2:] >= 0.1) & (w[:, 2:] <= 0.3))
    assert all(e.mpc_weights is None for e in sample_batch(0, 5))


def test_dr_deterministic_and_independent_of_batch_size():
    a = np.array([_flat(e) for e in sample_batch(11, 8)])
    b = np.array([_flat(e) for e in sample_batch(11, 8)])
    c = np.array([_flat(e) for e in sample_batch(11, 3)])
    d = np.array([_flat(e) for e in sample_batch(12, 3)])
    np.testing.assert_array_equal(a, b)
    np.testing.assert_array_equal(a[:3], c)
    assert not np.allclose(c, d)
    assert not np.allclose(a[0], a[1])
    # toggling MPC-weight randomisation leaves the other draws unchanged
    e = np.array(
        [_flat(e)[:14] for e in sample_batch(11, 3, RandomizationRanges(randomize_mpc_weights=True))]
    )
    np.testing.assert_array_equal(e, c)


def test_dr_terrain_probabilities_and_rng():
    r = RandomizationRanges(terrain_kinds=("flat", "stairs"), terrain_probs=(0.0, 1.0))
    e = sample_episode(np.random.default_rng(0), r)
    assert e.terrain.kind == "stairs"


@pytest.mark.parametrize(
    "kwargs, name",
    [
        (dict(friction=(1.0, 0.4)), "friction"),
        (dict(payload_mass=(5.0, -1.0)), "payload_mass"),
        (dict(cmd_vel=((-2.0, 2.0), (1.0, -1.0), (-1.0, 1.0))), r"cmd_vel\[1\]"),
        (dict(init_dz=(0.1, 0.0)), "init_dz"),
        (dict(bumpiness=(0.0, 0.5)), "bumpiness"),
        (dict(terrain_kinds=("flat", "ice")), "terrain_kinds"),
        (dict(terrain_probs=(1.0, 1.0)), "terrain_probs"),
    ],
)
def test_dr_ranges_validation(kwargs, name):
    with pytest.raises(ValueError, match=name):
        RandomizationRanges(**kwargs)


def test_world_without_visual_meshes_steps_identically():
    """World simulates without the visual meshes: on rough ground with a payload and a joint PD that keeps
    the feet loaded and sliding, 400 steps give bitwise the same state as the full model."""
    from resloco.robots import go1
    from resloco.sim.world import World, WorldConfig, build_model

    cfg = WorldConfig(terrain=TerrainConfig(kind="rough", height=0.06, seed=5, **SMALL), payload_mass=3.0,
                      payload_at=0.0, friction=0.5)
    world = World(cfg)
    full = build_model(cfg)
    assert world.model.ngeom < full.ngeom and world.model.nmesh == 0 < full.nmesh
    assert world.model.nbuffer < full.nbuffer / 20
    models, datas = (world.model, full), []
    for m in models:
        world.model, world.data = m, mujoco.MjData(m)
        world.reset(rpy=(0.1, -0.05, 0.0), dz=0.03)
        datas.append(world.data)
    rng = np.random.default_rng(0)
    target = go1.HOME_JOINTS + rng.normal(0.0, 0.2, (400, 12))
    ncon = 0
    for k in range(400):
        for m, d in zip(models, datas):
            d.ctrl[:] = 40.0 * (target[k] - d.qpos[7:]) - 1.0 * d.qvel[6:]
            mujoco.mj_step(m, d)
        ncon = max(ncon, datas[0].ncon)
        assert np.array_equal(datas[0].qpos, datas[1].qpos), f"states differ at step {k}"
    assert ncon >= 4 and np.array_equal(datas[0].qvel, datas[1].qvel)


@pytest.mark.parametrize("kind", ["flat", "rough"])
def test_bad_contact_matches_the_contact_list_by_body_name(kind):
    """World.bad_contact and World.contact_flags (a geom-pair flag table) against the contact list read by
    body names: a trunk, hip or thigh on the ground is a body contact, a calf a shin contact, the trunk
    alone the trunk bit, a foot none; robot-robot contacts count for nothing. A robot dropped tilted and
    kicked by random torques, then one dropped upside down, make all four (body, shin) combinations, and
    body contacts with and without the trunk."""
    from resloco.sim.world import CONTACT_TRUNK, World, WorldConfig

    w = World(WorldConfig(terrain=TerrainConfig(kind=kind, height=0.08) if kind != "flat" else TerrainConfig()))
    m, d = w.model, w.data
    names = [m.body(m.geom_bodyid[g]).name for g in range(m.ngeom)]
    rng = np.random.default_rng(1)
    seen = set()
    for k in range(2500):
        if k % 1250 == 0:  # tilted, then upside down (the trunk on the ground)
            w.reset(rpy=(0.6, 0.3, 0.0)) if k == 0 else w.reset(rpy=(3.0, 0.0, 0.0), dz=0.6)
        d.ctrl[:] = rng.normal(0.0, 8.0, 12)
        mujoco.mj_step(m, d)
        body = shin = trunk = False
        for c in range(d.ncon):
            g0, g1 = d.contact.geom[c]
            if (m.geom_bodyid[g0] == 0) == (m.geom_bodyid[g1] == 0):
                continue  # robot-robot
            other = names[g1] if m.geom_bodyid[g0] == 0 else names[g0]
            body |= other == "trunk" or other.endswith(("_hip", "_thigh"))
            shin |= other.endswith("_calf")
            trunk |= other == "trunk"
        assert w.bad_contact() == (body, shin)
        assert bool(w.contact_flags() & CONTACT_TRUNK) == trunk
        seen.add((body, shin))
        seen.add(("trunk", trunk, body))
    assert {(True, False), (False, False), (True, True)} <= seen
    assert {("trunk", True, True), ("trunk", False, True)} <= seen

"""Seeded domain randomisation of episodes (every row of the paper's Table I).

:func:`sample_batch` gives episode ``i`` its own child seed ``SeedSequence(seed, spawn_key=(i,))`` (what
``SeedSequence(seed).spawn(n)[i]`` yields), so an episode depends only on ``(seed, i, ranges)``, not on ``n``.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np

from resloco.sim.terrain import MAX_HEIGHT, TERRAIN_KINDS, TerrainConfig
from resloco.sim.world import Push

Range = tuple[float, float]


def _readonly(a: np.ndarray) -> np.ndarray:
    a = np.asarray(a, dtype=float)
    a.flags.writeable = False
    return a


@dataclass(frozen=True)
class RandomizationRanges:
    """Uniform sampling ranges, each ``(low, high)`` (per-axis fields hold one pair per axis)."""

    cmd_vel: tuple[Range, Range, Range] = ((-2.0, 2.0), (-1.0, 1.0), (-1.0, 1.0))
    """Command [v_x (m/s), v_y (m/s), omega_z (rad/s)] in the yaw-aligned body frame."""
    friction: Range = (0.4, 1.0)
    """Ground sliding friction coefficient mu."""
    payload_mass: Range = (-1.0, 5.0)
    """Mass added to the trunk (kg); negative removes mass."""
    bumpiness: Range = (0.0, 0.1)
    """h_env (m): max height difference of rough/stepped terrain, step rise of stairs."""
    com_offset: tuple[Range, Range, Range] = ((-0.05, 0.05), (-0.05, 0.05), (-0.05, 0.05))
    """Offset of the trunk CoM, delta p_CoM, per axis x, y, z in the trunk frame (m)."""
    init_rpy_deg: tuple[Range, Range, Range] = ((-15.0, 15.0), (-15.0, 15.0), (-15.0, 15.0))
    """Initial trunk roll, pitch, yaw (deg)."""
    init_dz: Range = (0.0, 0.1)
    """Initial trunk height added to the nominal spawn height (m)."""
    terrain_kinds: tuple[str, ...] = ("flat", "rough", "stepped")
    """Terrain kinds to draw from (subset of ``TERRAIN_KINDS``)."""
    terrain_probs: tuple[float, ...] = (1.0 / 3.0, 1.0 / 3.0, 1.0 / 3.0)
    """Probability of each entry of ``terrain_kinds`` (normalised to sum 1)."""
    randomize_mpc_weights: bool = False
    """Also draw MPC cost weights (``EpisodeParams.mpc_weights``); else that field is None."""
    mpc_w_pos_rot: Range = (10.0, 30.0)
    """MPC weights w_p and w_phi (position, orientation), drawn independently."""
    mpc_w_vel_omega: Range = (0.1, 0.3)
    """MPC weights w_v and w_omega (linear, angular velocity), drawn independently."""

    def __post_init__(self) -> None:
        pairs: dict[str, Range] = {
            "friction": self.friction,
            "payload_mass": self.payload_mass,
            "bumpiness": self.bumpiness,
            "init_dz": self.init_dz,
            "mpc_w_pos_rot": self.mpc_w_pos_rot,
            "mpc_w_vel_omega": self.mpc_w_vel_omega,
        }
        for name in ("cmd_vel", "com_offset", "init_rpy_deg"):
            axes = getattr(self, name)
            if len(axes) != 3:
                raise ValueError(
                    f"RandomizationRanges.{name}={axes!r} is invalid; allowed: 3 (low, high) pairs"
                )
            pairs.update({f"{name}[{k}]": axes[k] for k in range(3)})
        for name, pair in pairs.items():
            if len(pair) != 2 or not np.all(np.isfinite(pair)) or pair[0] > pair[1]:
                raise ValueError(
                    f"RandomizationRanges.{name}={pair!r} is invalid; "
                    "allowed: finite (low, high) with low <= high"
                )
        if self.friction[0] <= 0.0:
            raise ValueError(f"RandomizationRanges.friction={self.friction!r} is invalid; allowed: low > 0")
        if self.bumpiness[0] < 0.0 or self.bumpiness[1] > MAX_HEIGHT:
            raise ValueError(
                f"RandomizationRanges.bumpiness={self.bumpiness!r} is invalid; "
                f"allowed: within [0, {MAX_HEIGHT}]"
            )
        bad = [k for k in self.terrain_kinds if k not in TERRAIN_KINDS]
        if not self.terrain_kinds or bad:
            raise ValueError(
                f"RandomizationRanges.terrain_kinds={self.terrain_kinds!r} is invalid; "
                f"allowed: non-empty subset of {TERRAIN_KINDS}"
            )
        p = np.asarray(self.terrain_probs, dtype=float)
        if p.shape != (len(self.terrain_kinds),) or np.any(p < 0) or not p.sum() > 0:
            raise ValueError(
                f"RandomizationRanges.terrain_probs={self.terrain_probs!r} is invalid; allowed: "
                f"{len(self.terrain_kinds)} non-negative values with a positive sum"
            )

    def scaled(self, level: float, command_level: float | None = None) -> RandomizationRanges:
        """These ranges shrunk towards the easiest episode by a curriculum ``level`` in [0, 1] (1 = these
        ranges unchanged). Command, CoM offset, initial rotation and height, payload and bumpiness are
        scaled towards 0; friction's lower end moves towards its upper end. Terrain kinds and the MPC
        weight ranges are kept. ``command_level`` scales the command instead, when given."""
        cmd_level = level if command_level is None else command_level
        for name, value in (("level", level), ("command_level", cmd_level)):
            if not 0.0 <= value <= 1.0:
                raise ValueError(f"curriculum {name}={value!r} is invalid; allowed: 0 <= {name} <= 1")

        def sc(pair, k=level):
            return (pair[0] * k, pair[1] * k)

        lo, hi = self.friction
        return replace(
            self,
            cmd_vel=tuple(sc(p, cmd_level) for p in self.cmd_vel),
            friction=(hi - level * (hi - lo), hi),
            payload_mass=sc(self.payload_mass),
            bumpiness=sc(self.bumpiness),
            com_offset=tuple(sc(p) for p in self.com_offset),
            init_rpy_deg=tuple(sc(p) for p in self.init_rpy_deg),
            init_dz=sc(self.init_dz),
        )


@dataclass(frozen=True, eq=False)
class EpisodeParams:
    """One randomised episode. Arrays are read-only."""

    cmd: np.ndarray
    """Command [v_x, v_y, omega_z] (m/s, m/s, rad/s), shape (3,)."""
    friction: float
    """Ground sliding friction coefficient."""
    payload_mass: float
    """Mass added to the trunk (kg)."""
    com_offset: np.ndarray
    """Trunk CoM offset in the trunk frame (m), shape (3,)."""
    terrain: TerrainConfig
    """Ground; its ``height`` is h_env (0 for flat), its ``seed`` drawn from the episode generator."""
    init_rpy: np.ndarray
    """Initial trunk roll, pitch, yaw (rad), shape (3,)."""
    init_dz: float
    """Initial trunk height above the nominal spawn height (m)."""
    mpc_weights: tuple[float, float, float, float] | None
    """(w_p, w_phi, w_v, w_omega), or None when MPC weights are not randomised."""


def _uniform(rng: np.random.Generator, pairs) -> np.ndarray:
    lo, hi = np.asarray(pairs, dtype=float).T
    return rng.uniform(lo, hi)


def sample_episode(rng: np.random.Generator, ranges: RandomizationRanges | None = None) -> EpisodeParams:
    """Draw one episode from ``ranges`` (default :class:`RandomizationRanges`). The draw order is fixed;
    MPC weights are drawn last so toggling ``randomize_mpc_weights`` leaves the other values unchanged."""
    r = RandomizationRanges() if ranges is None else ranges
    cmd = _uniform(rng, r.cmd_vel)
    friction = float(rng.uniform(*r.friction))
    payload_mass = float(rng.uniform(*r.payload_mass))
    com_offset = _uniform(rng, r.com_offset)
    p = np.asarray(r.terrain_probs, dtype=float)
    kind = r.terrain_kinds[int(rng.choice(len(p), p=p / p.sum()))]
    height = float(rng.uniform(*r.bumpiness))
    terrain_seed = int(rng.integers(0, 2**31 - 1))
    init_rpy = np.deg2rad(_uniform(rng, r.init_rpy_deg))
    init_dz = float(rng.uniform(*r.init_dz))
    weights = None
    if r.randomize_mpc_weights:
        wp, wphi = rng.uniform(*r.mpc_w_pos_rot, size=2)
        wv, ww = rng.uniform(*r.mpc_w_vel_omega, size=2)
        weights = (float(wp), float(wphi), float(wv), float(ww))
    return EpisodeParams(
        cmd=_readonly(cmd),
        friction=friction,
        payload_mass=payload_mass,
        com_offset=_readonly(com_offset),
        terrain=TerrainConfig(kind=kind, height=0.0 if kind == "flat" else height, seed=terrain_seed),
        init_rpy=_readonly(init_rpy),
        init_dz=init_dz,
        mpc_weights=weights,
    )


def episode_rng(seed: int, index: int) -> np.random.Generator:
    """Generator of episode ``index`` in the batch of ``seed``."""
    return np.random.default_rng(np.random.SeedSequence(seed, spawn_key=(index,)))


def draw_pushes(rng: np.random.Generator, t0: float, t1: float, max_pushes: int, max_force: float,
                duration: tuple[float, float]) -> tuple:
    """0 to ``max_pushes`` horizontal pushes (``Push``) in random directions, each of a force uniform in
    [0, max_force] N, starting uniformly in [t0, t1] s, lasting uniformly within ``duration`` s: the
    training env's pushes (``EnvConfig.max_pushes``), also drawn by ``resloco eval --disturbances train``."""

    if max_pushes <= 0 or max_force <= 0:
        return ()
    out = []
    for _ in range(int(rng.integers(0, max_pushes + 1))):
        f, ang = rng.uniform(0.0, max_force), rng.uniform(0.0, 2.0 * np.pi)
        out.append(Push(float(rng.uniform(t0, max(t0, t1))), (f * np.cos(ang), f * np.sin(ang), 0.0),
                        float(rng.uniform(*duration))))
    return tuple(out)


def draw_payload_pos(rng: np.random.Generator, hx: float, hy: float) -> tuple[float, float, float]:
    """Payload position (x, y uniform in [-hx, hx] x [-hy, hy], z = 0.05) in the trunk frame; the centre
    when both half-ranges are 0."""
    if hx <= 0 and hy <= 0:
        return (0.0, 0.0, 0.05)
    return (float(rng.uniform(-hx, hx)), float(rng.uniform(-hy, hy)), 0.05)


PUSH_SEED_OFFSET, PAYLOAD_SEED_OFFSET, STAND_SEED_OFFSET = 104_729, 224_737, 350_377
"""Added to the seed of the pushes', the payload positions' and the stand-still draws' own generators
(:func:`episode_rng`), kept
apart from the Table I draws, in training and in ``resloco eval --disturbances train`` alike."""
DISTURBANCES = ("none", "train")
"""Evaluation sets: ``none``, Table I only, the payload at the trunk centre, no pushes (the held-out set);
``train``, also the training env's additions at full level, drawn per episode (:class:`Disturbances`)."""


@dataclass(frozen=True)
class Disturbances:
    """The training env's additions to Table I (defaults of the matching ``EnvConfig`` fields)."""

    max_pushes: int = 3
    """Random pushes per episode, 0 to this many."""
    push_force: float = 80.0
    """Largest push (N, horizontal, random direction) at curriculum level 1."""
    push_duration: tuple[float, float] = (0.1, 0.3)
    """Range of a push's duration (s)."""
    payload_pos_range: tuple[float, float] = (0.25, 0.10)
    """Half-ranges (m) of the payload's x, y position in the trunk frame (z = 0.05), uniform."""


def first_push_time(settle_time: float, cmd_ramp: float) -> float:
    """Earliest start of a random push (s): half a second after settling and the command ramp."""
    return settle_time + cmd_ramp + 0.5


def sample_batch(seed: int, n: int, ranges: RandomizationRanges | None = None) -> list[EpisodeParams]:
    """``n`` episodes, deterministic per ``seed``; episode ``i`` does not depend on ``n``."""
    if n < 0:
        raise ValueError(f"sample_batch n={n!r} is invalid; allowed: n >= 0")
    return [sample_episode(episode_rng(seed, i), ranges) for i in range(n)]

"""Procedural ground for the MuJoCo scene: flat plane, fractal-noise bumps, random blocks, stairs.

Every non-flat kind is a single MuJoCo heightfield on a square vertex grid of ``n x n`` points spanning
``[-size, size]^2``; row index = y (row 0 at ``-size``), column index = x (column 0 at ``-size``), which is
MuJoCo's ``hfield`` layout. MuJoCo splits each grid cell into two triangles along the diagonal from vertex
``(r, c)`` to ``(r + 1, c + 1)``; :meth:`TerrainConfig.height_at` uses the same piecewise-linear surface, so
it matches MuJoCo's collision and ray casting exactly (up to float32 storage of the elevation data).

The ground is shifted vertically so that ``height_at(0, 0) == 0`` for every kind: the spawn area is at z = 0.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property

import mujoco
import numpy as np

TERRAIN_KINDS: tuple[str, ...] = ("flat", "rough", "stepped", "stairs")
MAX_HEIGHT = 0.3
"""Upper bound of :attr:`TerrainConfig.height` (m)."""

_NOISE_WAVELENGTH = 1.0
"""Lattice spacing of the coarsest noise octave (m)."""
_NOISE_OCTAVES = 4
_NOISE_PERSISTENCE = 0.5
_BLEND_WIDTH = 0.5
"""Width of the smooth ramp from the flat spawn disc to the full noise (m)."""
_STAIRS_START = 1.0
_STAIRS_STEPS = 8
_HFIELD_BASE = 0.1
"""Thickness of the heightfield's solid base below its lowest point (m)."""
_MAX_VERTICES = 4_000_000


def _fade(t: np.ndarray) -> np.ndarray:
    return t * t * t * (t * (t * 6.0 - 15.0) + 10.0)


def perlin_noise(rng: np.random.Generator, x: np.ndarray, y: np.ndarray, wavelength: float) -> np.ndarray:
    """2-D gradient (Perlin) noise at points ``(x, y)`` (m) with lattice spacing ``wavelength``.

    Random unit gradients are drawn from ``rng`` on a lattice covering the points. Output is roughly in
    ``[-0.7, 0.7]`` and is exactly 0 on lattice vertices.
    """
    u = (x - x.min()) / wavelength
    v = (y - y.min()) / wavelength
    nu, nv = int(np.floor(u.max())) + 2, int(np.floor(v.max())) + 2
    angle = rng.uniform(0.0, 2.0 * np.pi, size=(nv, nu))
    gx, gy = np.cos(angle), np.sin(angle)
    i0 = np.minimum(np.floor(v).astype(np.intp), nv - 2)
    j0 = np.minimum(np.floor(u).astype(np.intp), nu - 2)
    fu, fv = u - j0, v - i0

    def corner(di: int, dj: int) -> np.ndarray:
        i, j = i0 + di, j0 + dj
        return gx[i, j] * (fu - dj) + gy[i, j] * (fv - di)

    su, sv = _fade(fu), _fade(fv)
    bottom = corner(0, 0) + su * (corner(0, 1) - corner(0, 0))
    top = corner(1, 0) + su * (corner(1, 1) - corner(1, 0))
    return bottom + sv * (top - bottom)


def fractal_noise(
    rng: np.random.Generator,
    x: np.ndarray,
    y: np.ndarray,
    wavelength: float = _NOISE_WAVELENGTH,
    octaves: int = _NOISE_OCTAVES,
    persistence: float = _NOISE_PERSISTENCE,
) -> np.ndarray:
    """Sum of ``octaves`` Perlin octaves; octave k has wavelength ``wavelength / 2**k`` and amplitude
    ``persistence**k``."""
    out = np.zeros(np.broadcast(x, y).shape)
    for k in range(octaves):
        out += persistence**k * perlin_noise(rng, x, y, wavelength / 2**k)
    return out


def _smoothstep(t: np.ndarray) -> np.ndarray:
    t = np.clip(t, 0.0, 1.0)
    return t * t * (3.0 - 2.0 * t)


@dataclass(frozen=True)
class TerrainConfig:
    """Ground description; :meth:`add_to` builds it into an ``MjSpec``, :meth:`height_at` queries it."""

    kind: str = "flat"
    """One of :data:`TERRAIN_KINDS`: "flat" (plane), "rough" (fractal noise), "stepped" (random square
    blocks) or "stairs" (steps going up along +x)."""
    height: float = 0.05
    """h_env (m), in [0, 0.3]. rough/stepped: max - min of the whole field equals this exactly.
    stairs: rise of each step. Ignored for flat."""
    seed: int = 0
    """Seed of the random field (rough, stepped)."""
    size: float = 8.0
    """Half-extent of the square terrain (m); the heightfield spans [-size, size] in x and y."""
    resolution: float = 0.04
    """Target spacing of heightfield vertices (m); the exact spacing is ``2 size / (n - 1)``."""
    step_width: float = 0.4
    """Side of the square blocks (stepped) or tread depth (stairs) (m)."""
    flat_radius: float = 0.5
    """Radius of the flat spawn disc around the origin (m), for rough and stepped."""

    def __post_init__(self) -> None:
        if self.kind not in TERRAIN_KINDS:
            raise ValueError(f"TerrainConfig.kind={self.kind!r} is invalid; allowed: {TERRAIN_KINDS}")
        if not (0.0 <= self.height <= MAX_HEIGHT):
            raise ValueError(f"TerrainConfig.height={self.height!r} is invalid; allowed: 0 <= height <= 0.3")
        if not self.size > 0.0:
            raise ValueError(f"TerrainConfig.size={self.size!r} is invalid; allowed: size > 0")
        if not (0.0 < self.resolution <= self.size):
            raise ValueError(
                f"TerrainConfig.resolution={self.resolution!r} is invalid; allowed: 0 < resolution <= size"
            )
        if (2.0 * self.size / self.resolution + 1) ** 2 > _MAX_VERTICES:
            raise ValueError(
                f"TerrainConfig size={self.size!r}, resolution={self.resolution!r} give too many vertices; "
                f"allowed: at most {_MAX_VERTICES}"
            )
        if not self.step_width > 0.0:
            raise ValueError(f"TerrainConfig.step_width={self.step_width!r} is invalid; allowed: > 0")
        if not self.flat_radius >= 0.0:
            raise ValueError(f"TerrainConfig.flat_radius={self.flat_radius!r} is invalid; allowed: >= 0")

    @property
    def is_flat(self) -> bool:
        """True when the ground is the plane z = 0 (kind "flat" or zero height)."""
        return self.kind == "flat" or self.height == 0.0

    @property
    def n(self) -> int:
        """Number of heightfield vertices per side (rows = columns)."""
        return int(round(2.0 * self.size / self.resolution)) + 1

    @property
    def spacing(self) -> float:
        """Exact vertex spacing of the heightfield (m)."""
        return 2.0 * self.size / (self.n - 1)

    @cached_property
    def axis(self) -> np.ndarray:
        """Vertex coordinates along x (columns) and y (rows), shape (n,)."""
        return np.linspace(-self.size, self.size, self.n)

    @cached_property
    def grid(self) -> np.ndarray:
        """Ground height (world z, m) at the vertices, shape (n, n), ``grid[row (y), col (x)]``.
        Read-only; all zeros for a flat terrain."""
        g = np.zeros((self.n, self.n)) if self.is_flat else self._raw_grid()
        if not self.is_flat:
            g = g - self._origin_height(g)
        g.flags.writeable = False
        return g

    def _raw_grid(self) -> np.ndarray:
        x, y = np.meshgrid(self.axis, self.axis)  # (row = y, col = x)
        rng = np.random.default_rng(self.seed)
        # vertices whose cells can touch the spawn disc are made flat
        r = np.hypot(x, y) - self.flat_radius - np.sqrt(2.0) * self.spacing
        if self.kind == "rough":
            noise = fractal_noise(rng, x, y)
            w = _smoothstep(r / _BLEND_WIDTH)
            g = noise * w + (1.0 - w) * noise[self._origin_index()]
            return self._normalise(g)
        if self.kind == "stepped":
            idx = np.floor((self.axis + self.size) / self.step_width + 0.5 - 1e-9).astype(np.intp)
            blocks = rng.uniform(0.0, 1.0, size=(idx.max() + 1, idx.max() + 1))
            g = blocks[idx[:, None], idx[None, :]]
            g[r <= 0.0] = 0.5
            return self._normalise(g)
        # stairs
        k = np.floor((x - _STAIRS_START) / self.step_width + 1e-9) + 1.0
        return self.height * np.clip(k, 0.0, _STAIRS_STEPS)

    def _normalise(self, g: np.ndarray) -> np.ndarray:
        span = g.max() - g.min()
        if span <= 0.0:
            return np.zeros_like(g)
        return (g - g.min()) * (self.height / span)

    def _origin_index(self) -> tuple[int, int]:
        i = int(np.argmin(np.abs(self.axis)))
        return i, i

    def _origin_height(self, g: np.ndarray) -> float:
        return float(self._interp(g, np.zeros(1), np.zeros(1))[0])

    def _interp(self, g: np.ndarray, x: np.ndarray, y: np.ndarray) -> np.ndarray:
        """MuJoCo's triangulated surface of vertex heights ``g`` at points (x, y); clamped at the border."""
        n = self.n
        u = np.clip((x + self.size) / self.spacing, 0.0, n - 1.0)
        v = np.clip((y + self.size) / self.spacing, 0.0, n - 1.0)
        j = np.minimum(np.floor(u).astype(np.intp), n - 2)
        i = np.minimum(np.floor(v).astype(np.intp), n - 2)
        fu, fv = u - j, v - i
        h00, h01, h10, h11 = g[i, j], g[i, j + 1], g[i + 1, j], g[i + 1, j + 1]
        lower = h00 + (h01 - h00) * fu + (h11 - h01) * fv  # triangle (r,c), (r,c+1), (r+1,c+1): fu >= fv
        upper = h00 + (h10 - h00) * fv + (h11 - h10) * fu  # triangle (r,c), (r+1,c), (r+1,c+1): fu < fv
        return np.where(fu >= fv, lower, upper)

    def height_at_point(self, x: float, y: float) -> float:
        """:meth:`height_at` for one point, in plain Python (the per-tick fall test calls it per world)."""
        if self.is_flat:
            return 0.0
        n, h, g = self.n, self.spacing, self.grid
        u = min(max((x + self.size) / h, 0.0), n - 1.0)
        v = min(max((y + self.size) / h, 0.0), n - 1.0)
        j, i = min(int(u), n - 2), min(int(v), n - 2)
        fu, fv = u - j, v - i
        h00, h01, h10, h11 = float(g[i, j]), float(g[i, j + 1]), float(g[i + 1, j]), float(g[i + 1, j + 1])
        if fu >= fv:
            return h00 + (h01 - h00) * fu + (h11 - h01) * fv
        return h00 + (h10 - h00) * fv + (h11 - h10) * fu

    def height_at(self, x: np.ndarray, y: np.ndarray) -> np.ndarray:
        """Ground height (world z, m) at world points; x, y broadcastable arrays. Points outside the
        terrain get the nearest border value (MuJoCo has no ground there)."""
        x, y = np.broadcast_arrays(np.asarray(x, dtype=float), np.asarray(y, dtype=float))
        if self.is_flat:
            return np.zeros(x.shape)
        return self._interp(self.grid, x, y)

    def add_to(self, spec: mujoco.MjSpec, friction: float) -> None:
        """Add the ground geom "ground" (a plane if flat, else the heightfield "ground_hfield") to
        ``spec.worldbody`` with friction ``(friction, 0.005, 0.0001)``.

        MuJoCo combines the friction of two geoms of equal priority by the element-wise max, and the Go1
        foot geoms have ``priority=1``: set the foot friction as well if ``friction`` must take effect.
        """
        fr = [float(friction), 0.005, 0.0001]
        rgba = [0.45, 0.47, 0.5, 1.0]
        if self.is_flat:
            spec.worldbody.add_geom(
                name="ground",
                type=mujoco.mjtGeom.mjGEOM_PLANE,
                size=[self.size, self.size, 0.05],
                friction=fr,
                rgba=rgba,
            )
            return
        g = self.grid
        lo, span = float(g.min()), float(g.max() - g.min())
        spec.add_hfield(
            name="ground_hfield",
            size=[self.size, self.size, span, _HFIELD_BASE],
            nrow=self.n,
            ncol=self.n,
            userdata=((g - lo) / span).ravel().tolist(),
        )
        spec.worldbody.add_geom(
            name="ground",
            type=mujoco.mjtGeom.mjGEOM_HFIELD,
            hfieldname="ground_hfield",
            pos=[0.0, 0.0, lo],
            friction=fr,
            rgba=rgba,
        )

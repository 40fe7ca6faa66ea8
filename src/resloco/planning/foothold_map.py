"""Foothold selection on a height map: what a robot with a terrain map around its feet does.

The heuristic (and residual) foothold is moved to the nearest point, within ``search_radius``, whose
neighbourhood is flat: the relief (max − min height) of the ground within ``relief_radius`` is at most
``max_relief``. A foot that lands there has its whole sole on one surface and its shin clear of a step
edge. Where no such point exists (a steep slope) the foothold keeps its place. Either way its height is
the ground's at the chosen point, so the swing ends on the ground instead of at the height where the
leg's foot last stood (no early or late touchdown on a slope or a step).

The map is the terrain's own heightfield (:class:`~resloco.sim.terrain.TerrainConfig`), i.e. a perfect
height map; flat terrains are left alone.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache

import numpy as np
from scipy.ndimage import maximum_filter, minimum_filter

from resloco.robots import go1
from resloco.sim.terrain import TerrainConfig


@dataclass(frozen=True)
class FootholdMapConfig:
    search_radius: float = 0.1
    """Farthest a foothold is moved (m)."""
    search_step: float = 0.02
    """Spacing of the candidate points (m)."""
    relief_radius: float = 0.04
    """Half-width of the neighbourhood whose relief is checked (m), rounded to heightfield vertices (one
    vertex either side at the default 4 cm spacing). Two vertices also move feet off gentle slopes,
    which costs balance on rough ground (docs/design.md, "Footholds on a height map")."""
    max_relief: float = 0.02
    """Largest relief (m) of a safe foothold's neighbourhood."""

    def __post_init__(self):
        if not 0.0 <= self.search_radius <= 0.3:
            raise ValueError(f"search_radius {self.search_radius} must be in [0, 0.3] m")
        if not self.search_step > 0.0:
            raise ValueError(f"search_step {self.search_step} must be > 0")
        if not self.relief_radius >= 0.0 or not self.max_relief >= 0.0:
            raise ValueError(f"relief_radius {self.relief_radius} and max_relief {self.max_relief} must be >= 0")

    def offsets(self) -> np.ndarray:
        """Candidate offsets (M, 2), nearest first (the first is (0, 0))."""
        n = int(np.floor(self.search_radius / self.search_step + 1e-9))
        g = np.arange(-n, n + 1) * self.search_step
        xy = np.stack(np.meshgrid(g, g), axis=-1).reshape(-1, 2)
        d = np.hypot(xy[:, 0], xy[:, 1])
        keep = d <= self.search_radius + 1e-9
        xy, d = xy[keep], d[keep]
        return xy[np.lexsort((xy[:, 1], xy[:, 0], d))]


@lru_cache(maxsize=256)
def relief_grid(terrain: TerrainConfig, radius: float) -> np.ndarray:
    """max − min of the terrain's vertex heights over a (2k+1)² window, k = round(radius / spacing);
    float32, same layout as ``terrain.grid``."""
    k = int(round(radius / terrain.spacing))
    g = terrain.grid
    size = 2 * k + 1
    return (maximum_filter(g, size=size, mode="nearest") - minimum_filter(g, size=size, mode="nearest")).astype(
        np.float32)


def select_footholds(terrains, footholds_w: np.ndarray, cfg: FootholdMapConfig = FootholdMapConfig(),
                     map_offset: np.ndarray | None = None) -> np.ndarray:
    """Footholds (N, 4, 3) moved to flat ground and set on it; ``terrains`` (N,) TerrainConfig or None.
    Envs on flat ground (or with no terrain) are returned unchanged.

    ``map_offset`` (N, 3): where the controller's frame sits in the terrain's, p_terrain = p + offset. A
    robot's height map is built around the robot, in the frame of its own state estimate; with an
    estimator that drifts, the offset is the estimate's error (true minus estimated position), so the map
    stays aligned with the ground under the robot."""
    out = np.array(footholds_w, dtype=float, copy=True)
    envs = [i for i, tc in enumerate(terrains) if tc is not None and not tc.is_flat]
    if not envs:
        return out
    off = np.zeros((len(envs), 3)) if map_offset is None else np.asarray(map_offset, dtype=float)[envs]
    offsets = _offsets(cfg)
    xy = out[envs, :, None, :2] + off[:, None, None, :2] + offsets[None, None]  # (E, 4, M, 2), terrain frame
    size = np.array([terrains[i].size for i in envs])[:, None, None]
    spacing = np.array([terrains[i].spacing for i in envs])[:, None, None]
    last = np.array([terrains[i].n - 1 for i in envs])[:, None, None]
    col = np.minimum(np.maximum(np.rint((xy[..., 0] + size) / spacing).astype(np.intp), 0), last)
    row = np.minimum(np.maximum(np.rint((xy[..., 1] + size) / spacing).astype(np.intp), 0), last)
    ok = np.empty(xy.shape[:3], dtype=bool)
    for e, i in enumerate(envs):
        ok[e] = relief_grid(terrains[i], cfg.relief_radius)[row[e], col[e]] <= cfg.max_relief
    pick = np.where(ok.any(axis=2), ok.argmax(axis=2), 0)  # the nearest flat point, else stay
    chosen = np.take_along_axis(xy, pick[..., None, None], axis=2)[:, :, 0]  # (E, 4, 2)
    out[envs, :, :2] = chosen - off[:, None, :2]
    r = go1.FOOT_RADIUS
    for e, i in enumerate(envs):
        h = terrains[i].height_at_point
        out[i, :, 2] = [h(x, y) + r - off[e, 2] for x, y in chosen[e].tolist()]
    return out


@lru_cache(maxsize=16)
def _offsets(cfg: FootholdMapConfig) -> np.ndarray:
    return cfg.offsets()

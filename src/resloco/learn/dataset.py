"""Chunked on-disk store of residual-dynamics samples collected while π_RF trains (paper III.D).

Each sample at a 100 Hz control tick k: o_RD = [φ (3), ω_b (3), θ (12), θ̇ (12), τ (12), a_b (3), f̂_{k−1} (12)]
∈ R⁵⁷ (proprioception, the filtered accelerometer and the previous filtered residual; see
:mod:`resloco.residual.learned`) and the label f̂_k (12), with the episode id and the tick
within the episode, so a history window and a split by episode can be rebuilt. Chunks are ``.npz`` files
written atomically (``chunk_<writer>_<n>.npz``); a crash loses at most the unwritten buffer.
"""

from __future__ import annotations

import glob
import os

import numpy as np

from resloco.files import atomic_write
from resloco.residual.learned import OBS_RD_DIM  # re-exported: the dataset's o_RD width


class DatasetWriter:
    def __init__(self, root: str, writer_id: int = 0, chunk_size: int = 50_000, max_samples: int | None = None):
        self.root, self.writer_id, self.chunk_size = root, writer_id, chunk_size
        self.max_samples = max_samples
        os.makedirs(root, exist_ok=True)
        existing = sorted(glob.glob(os.path.join(root, f"chunk_{writer_id:02d}_*.npz")))
        self.n_chunks = len(existing)
        self.written = sum(int(np.load(p)["label"].shape[0]) for p in existing)
        self._buf: dict[str, list] = {"obs_rd": [], "label": [], "episode": [], "tick": []}
        self._buffered = 0

    @property
    def full(self) -> bool:
        return self.max_samples is not None and self.written + self._buffered >= self.max_samples

    def add(self, obs_rd: np.ndarray, label: np.ndarray, episode: np.ndarray, tick: np.ndarray) -> None:
        if self.full:
            return
        self._buf["obs_rd"].append(obs_rd.astype(np.float32))
        self._buf["label"].append(label.astype(np.float32))
        self._buf["episode"].append(episode.astype(np.int64))
        self._buf["tick"].append(tick.astype(np.int32))
        self._buffered += len(label)
        if self._buffered >= self.chunk_size:
            self.flush()

    def flush(self) -> None:
        if self._buffered == 0:
            return
        arrays = {k: np.concatenate(v) for k, v in self._buf.items()}
        path = os.path.join(self.root, f"chunk_{self.writer_id:02d}_{self.n_chunks:05d}.npz")
        atomic_write(path, lambda tmp: np.savez(tmp, **arrays))
        self.n_chunks += 1
        self.written += self._buffered
        self._buf = {k: [] for k in self._buf}
        self._buffered = 0


def load_dataset(root: str) -> dict[str, np.ndarray]:
    """All chunks concatenated, ordered by writer then chunk (samples of an env stay in order)."""
    paths = sorted(glob.glob(os.path.join(root, "chunk_*.npz")))
    if not paths:
        raise ValueError(f"no dataset chunks under {root}")
    parts = [dict(np.load(p)) for p in paths]
    width = parts[0]["obs_rd"].shape[1]
    if width != OBS_RD_DIM:
        raise ValueError(f"dataset {root!r} has {width}-wide o_RD frames; this version needs {OBS_RD_DIM} "
                         f"(the 54-wide datasets predate the accelerometer in o_RD: collect a new one)")
    return {k: np.concatenate([p[k] for p in parts]) for k in parts[0]}


def dataset_size(root: str) -> tuple[int, int]:
    """(samples, bytes on disk)."""
    paths = glob.glob(os.path.join(root, "chunk_*.npz"))
    return sum(int(np.load(p)["label"].shape[0]) for p in paths), sum(os.path.getsize(p) for p in paths)

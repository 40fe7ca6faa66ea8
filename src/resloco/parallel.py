"""Where episodes and training workers run: in this process, a local process pool, or a Ray cluster.

``--ray ADDRESS`` on ``resloco eval``, ``resloco experiment ablation|weights`` and ``resloco train``
selects Ray: ``local`` starts a Ray instance on this machine, ``auto`` joins the cluster this machine
belongs to (``ray start --head`` on one node, ``ray start --address HEAD:6379`` on the others), and any
other value is passed to ``ray.init(address=...)``. Episodes become Ray tasks (one per batch, the same
batches as the local pool, so the results are the same); training workers become Ray actors. Without
``--ray`` nothing imports Ray.
"""

from __future__ import annotations

import atexit
import multiprocessing as mp
from concurrent.futures import ProcessPoolExecutor
from concurrent.futures.process import BrokenProcessPool
from dataclasses import dataclass


def init_ray(address: str) -> None:
    """Connect to (or start, for ``local``) a Ray cluster once per process."""
    try:
        import ray
    except ImportError:  # pragma: no cover - a declared dependency
        raise ValueError("--ray needs the ray package: pip install 'ray>=2.9'") from None
    if ray.is_initialized():
        return
    if not address:
        raise ValueError("--ray address is empty; allowed: local, auto, or a cluster address (host:port)")
    kw = {"include_dashboard": False, "log_to_driver": False, "configure_logging": False}
    try:
        if address == "local":
            ray.init(**kw)
        else:
            ray.init(address=address, **kw)
    except ConnectionError as e:
        raise ValueError(f"--ray {address!r}: no Ray cluster to connect to ({e})") from None


def one_thread() -> None:
    """Run this process's thread pools, torch's and every BLAS library's (numpy's, SciPy's LAPACK that
    the MPC's least-distance form calls), on one thread: the body of a worker process that shares the
    machine's cores with other workers, where a pool's waiting threads would take time from them."""
    import torch
    from threadpoolctl import threadpool_limits

    torch.set_num_threads(1)
    threadpool_limits(limits=1, user_api="blas")


def ray_dead_errors() -> tuple:
    """The exceptions by which Ray reports a dead actor or worker."""
    from ray.exceptions import RayActorError, WorkerCrashedError

    return (RayActorError, WorkerCrashedError)


_POOLS: dict[int, ProcessPoolExecutor] = {}
"""The local process pools, one per size, kept for the life of this process: a spawned worker loads the
compiled kernels (numba's cache) once, not once per call."""


def _pool(jobs: int) -> ProcessPoolExecutor:
    if jobs not in _POOLS:
        _POOLS[jobs] = ProcessPoolExecutor(max_workers=jobs, mp_context=mp.get_context("spawn"))
    return _POOLS[jobs]


@atexit.register
def _close_pools() -> None:
    for pool in _POOLS.values():
        pool.shutdown(wait=False, cancel_futures=True)
    _POOLS.clear()


@dataclass(frozen=True)
class Backend:
    """Runs a module-level function over a list of tasks: in order here (``jobs`` 1), in ``jobs`` spawned
    processes (a pool kept for later calls; a pool whose worker died is replaced on the next), or as Ray
    tasks (``ray`` set; at most ``ray_in_flight`` at a time, None: as many as the
    cluster takes). The results are in task order either way."""

    jobs: int = 1
    ray: str | None = None
    ray_in_flight: int | None = None

    def __post_init__(self):
        if self.jobs < 1:
            raise ValueError(f"jobs {self.jobs} must be >= 1")
        if self.ray_in_flight is not None and self.ray_in_flight < 1:
            raise ValueError(f"ray_in_flight {self.ray_in_flight} must be >= 1 (or None)")

    def map(self, fn, tasks: list) -> list:
        if self.ray is not None:
            import ray

            init_ray(self.ray)
            remote = ray.remote(num_cpus=1)(fn)
            if self.ray_in_flight is None:
                return ray.get([remote.remote(t) for t in tasks])
            refs, pending = [], []
            for t in tasks:
                if len(pending) >= self.ray_in_flight:
                    _, pending = ray.wait(pending, num_returns=1)
                refs.append(remote.remote(t))
                pending.append(refs[-1])
            return ray.get(refs)
        if self.jobs == 1 or len(tasks) <= 1:
            return [fn(t) for t in tasks]
        try:
            return list(_pool(self.jobs).map(fn, tasks))
        except BrokenProcessPool:
            _POOLS.pop(self.jobs, None)
            raise

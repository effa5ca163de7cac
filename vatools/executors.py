"""Where sharded work runs: in-process (``serial``), a local process pool (``local``, the default) or Ray.

An executor maps a picklable function over picklable jobs and returns the results in job order. The
scoring shards return accumulator states whose sums are exact (:mod:`vatools.metrics.exact_sum`), so the
merged result is bit-identical whichever executor ran them and however the tokens were split.
"""

from __future__ import annotations

import multiprocessing as mp
import os
from collections.abc import Callable, Sequence
from typing import Any

from .errors import ConfigError

EXECUTORS = ("serial", "local", "ray")


class SerialExecutor:
    """Runs every job in the calling process."""

    name = "serial"
    workers = 1

    def map(self, fn: Callable, jobs: Sequence) -> list:
        """``fn`` over ``jobs`` in this process, in order."""
        return [fn(job) for job in jobs]

    def close(self) -> None:
        """Nothing to release."""
        pass


class LocalExecutor:
    """A process pool on this machine (``fork`` where the platform has it, so unguarded scripts work)."""

    name = "local"

    def __init__(self, workers: int | None = None):
        self.workers = max(1, int(workers or os.cpu_count() or 1))

    def map(self, fn: Callable, jobs: Sequence) -> list:
        """``fn`` over ``jobs`` in a process pool, results in job order."""
        if self.workers == 1 or len(jobs) <= 1:
            return [fn(job) for job in jobs]
        method = "fork" if "fork" in mp.get_all_start_methods() else "spawn"
        with mp.get_context(method).Pool(min(self.workers, len(jobs))) as pool:
            return pool.map(fn, jobs, chunksize=1)

    def close(self) -> None:
        """Nothing to release (each map has its own pool)."""
        pass


class RayExecutor:
    """Ray tasks (extra ``vatools[ray]``): connects to ``address`` or starts a local instance of ``workers`` CPUs."""

    name = "ray"

    def __init__(self, address: str | None = None, workers: int | None = None):
        try:
            import ray
        except ImportError as exc:
            from .errors import MissingExtraError
            raise MissingExtraError("the ray executor needs the 'ray' extra: pip install 'vatools[ray]'") from exc
        self._ray = ray
        self._started = False
        if not ray.is_initialized():
            kw: dict[str, Any] = {"include_dashboard": False, "log_to_driver": False}
            if address is not None:
                kw["address"] = address
            else:
                kw["num_cpus"] = int(workers or os.cpu_count() or 1)
            ray.init(**kw)
            self._started = True
        self.workers = int(ray.cluster_resources().get("CPU", 1))

    def map(self, fn: Callable, jobs: Sequence) -> list:
        """``fn`` over ``jobs`` as Ray tasks, results in job order."""
        task = self._ray.remote(fn)
        return self._ray.get([task.remote(job) for job in jobs])

    def close(self) -> None:
        """Shut down the Ray instance this executor started (if any)."""
        if self._started:
            self._ray.shutdown()
            self._started = False


def get_executor(executor: Any = "local", *, workers: int | None = None, address: str | None = None):
    """An executor object from a name in :data:`EXECUTORS` (or the object itself)."""
    if not isinstance(executor, str):
        return executor
    if executor == "serial":
        return SerialExecutor()
    if executor == "local":
        return LocalExecutor(workers)
    if executor == "ray":
        return RayExecutor(address, workers)
    raise ConfigError(f"unknown executor {executor!r}; expected one of {EXECUTORS}")


def split_evenly(items: Sequence, shards: int) -> list[list]:
    """``shards`` contiguous, order-preserving chunks of ``items`` (empty chunks dropped)."""
    shards = max(1, min(int(shards), len(items) or 1))
    size, extra = divmod(len(items), shards)
    out, start = [], 0
    for i in range(shards):
        stop = start + size + (1 if i < extra else 0)
        if stop > start:
            out.append(list(items[start:stop]))
        start = stop
    return out

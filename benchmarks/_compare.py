"""Side-by-side timing for the benchmarks: interleaved runs, a warm-up, medians and spread, wall and CPU time.

Each case is a zero-argument callable. ``compare`` runs one warm-up call of every case, then ``repeats`` rounds
in which every case runs once (interleaved, so drift in the machine's speed hits all cases alike), and
reports per case the median, min and max wall time and the median CPU time of the process (all threads).
A pause before every timed call lets the previous library's worker threads stop spinning (OpenMP pools keep
cores busy for a while after a parallel region).

With ``isolate`` every timed call runs in a child forked from the parent (which holds the inputs), after an
untimed call of the same case in that child: large dense-matrix work is 40-60 % slower, for several calls,
after another library has reshaped the allocator's heap (scipy's ``sqrtm`` does), so in one process the case
that runs after the heaviest peer would pay for it.
"""

from __future__ import annotations

import multiprocessing
import os
import statistics
import time
from collections.abc import Callable


def _timed(fn: Callable[[], object], warm: bool) -> tuple[float, float, object]:
    if warm:
        fn()
    c0, t0 = time.process_time(), time.perf_counter()
    value = fn()
    return time.perf_counter() - t0, time.process_time() - c0, value


def _child(conn, fn, warm):
    try:
        conn.send(_timed(fn, warm))
    except BaseException as e:   # noqa: BLE001 - report anything to the parent
        conn.send(e)
    conn.close()


def _run_isolated(fn: Callable[[], object]) -> tuple[float, float, object]:
    ctx = multiprocessing.get_context("fork")
    parent, child = ctx.Pipe(duplex=False)
    proc = ctx.Process(target=_child, args=(child, fn, True))
    proc.start()
    child.close()
    out = parent.recv()
    proc.join()
    if isinstance(out, BaseException):
        raise out
    return out


def compare(cases: dict[str, Callable[[], object]], repeats: int = 3, warmup: int = 1,
            pause: float = 0.5, isolate: bool = False) -> dict[str, dict]:
    """``{name: {"wall": [...], "cpu": [...], "median": s, "min": s, "max": s, "cpu_median": s, "value": last}}``."""
    out: dict[str, dict] = {name: {"wall": [], "cpu": []} for name in cases}
    if not isolate:
        for _ in range(warmup):
            for name, fn in cases.items():
                out[name]["value"] = fn()
    for _ in range(repeats):
        for name, fn in cases.items():
            time.sleep(pause)
            wall, cpu, value = _run_isolated(fn) if isolate else _timed(fn, False)
            out[name]["wall"].append(wall)
            out[name]["cpu"].append(cpu)
            out[name]["value"] = value
    for r in out.values():
        r.update(median=statistics.median(r["wall"]), min=min(r["wall"]), max=max(r["wall"]),
                 cpu_median=statistics.median(r["cpu"]))
    return out


def describe(result: dict, unit: float = 1.0, suffix: str = "s") -> str:
    """``1.23 s (1.20-1.31, CPU 2.40 s)``."""
    def f(v):
        return f"{v / unit:.3g}"
    return (f"{f(result['median'])} {suffix} ({f(result['min'])}-{f(result['max'])}, "
            f"CPU {f(result['cpu_median'])} {suffix})")


def threads_note() -> str:
    """What sets the BLAS and torch thread counts, for the benchmark header."""
    keys = ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS")
    env = ", ".join(f"{k}={os.environ[k]}" for k in keys if k in os.environ) or "no thread variables set"
    return f"{os.cpu_count()} cores, {env}"

"""PDMS throughput: scenes scored per second, one process and a process pool, in one run.

    python benchmarks/pdms_bench.py [--scenes 64] [--repeat 3] [--workers 2]

Scenes are the synthetic benchmark's PDMS scenes (8 per world scene) scored with the logged ego plan. As the
target is stated (NAVSIM caches PDM-Closed too), the PDM-Closed references are computed first and not timed;
their cost is printed separately. NAVSIM's own scorer needs nuplan-devkit, its maps and a metric cache, none
of which exist here, so no side-by-side peer run is possible: the printed ratio is against the 200 scenes/s
target (NAVSIM navtest: 12,146 scenes).
"""

import argparse
import multiprocessing as mp
import os
import time

import numpy as np

from vatools.metrics import pdms
from vatools.metrics.pdms.reference import pdm_closed_reference
from vatools.synthetic.pdms_scenes import pdm_scenes
from vatools.synthetic.samples import scene_samples
from vatools.synthetic.world import make_scene

TARGET = 200.0
_JOBS = None


def _score_chunk(bounds):
    lo, hi = bounds
    scenes, plans = _JOBS
    return [r.score for r in pdms.score_scenes(scenes[lo:hi], plans[lo:hi])]


def main():
    global _JOBS
    ap = argparse.ArgumentParser()
    ap.add_argument("--scenes", type=int, default=64)
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--workers", type=int, default=2)
    args = ap.parse_args()
    scenes, plans = [], []
    for index in range(args.scenes):
        world = make_scene(0, index)
        samples = {s.token: s for s in scene_samples(world)}
        for token, scene in pdm_scenes(world).items():
            scenes.append(scene)
            plans.append(samples[token].trajectory)
    proto = pdms.load_pdms_protocol()
    t0 = time.perf_counter()
    for scene in scenes:
        scene.reference = pdm_closed_reference(scene, protocol=proto)
    ref_s = time.perf_counter() - t0
    _JOBS = (scenes, plans)
    n = len(scenes)

    best_1 = np.inf
    for _ in range(args.repeat):
        t0 = time.perf_counter()
        single = [r.score for r in pdms.score_scenes(scenes, plans)]
        best_1 = min(best_1, time.perf_counter() - t0)

    chunk = -(-n // (args.workers * 4))
    bounds = [(i, min(i + chunk, n)) for i in range(0, n, chunk)]
    best_p = np.inf
    with mp.get_context("fork").Pool(args.workers) as pool:
        pool.map(_score_chunk, bounds[:args.workers])   # warm the workers up
        for _ in range(args.repeat):
            t0 = time.perf_counter()
            pooled = [s for part in pool.map(_score_chunk, bounds) for s in part]
            best_p = min(best_p, time.perf_counter() - t0)
    assert pooled == single, "the pool must give the same scores as one process"
    print(f"{n} PDMS scenes on {os.cpu_count()} CPUs (PDM-Closed references, untimed below: {ref_s:.1f} s, "
          f"{n / ref_s:.0f} scenes/s)")
    print(f"  1 process   : {best_1:.3f} s  {n / best_1:7.0f} scenes/s  ({n / best_1 / TARGET:.1f}x the "
          f"{TARGET:.0f}/s target)")
    print(f"  {args.workers} processes : {best_p:.3f} s  {n / best_p:7.0f} scenes/s  ({n / best_p / TARGET:.1f}x)")
    print(f"  mean PDMS of the logged ego: {np.mean(single):.4f}")


if __name__ == "__main__":
    main()

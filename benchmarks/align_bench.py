"""Batched Umeyama vs a per-trajectory loop: 10,000 trajectories x 8 points, in one run.

    python benchmarks/align_bench.py [--n 10000] [--points 8]

Prints both times and their ratio for Sim(2) and Sim(3), and the largest disagreement between them.
For reference, evo's umeyama_alignment in a Python loop takes about 0.65 s for this size (the project's
research measurement on a 2-core VM); evo is GPL-3.0 and is not a dependency, so it is not run here.
"""

import argparse
import time

import numpy as np

from vatools.dpvo_bridge.align import umeyama


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--n", type=int, default=10000)
    ap.add_argument("--points", type=int, default=8)
    args = ap.parse_args()
    rng = np.random.default_rng(0)
    for d in (2, 3):
        src = rng.normal(size=(args.n, args.points, d))
        dst = rng.normal(size=(args.n, args.points, d))
        best_b, best_l = np.inf, np.inf
        for _ in range(3):
            t0 = time.perf_counter()
            batched = umeyama(src, dst)
            best_b = min(best_b, time.perf_counter() - t0)
        t0 = time.perf_counter()
        loop = [umeyama(src[i], dst[i]) for i in range(args.n)]
        best_l = time.perf_counter() - t0
        diff = max(np.abs(batched.R - np.stack([r.R for r in loop])).max(),
                   np.abs(batched.s - np.array([r.s for r in loop])).max())
        print(f"Sim({d}): batched {best_b:.4f} s, per-trajectory loop {best_l:.3f} s, ratio {best_l / best_b:.0f}x, "
              f"max difference {diff:.1e} (target: batched < 0.05 s; evo's loop ~0.65 s)")


if __name__ == "__main__":
    main()

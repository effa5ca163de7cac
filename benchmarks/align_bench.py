"""Batched Umeyama vs evo's own ``umeyama_alignment`` called per trajectory: 10,000 trajectories x 8 points.

    python benchmarks/align_bench.py [--n 10000] [--points 8] [--repeats 5] [--pause 0.1]

evo (GPL-3.0, not a dependency) is run where it installs: ``pip install --no-deps evo`` (its geometry module
needs only numpy); otherwise its column is skipped with the reason. Interleaved runs, one warm-up, medians
of ``--repeats`` with min-max and CPU time, for Sim(2) and Sim(3) on random point sets and on road-like
trajectories (near-planar, near-straight: the degenerate end of the 3-D rotation), with the largest
disagreement in s, R and t. Each timed call follows ``--pause`` idle seconds; on this project's machine a
10 ms call can run up to 30 % slower after an idle gap than back to back (``--pause 0``), evo's 0.6 s hardly.
"""

import argparse

import numpy as np
from _compare import compare, describe, threads_note

from vatools.dpvo_bridge.align import umeyama


def evo_loop():
    try:
        from evo.core.geometry import umeyama_alignment
    except ImportError as e:
        return None, str(e)

    def run(src, dst):
        out = [umeyama_alignment(a.T, b.T, True) for a, b in zip(src, dst, strict=True)]
        R = np.stack([o[0] for o in out])
        return np.array([o[2] for o in out]), R, np.stack([o[1] for o in out])
    return run, None


def inputs(kind, n, points, d, rng):
    if kind == "random":
        return rng.normal(size=(n, points, d)), rng.normal(size=(n, points, d))
    t = np.arange(1, points + 1) * 0.5
    v, k = rng.uniform(1, 15, (n, 1)), rng.normal(0, 0.03, (n, 1))
    gt = np.stack([v * t * np.cos(k * v * t), v * t * np.sin(k * v * t)], -1)
    if d == 3:
        gt = np.concatenate([gt, 0.02 * rng.normal(size=(n, points, 1))], -1)
    est = 0.7 * gt + rng.normal(0, 0.2, gt.shape)          # a VO track: wrong scale, noisy
    return est, gt


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--n", type=int, default=10000)
    ap.add_argument("--points", type=int, default=8)
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--pause", type=float, default=0.1, help="idle seconds before each timed call")
    args = ap.parse_args()
    evo, why = evo_loop()
    print(f"Umeyama, {args.n} x {args.points} points; {threads_note()}")
    if evo is None:
        print(f"  evo: skipped ({why})")
    rng = np.random.default_rng(0)
    for kind in ("random", "road-like"):
        for d in (2, 3):
            src, dst = inputs(kind, args.n, args.points, d, rng)
            cases = {"vatools": lambda src=src, dst=dst: umeyama(src, dst)}
            if evo is not None:
                cases["evo"] = lambda src=src, dst=dst: evo(src, dst)
            res = compare(cases, repeats=args.repeats, pause=args.pause)
            ours = res["vatools"]
            line = f"  Sim({d}) {kind:9s} vatools {describe(ours, 1e-3, 'ms')}"
            if evo is not None:
                e = res["evo"]
                s, R, t = ours["value"][:3]
                es, eR, et = e["value"]
                diff = max(np.abs(s - es).max(), np.abs(R - eR).max(), np.abs(t - et).max())
                line += (f"; evo {describe(e, 1e-3, 'ms')}: {e['median'] / ours['median']:.0f}x "
                         f"(CPU {e['cpu_median'] / ours['cpu_median']:.0f}x), largest difference {diff:.1e}")
            print(line)


if __name__ == "__main__":
    main()

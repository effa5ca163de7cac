"""Time the open-loop planning metrics on a nuScenes-val-sized batch: 6,019 samples x 6 steps x 32 agents.

    python benchmarks/planning_bench.py [--samples 6019] [--agents 32] [--repeat 3]

Prints the best-of-N time per preset and their total. The anchors' own metric code takes about 7 s (UniAD)
to 77 s (BEV-Planner) on the same size (measured by the project's research on a 2-core VM, one thread).
"""

import argparse
import time

import numpy as np

from vatools.metrics.planning import PRESETS, open_loop_metrics

CATEGORIES = np.array(["vehicle.car", "vehicle.truck", "human.pedestrian.adult", "vehicle.bicycle",
                       "movable_object.barrier", "movable_object.trafficcone"], dtype=object)


def make_inputs(n: int, a: int, t: int = 6, seed: int = 0):
    """Smooth ego trajectories and agents scattered in the 100 m x 100 m grid, moving at walking-to-city speed."""
    rng = np.random.default_rng(seed)
    speed = rng.uniform(0, 12, n)[:, None]
    curv = rng.normal(0, 0.02, n)[:, None]
    s = speed * 0.5 * np.arange(1, t + 1)
    heading = curv * s
    gt = np.stack([np.cumsum(speed * 0.5 * np.cos(heading), 1), np.cumsum(speed * 0.5 * np.sin(heading), 1)], -1)
    pred = gt + rng.normal(0, 0.3, gt.shape).cumsum(1)
    valid = np.ones((n, t), bool)
    valid[rng.random(n) < 0.1, 4:] = False  # ~10 % truncated futures
    start = rng.uniform(-45, 45, (n, a, 1, 2))
    vel = rng.normal(0, 3, (n, a, 1, 2))
    xy = start + vel * 0.5 * np.arange(t + 1)[None, None, :, None]
    yaw = np.broadcast_to(np.arctan2(vel[..., 1], vel[..., 0]), (n, a, t + 1)).copy()
    size = np.stack([rng.uniform(0.5, 8, (n, a)), rng.uniform(0.5, 2.6, (n, a))], -1)
    agents = {"xy": xy, "yaw": yaw, "size": size, "category": CATEGORIES[rng.integers(len(CATEGORIES), size=(n, a))],
              "valid": rng.random((n, a, t + 1)) < 0.9}
    return pred, gt, valid, agents, np.arctan2(np.gradient(pred[..., 1], axis=1), np.gradient(pred[..., 0], axis=1))


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--samples", type=int, default=6019)
    ap.add_argument("--agents", type=int, default=32)
    ap.add_argument("--repeat", type=int, default=3)
    args = ap.parse_args()
    pred, gt, valid, agents, pred_yaw = make_inputs(args.samples, args.agents)
    total = 0.0
    print(f"{args.samples} samples x 6 steps x {args.agents} agents")
    for preset in PRESETS:
        best = np.inf
        for _ in range(args.repeat):
            t0 = time.perf_counter()
            r = open_loop_metrics(pred, gt, valid, agents, conventions=preset, pred_yaw=pred_yaw, gt_yaw=None)
            best = min(best, time.perf_counter() - t0)
        total += best
        rep = r.summary["reported"]
        print(f"  {preset:18s} {best:7.3f} s   L2@avg {rep['L2@avg']:.3f} m   Col@avg {100 * rep['Col@avg']:.2f} %")
    print(f"  all presets        {total:7.3f} s   (target < 1 s; anchors: UniAD ~7 s ... BEV-Planner ~77 s)")


if __name__ == "__main__":
    main()

"""Time the open-loop planning metrics: every preset on a nuScenes-val-sized batch, and scaling to 100k samples.

    python benchmarks/planning_bench.py [--samples 6019] [--agents 32] [--repeats 3] [--large 100000]

Three measurements, each interleaved with a warm-up and medians of ``--repeats`` (min-max, CPU time):
  1. each preset alone (``open_loop_metrics``), all of them together and the first five together
     (``open_loop_metrics_by_preset``, which checks the inputs once and shares agent activity, headings,
     neighbour lists and GT-pass collisions), on agents scattered over the 100 m grid (``--agents`` per
     sample);
  2. the same on road-like scenes: ~25 boxes per sample in lanes beside and ahead of the ego;
  3. all presets at ``--large`` samples, and the time per sample against (1): linear means a ratio near 1.
The anchors' own metric code takes about 7 s (UniAD) to 77 s (BEV-Planner) at 6,019 samples (measured by
the project's research on a 2-core VM, one thread); it needs their repositories' environments and is not
run here.
"""

import argparse

import numpy as np
from _compare import compare, describe, threads_note

from vatools.metrics.planning import PRESETS, open_loop_metrics, open_loop_metrics_by_preset

#: the presets vatools had before the UNIVERSE release's two (the five the speed goal was first set for)
FIRST_FIVE = ("vatools", "stp3_legacy", "uniad_legacy", "vad_legacy", "bevplanner_legacy")
CATEGORIES = np.array(["vehicle.car", "vehicle.truck", "human.pedestrian.adult", "vehicle.bicycle",
                       "movable_object.barrier", "movable_object.trafficcone"], dtype=object)


def _ego(rng, n, t):
    speed = rng.uniform(0, 12, n)[:, None]
    curv = rng.normal(0, 0.02, n)[:, None]
    heading = curv * speed * 0.5 * np.arange(1, t + 1)
    gt = np.stack([np.cumsum(speed * 0.5 * np.cos(heading), 1), np.cumsum(speed * 0.5 * np.sin(heading), 1)], -1)
    pred = gt + rng.normal(0, 0.3, gt.shape).cumsum(1)
    valid = np.ones((n, t), bool)
    valid[rng.random(n) < 0.1, 4:] = False  # ~10 % truncated futures
    return pred, gt, valid


def make_inputs(n: int, a: int, t: int = 6, seed: int = 0):
    """Smooth ego trajectories and agents scattered in the 100 m x 100 m grid, moving at walking-to-city speed."""
    rng = np.random.default_rng(seed)
    pred, gt, valid = _ego(rng, n, t)
    start = rng.uniform(-45, 45, (n, a, 1, 2))
    vel = rng.normal(0, 3, (n, a, 1, 2))
    xy = start + vel * 0.5 * np.arange(t + 1)[None, None, :, None]
    yaw = np.broadcast_to(np.arctan2(vel[..., 1], vel[..., 0]), (n, a, t + 1)).copy()
    size = np.stack([rng.uniform(0.5, 8, (n, a)), rng.uniform(0.5, 2.6, (n, a))], -1)
    agents = {"xy": xy, "yaw": yaw, "size": size, "category": CATEGORIES[rng.integers(len(CATEGORIES), size=(n, a))],
              "valid": rng.random((n, a, t + 1)) < 0.9}
    return pred, gt, valid, agents, np.arctan2(np.gradient(pred[..., 1], axis=1), np.gradient(pred[..., 0], axis=1))


def make_road_inputs(n: int, a: int = 25, t: int = 6, seed: int = 0):
    """Road-like density: cars in three lanes (-3.5, 0, +3.5 m) from 60 m behind to 80 m ahead, at traffic speed."""
    rng = np.random.default_rng(seed)
    pred, gt, valid = _ego(rng, n, t)
    lane = rng.choice([-3.5, 0.0, 3.5], (n, a))
    x0 = rng.uniform(-60, 80, (n, a))
    v = rng.uniform(0, 14, (n, a))
    steps = 0.5 * np.arange(t + 1)
    xy = np.stack([x0[..., None] + v[..., None] * steps, np.broadcast_to(lane[..., None], (n, a, t + 1))], -1)
    yaw = np.zeros((n, a, t + 1))
    size = np.stack([rng.uniform(3.8, 5.2, (n, a)), rng.uniform(1.7, 2.1, (n, a))], -1)
    cat = np.where(rng.random((n, a)) < 0.85, "vehicle.car", "vehicle.truck").astype(object)
    agents = {"xy": xy, "yaw": yaw, "size": size, "category": cat, "valid": rng.random((n, a, t + 1)) < 0.95}
    return pred, gt, valid, agents, np.arctan2(np.gradient(pred[..., 1], axis=1), np.gradient(pred[..., 0], axis=1))


def measure(label, inputs, repeats):
    pred, gt, valid, agents, pred_yaw = inputs
    cases = {p: (lambda p=p: open_loop_metrics(pred, gt, valid, agents, conventions=p, pred_yaw=pred_yaw))
             for p in PRESETS}
    cases["all presets, shared"] = lambda: open_loop_metrics_by_preset(pred, gt, valid, agents, pred_yaw=pred_yaw)
    cases["first five, shared"] = lambda: open_loop_metrics_by_preset(pred, gt, valid, agents, pred_yaw=pred_yaw,
                                                                     presets=FIRST_FIVE)
    res = compare(cases, repeats=repeats, pause=0.0)
    alone = sum(res[p]["median"] for p in PRESETS)
    print(f"{label}:")
    for name, r in res.items():
        print(f"  {name:24s} {describe(r)}")
    shared, five = res["all presets, shared"]["median"], res["first five, shared"]["median"]
    print(f"  sum of the presets alone {alone:.3f} s; all {len(PRESETS)} shared {shared:.3f} s, the first five "
          f"shared {five:.3f} s (target < 1 s)")
    return res["all presets, shared"]["median"]


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--samples", type=int, default=6019)
    ap.add_argument("--agents", type=int, default=32)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--large", type=int, default=100000)
    args = ap.parse_args()
    print(f"open-loop planning, 6 steps; {threads_note()}")
    base = measure(f"{args.samples} samples x {args.agents} scattered agents",
                   make_inputs(args.samples, args.agents), args.repeats)
    measure(f"{args.samples} samples, road-like (25 boxes in lanes)", make_road_inputs(args.samples), args.repeats)
    if args.large:
        pred, gt, valid, agents, pred_yaw = make_inputs(args.large, args.agents, seed=1)
        r = compare({"all": lambda: open_loop_metrics_by_preset(pred, gt, valid, agents, pred_yaw=pred_yaw)},
                    repeats=1, warmup=0)["all"]
        ratio = (r["median"] / args.large) / (base / args.samples)
        print(f"{args.large} samples x {args.agents} agents, all presets shared: {describe(r)}; per sample "
              f"{ratio:.2f}x the {args.samples}-sample run (1.00 = linear)")


if __name__ == "__main__":
    main()

"""UNIVERSE efficiency table: latency, peak inference memory and peak training memory per variant and mode.

    python benchmarks/universe_bench.py [--config tiny-balanced] [--steps 2] [--reps 5] [--threads 1]

Batch 1, random weights (perturbed so nothing is an identity), random conditioning, fp32 on CPU. Each row is
measured in a fresh subprocess so that its peak resident memory (``ru_maxrss``, minus the process's memory
before the first forward) is its own. Latency is the minimum over ``--reps`` after one warm-up. Rows:

* UNIVERSE (mdvm): trajectory-only with the context prefilled once, video-only, joint;
* w.o. mask (``full``): joint, where nothing can be cached (C sees V and A);
* w.o. video co-training (``lambda_vid = 0``): trajectory-only (trained without video tokens);
* Two-DiT: trajectory-only and joint (two backbones, one C prefill each).

The headline ratio is the paper's: the ``full``-mask joint rollout over UNIVERSE trajectory-only.
"""

import argparse
import json
import os
import resource
import subprocess
import sys
import time

ROWS = [("UNIVERSE", {}, "trajectory"), ("UNIVERSE", {}, "video"), ("UNIVERSE", {}, "joint"),
        ("w.o. mask", {"mask": "full"}, "joint"), ("w.o. video co-training", {"lambda_vid": 0.0}, "trajectory"),
        ("Two-DiT", {"variant": "two_dit"}, "trajectory"), ("Two-DiT", {"variant": "two_dit"}, "joint")]


def _rss_mb() -> float:
    with open("/proc/self/statm") as f:
        return int(f.read().split()[1]) * os.sysconf("SC_PAGE_SIZE") / 2**20


def measure(config: str, overrides: dict, mode: str, steps: int, reps: int) -> dict:
    import torch

    from vatools.plugins.universe import Universe, UniverseConfig
    from vatools.plugins.universe.model import Conditioning

    torch.manual_seed(0)
    cfg = UniverseConfig.preset(config, **overrides)
    model = Universe(cfg).eval()
    model.dit.perturb(0.02)
    h, w = cfg.latent_hw
    cond = Conditioning(["bench"], torch.randn(1, cfg.latent_channels, cfg.hist_latent_frames, h, w),
                        torch.tensor([[8.0, 0.0]]), ["go straight"], torch.zeros(1, cfg.traj_points, 3), 0.5)
    base = _rss_mb()
    model.sample(cond, mode, steps=steps)                     # warm-up
    best = float("inf")
    for _ in range(reps):
        t0 = time.perf_counter()
        model.sample(cond, mode, steps=steps)
        best = min(best, time.perf_counter() - t0)
    infer_peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024 - base
    return {"latency_ms": best * 1000, "infer_peak_mb": infer_peak}


def measure_training(config: str, overrides: dict) -> dict:
    import torch

    from vatools.plugins.universe import Universe, UniverseConfig
    from vatools.plugins.universe.model import Conditioning

    torch.manual_seed(0)
    cfg = UniverseConfig.preset(config, **overrides)
    model = Universe(cfg).train()
    h, w = cfg.latent_hw
    cond = Conditioning(["bench"], torch.randn(1, cfg.latent_channels, cfg.hist_latent_frames, h, w),
                        torch.tensor([[8.0, 0.0]]), ["go straight"], torch.zeros(1, cfg.traj_points, 3), 0.5)
    y0 = torch.randn(1, cfg.traj_points, 3)
    fut = torch.randn(1, cfg.latent_channels, cfg.fut_latent_frames, h, w) if cfg.lambda_vid > 0 else None
    base = _rss_mb()
    model.loss(cond, y0, torch.ones(1, cfg.traj_points, dtype=torch.bool), fut)["loss"].backward()
    return {"train_peak_mb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024 - base}


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--config", default="tiny-balanced")
    ap.add_argument("--steps", type=int, default=2)
    ap.add_argument("--reps", type=int, default=5)
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--_row", type=int, default=None, help=argparse.SUPPRESS)
    ap.add_argument("--_train", action="store_true", help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args._row is not None:
        import torch
        torch.set_num_threads(args.threads)
        _, overrides, mode = ROWS[args._row]
        out = measure_training(args.config, overrides) if args._train else \
            measure(args.config, overrides, mode, args.steps, args.reps)
        print(json.dumps(out))
        return
    results = []
    for i, (label, _, mode) in enumerate(ROWS):
        common = [sys.executable, __file__, "--config", args.config, "--steps", str(args.steps), "--reps",
                  str(args.reps), "--threads", str(args.threads), "--_row", str(i)]
        inf = json.loads(subprocess.run(common, capture_output=True, text=True, check=True).stdout.splitlines()[-1])
        tr = json.loads(subprocess.run(common + ["--_train"], capture_output=True, text=True,
                                       check=True).stdout.splitlines()[-1])
        results.append((label, mode, inf, tr))
    ref = results[0][2]["latency_ms"]
    print(f"UNIVERSE efficiency, preset {args.config}, batch 1, {args.steps} Euler steps, {args.threads} thread(s), "
          f"CPU fp32, min of {args.reps} reps")
    print("| variant | mode | latency (ms) | x UNIVERSE traj-only | peak inference mem (MB) | peak training mem (MB) |")
    print("|---|---|---|---|---|---|")
    for label, mode, inf, tr in results:
        print(f"| {label} | {mode} | {inf['latency_ms']:.1f} | {inf['latency_ms'] / ref:.2f} | "
              f"{inf['infer_peak_mb']:.0f} | {tr['train_peak_mb']:.0f} |")
    full = next(r for r in results if r[0] == "w.o. mask")[2]["latency_ms"]
    joint = results[2][2]["latency_ms"]
    print(f"trajectory-only speed-up over the full-mask joint rollout: {full / ref:.2f}x (paper: 4.3x); "
          f"over UNIVERSE's own joint mode: {joint / ref:.2f}x")


if __name__ == "__main__":
    main()

"""UNIVERSE efficiency table: latency, peak inference memory and peak training memory per variant and mode.

    python benchmarks/universe_bench.py [--config tiny-balanced] [--steps 2] [--reps 5] [--threads 1]
    python benchmarks/universe_bench.py --paper-style [--config wan22-5b --device cuda --dtype bf16]

Batch 1, random weights (perturbed so nothing is an identity), random conditioning, fp32 on CPU. Each row is
measured in a fresh subprocess so that its peak resident memory (``ru_maxrss``, minus the process's memory
before the first forward) is its own. Latency is the minimum over ``--reps`` after one warm-up. Rows:

* UNIVERSE (mdvm): trajectory-only with the context prefilled once, video-only, joint;
* w.o. mask (``full``): joint, where nothing can be cached (C sees V and A);
* w.o. video co-training (``lambda_vid = 0``): trajectory-only (trained without video tokens);
* Two-DiT: trajectory-only and joint (two backbones, one C prefill each).

The headline ratio is the paper's: the ``full``-mask joint rollout over UNIVERSE trajectory-only.

``--paper-style`` times what the UNIVERSE release times, the end-to-end call (3 steps by default, its
``num_inference_steps``): the history frames through the codec, the command through the text encoder, every
denoising step and, for the modes that make video, the decode; each stage is timed apart (synchronised on
GPU) beside the DiT-only latency of the table above. On CUDA the peak memory is ``max_memory_allocated``
from before the weights are created (weights included); on CPU the resident-set growth as above.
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


def _place(model, device: str, dtype: str):
    import torch

    model.to(device)
    model.dit.to({"fp32": torch.float32, "bf16": torch.bfloat16}[dtype])
    return model


def _sync(device: str) -> None:
    import torch

    if device.startswith("cuda"):
        torch.cuda.synchronize()


def measure_paper(config: str, overrides: dict, mode: str, steps: int, reps: int, device: str, dtype: str) -> dict:
    """End-to-end latency by stage, as the release times its pipeline call."""
    import numpy as np
    import torch

    from vatools.plugins.universe import Universe, UniverseConfig
    from vatools.schema import Sample

    cuda = device.startswith("cuda")
    if cuda:
        torch.cuda.reset_peak_memory_stats()
    base = _rss_mb()
    torch.manual_seed(0)
    cfg = UniverseConfig.preset(config, **overrides)
    model = _place(Universe(cfg).eval(), device, dtype)
    model.dit.perturb(0.02)
    H, W = cfg.image_hw
    rng = np.random.default_rng(0)
    sample = Sample(token="bench", dataset="bench", scene="bench", timestamp_us=0,
                    trajectory=np.zeros((cfg.traj_points, 3)), trajectory_valid=np.ones(cfg.traj_points, bool),
                    history_frames=tuple(rng.integers(0, 255, (H, W, 3), dtype=np.uint8)
                                         for _ in range(cfg.history_frames)),
                    ego_velocity=np.array([8.0, 0.0]), command="straight")

    def run():
        times = {}
        t = time.perf_counter()
        cond = model.condition([sample])                                   # codec encode of the history
        _sync(device)
        times["encode"] = time.perf_counter() - t
        t = time.perf_counter()
        model.text_encoder.encode(cond.texts)                              # (sample() encodes it again)
        _sync(device)
        times["text"] = time.perf_counter() - t
        t = time.perf_counter()
        ys = model.sample(cond, mode, steps=steps)
        _sync(device)
        times["denoise"] = time.perf_counter() - t
        t = time.perf_counter()
        if "V" in ys:
            model.frames(ys["V"], (W, H))
        _sync(device)
        times["decode"] = time.perf_counter() - t
        times["total"] = times["encode"] + times["denoise"] + times["decode"]   # text is inside denoise
        return times

    with torch.no_grad():
        run()                                                                 # warm-up
        best = None
        for _ in range(reps):
            r = run()
            best = r if best is None or r["total"] < best["total"] else best
    peak = (torch.cuda.max_memory_allocated() / 2**20 if cuda
            else resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024 - base)
    return {f"{k}_ms": v * 1000 for k, v in best.items()} | {"infer_peak_mb": peak}


def measure_training(config: str, overrides: dict, device: str = "cpu", dtype: str = "fp32") -> dict:
    """Peak memory of one training step (on CUDA from before the weights, which it includes)."""
    import torch

    from vatools.plugins.universe import Universe, UniverseConfig
    from vatools.plugins.universe.model import Conditioning

    cuda = device.startswith("cuda")
    if cuda:
        torch.cuda.reset_peak_memory_stats()
    torch.manual_seed(0)
    cfg = UniverseConfig.preset(config, **overrides)
    model = _place(Universe(cfg).train(), device, dtype)
    h, w = cfg.latent_hw
    cond = Conditioning(["bench"], torch.randn(1, cfg.latent_channels, cfg.hist_latent_frames, h, w, device=device),
                        torch.tensor([[8.0, 0.0]], device=device), ["go straight"],
                        torch.zeros(1, cfg.traj_points, 3, device=device), 0.5)
    y0 = torch.randn(1, cfg.traj_points, 3, device=device)
    fut = (torch.randn(1, cfg.latent_channels, cfg.fut_latent_frames, h, w, device=device) if cfg.lambda_vid > 0
           else None)
    base = _rss_mb()
    model.loss(cond, y0, torch.ones(1, cfg.traj_points, dtype=torch.bool, device=device), fut)["loss"].backward()
    if cuda:
        return {"train_peak_mb": torch.cuda.max_memory_allocated() / 2**20}
    return {"train_peak_mb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024 - base}


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--config", default="tiny-balanced")
    ap.add_argument("--steps", type=int, default=2)
    ap.add_argument("--reps", type=int, default=5)
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--paper-style", action="store_true",
                    help="the release's end-to-end timing (see the docstring)")
    ap.add_argument("--device", default="cpu", help="--paper-style: cpu or cuda")
    ap.add_argument("--dtype", default="fp32", choices=("fp32", "bf16"), help="--paper-style: the DiT's dtype")
    ap.add_argument("--_row", type=int, default=None, help=argparse.SUPPRESS)
    ap.add_argument("--_train", action="store_true", help=argparse.SUPPRESS)
    ap.add_argument("--_paper", action="store_true", help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args._row is not None:
        import torch
        torch.set_num_threads(args.threads)
        _, overrides, mode = ROWS[args._row]
        if args._paper:
            out = measure_paper(args.config, overrides, mode, args.steps, args.reps, args.device, args.dtype)
        elif args._train:
            out = measure_training(args.config, overrides, args.device, args.dtype)
        else:
            out = measure(args.config, overrides, mode, args.steps, args.reps)
        print(json.dumps(out))
        return
    if args.paper_style:
        paper_style(args)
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


def _row_json(command: list) -> dict:
    return json.loads(subprocess.run(command, capture_output=True, text=True, check=True).stdout.splitlines()[-1])


def paper_style(args) -> None:
    """The end-to-end table beside the DiT-only one (both ratios: full-mask joint over trajectory-only)."""
    steps = args.steps if args.steps != 2 else 3            # the release's 3 steps unless asked otherwise
    rows = []
    for i, (label, _, mode) in enumerate(ROWS):
        base = [sys.executable, __file__, "--config", args.config, "--steps", str(steps), "--reps", str(args.reps),
                "--threads", str(args.threads), "--device", args.device, "--dtype", args.dtype, "--_row", str(i)]
        rows.append((label, mode, *(_row_json(base + extra) for extra in (["--_paper"], [], ["--_train"]))))
    print(f"UNIVERSE end to end (paper style), preset {args.config}, batch 1, {steps} denoising steps, "
          f"{args.device} {args.dtype}, {args.threads} thread(s), min of {args.reps} reps")
    print("| variant | mode | codec encode (ms) | denoise incl. text (ms) | decode (ms) | end to end (ms) | "
          "x traj-only | DiT only (ms) | peak inference mem (MB) | peak training mem (MB) |")
    print("|---|---|---|---|---|---|---|---|---|---|")
    ref = rows[0][2]["total_ms"]
    for label, mode, e2e, dit, tr in rows:
        print(f"| {label} | {mode} | {e2e['encode_ms']:.1f} | {e2e['denoise_ms']:.1f} | {e2e['decode_ms']:.1f} | "
              f"{e2e['total_ms']:.1f} | {e2e['total_ms'] / ref:.2f} | {dit['latency_ms']:.1f} | "
              f"{e2e['infer_peak_mb']:.0f} | {tr['train_peak_mb']:.0f} |")
    full = next(r for r in rows if r[0] == "w.o. mask")
    print(f"full-mask joint over trajectory-only: end to end {full[2]['total_ms'] / ref:.2f}x, DiT only "
          f"{full[3]['latency_ms'] / rows[0][3]['latency_ms']:.2f}x (paper: 4.3x)")


if __name__ == "__main__":
    main()

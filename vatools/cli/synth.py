"""``vatools synth``: render the synthetic benchmark into a folder dataset."""

from __future__ import annotations

import time


def add_parser(sub) -> None:
    """Register the subcommand on ``sub`` (the subparsers of :func:`vatools.cli.build_parser`)."""
    p = sub.add_parser("synth", help="render the synthetic benchmark into a folder dataset")
    p.add_argument("--scenes", type=int, default=64, help="number of scenes (default 64)")
    p.add_argument("--seed", type=int, default=0, help="world seed (default 0)")
    p.add_argument("--out", required=True, help="the dataset folder to write")
    p.add_argument("--fps", type=int, default=2, choices=(2, 10), help="frame rate (2: benchmark, 10: video rate)")
    p.add_argument("--format", default="jpg", choices=("jpg", "png"), help="frame image format")
    p.add_argument("--width", type=int, default=448, help="image width in pixels")
    p.add_argument("--height", type=int, default=256, help="image height in pixels")
    p.add_argument("--video", action="store_true", help="also write an MP4 clip per scene")
    p.add_argument("--workers", type=int, default=None, help="worker processes (default: all cores)")
    p.add_argument("--overwrite", action="store_true", help="replace an existing dataset in --out")
    p.set_defaults(func=run)


def run(args) -> int:
    """Run the subcommand with the parsed ``args``; returns the exit code."""
    from vatools.loaders.folder import FolderLoader
    from vatools.synthetic.benchmark import write_benchmark

    started = time.perf_counter()
    out = write_benchmark(args.out, scenes=args.scenes, seed=args.seed, fps=args.fps, image_format=args.format,
                          width=args.width, height=args.height, video=args.video,
                          workers=args.workers if args.workers else None, overwrite=args.overwrite)
    n = len(FolderLoader(out))
    print(f"wrote {n} samples of {args.scenes} scenes to {out} ({time.perf_counter() - started:.1f} s)")
    return 0

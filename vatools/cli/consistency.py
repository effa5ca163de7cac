"""``vatools consistency``: the video-action consistency table (GT reference and a model)."""

from __future__ import annotations

import sys
from pathlib import Path

from ._common import add_dataset_args, dataset_options, dataset_split


def add_parser(sub) -> None:
    """Register the subcommand on ``sub`` (the subparsers of :func:`vatools.cli.build_parser`)."""
    from vatools.dpvo_bridge.backends import BACKENDS

    p = sub.add_parser("consistency", help="video-action consistency table (GT reference and a model)")
    add_dataset_args(p)
    p.add_argument("--trajectories", default=None, help="predictions file of the model (trajectories, videos)")
    p.add_argument("--pred-video", default=None, help="folder of per-token model videos (<token>.mp4 or <token>/)")
    p.add_argument("--video-root", default=None, help="a folder the predictions file's video paths may point into")
    p.add_argument("--gt-video", default=None, help="folder of per-token GT videos (default: the dataset's frames)")
    p.add_argument("--backend", default="opencv", choices=tuple(BACKENDS), help="visual odometry backend")
    p.add_argument("--vo-dir", default=None, help="files backend: folder of <token>.txt TUM trajectories")
    p.add_argument("--limit", type=int, default=None, help="evaluate an evenly spaced subset of this many clips")
    p.add_argument("--label", default="model", help="the model row's label")
    p.add_argument("--out", default=None, help="folder to write consistency.md into")
    p.set_defaults(func=run)


def run(args) -> int:
    """Run the subcommand with the parsed ``args``; returns the exit code."""
    from vatools.dpvo_bridge.consistency import consistency_table
    from vatools.families.consistency import consistency_table_rows
    from vatools.io import read_predictions
    from vatools.runner import resolve_dataset

    loader = resolve_dataset(args.dataset, split=dataset_split(args), root=args.root, **dataset_options(args))
    roots = [r for r in (args.pred_video, args.video_root) if r]
    preds = read_predictions(args.trajectories, video_roots=roots) if args.trajectories else None
    rows, skipped = consistency_table_rows(
        loader, model_predictions=preds, model_label=args.label, gt_video_dir=args.gt_video,
        pred_video_dir=args.pred_video, backend=args.backend,
        backend_options={"directory": args.vo_dir} if args.backend == "files" else None, max_samples=args.limit)
    for label, why in skipped.items():
        print(f"vatools consistency: {label} row skipped: {why}", file=sys.stderr)
    table = consistency_table(rows)
    print(table)
    if args.out:
        from vatools.atomic import atomic_write

        atomic_write(Path(args.out) / "consistency.md", table + "\n")
    return 0

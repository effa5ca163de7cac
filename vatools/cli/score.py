"""``vatools score``: score a predictions file (Parquet or JSON-lines) against a dataset."""

from __future__ import annotations

from pathlib import Path

from vatools.errors import ConfigError

from ._common import add_dataset_args, add_scoring_args, print_summary, scoring_kwargs


def add_parser(sub) -> None:
    """Register the subcommand on ``sub`` (the subparsers of :func:`vatools.cli.build_parser`)."""
    p = sub.add_parser("score", help="score a predictions file (Parquet or JSON-lines)")
    p.add_argument("predictions", help="the predictions file (see `vatools validate`)")
    p.add_argument("--allow-missing", action="store_true", help="score the predicted tokens, report the others")
    p.add_argument("--label", default=None, help="the run's row label in tables (default: the file name)")
    p.add_argument("--format", default="vatools", choices=("vatools", "vad"),
                   help="the predictions file's format: vatools' interchange (default), or VAD's test results.pkl "
                        "(with --dataset nuscenes_infos --root THE_INFO_FILE it was computed on)")
    add_scoring_args(p)
    add_dataset_args(p)
    p.set_defaults(func=run)


def run(args) -> int:
    """Run the subcommand with the parsed ``args``; returns the exit code."""
    from vatools.runner import score

    predictions = args.predictions
    if args.format != "vatools":
        predictions = _imported(args)
    result = score(predictions, args.dataset, allow_missing=args.allow_missing,
                   label=args.label or Path(args.predictions).stem, video_root=args.video_root,
                   **scoring_kwargs(args))
    print_summary(result)
    return 0


def _imported(args) -> dict:
    """``{token: Prediction}`` of another repository's result file, read once (``--format``)."""
    from vatools.loaders.mmdet3d_info import PlanningInfoLoader
    from vatools.loaders.planning_results import read_results
    from vatools.schema import Prediction

    if args.dataset != "nuscenes_infos" or args.root is None:
        raise ConfigError(f"--format {args.format} reads results against their info file: pass --dataset "
                          "nuscenes_infos --root INFO_FILE")
    infos = PlanningInfoLoader(args.root, split=args.split).path
    return {t: Prediction(t, poses, dt_s=0.5) for t, poses in read_results(args.predictions, args.format,
                                                                             infos_path=infos).items()}

"""``vatools score``: score a predictions file (Parquet or JSON-lines) against a dataset."""

from __future__ import annotations

from ._common import add_dataset_args, add_scoring_args, print_summary, scoring_kwargs


def add_parser(sub) -> None:
    """Register the subcommand on ``sub`` (the subparsers of :func:`vatools.cli.build_parser`)."""
    p = sub.add_parser("score", help="score a predictions file (Parquet or JSON-lines)")
    p.add_argument("predictions", help="the predictions file (see `vatools validate`)")
    p.add_argument("--allow-missing", action="store_true", help="score the predicted tokens, report the others")
    p.add_argument("--label", default=None, help="the run's row label in tables (default: the file name)")
    add_scoring_args(p)
    add_dataset_args(p)
    p.set_defaults(func=run)


def run(args) -> int:
    """Run the subcommand with the parsed ``args``; returns the exit code."""
    from vatools.runner import score

    result = score(args.predictions, args.dataset, allow_missing=args.allow_missing, label=args.label,
                   video_root=args.video_root, **scoring_kwargs(args))
    print_summary(result)
    return 0

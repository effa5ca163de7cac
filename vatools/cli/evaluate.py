"""``vatools evaluate``: run a model plugin on a dataset and score it."""

from __future__ import annotations

from ._common import add_dataset_args, add_scoring_args, print_summary, scoring_kwargs


def add_parser(sub) -> None:
    """Register the subcommand on ``sub`` (the subparsers of :func:`vatools.cli.build_parser`)."""
    p = sub.add_parser("evaluate", help="run a model plugin on a dataset and score it")
    p.add_argument("--model", required=True, help="registered model name (`vatools ls models`)")
    p.add_argument("--checkpoint", default=None, help="model weights (default: the model's own default)")
    p.add_argument("--mode", default="trajectory", choices=("trajectory", "video", "joint"),
                   help="what the model predicts (default trajectory)")
    p.add_argument("--batch-size", type=int, default=64, help="samples per predict() call (default 64)")
    add_scoring_args(p)
    add_dataset_args(p)
    p.set_defaults(func=run)


def run(args) -> int:
    """Run the subcommand with the parsed ``args``; returns the exit code."""
    from vatools.runner import evaluate

    result = evaluate(args.model, args.dataset, mode=args.mode, batch_size=args.batch_size,
                      checkpoint=args.checkpoint, **scoring_kwargs(args))
    print_summary(result)
    return 0

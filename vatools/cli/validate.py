"""``vatools validate``: check a predictions file, one line per problem."""

from __future__ import annotations

from ._common import dataset_options


def add_parser(sub) -> None:
    """Register the subcommand on ``sub`` (the subparsers of :func:`vatools.cli.build_parser`)."""
    p = sub.add_parser("validate", help="check a predictions file; one line per problem")
    p.add_argument("file", help="the predictions file")
    p.add_argument("--tokens", default=None, help="text file with the expected tokens, one per line")
    p.add_argument("--dataset", default=None, help="take the expected tokens from this dataset")
    p.add_argument("--root", default=None, help="dataset root directory")
    p.add_argument("--split", default=None, help="dataset split")
    p.add_argument("--scenes", type=int, default=None, help="synthetic benchmark: number of scenes")
    p.add_argument("--seed", type=int, default=0, help="synthetic world seed")
    p.add_argument("--dataset-option", action="append", default=[], metavar="KEY=VALUE", help="a loader option")
    p.set_defaults(func=run)


def run(args) -> int:
    """Run the subcommand with the parsed ``args``; returns the exit code."""
    from vatools.io import read_token_list, validate_predictions

    expected = None
    if args.tokens:
        expected = read_token_list(args.tokens)
    elif args.dataset:
        from vatools.runner import resolve_dataset

        expected = resolve_dataset(args.dataset, split=args.split, root=args.root, **dataset_options(args)).tokens()
    report = validate_predictions(args.file, expected)
    for line in report.lines():
        print(line)
    if report.ok:
        extra = f" for {len(expected)} expected tokens" if expected is not None else ""
        print(f"{args.file}: OK, {report.num_rows} predictions{extra}")
        return 0
    print(f"{args.file}: {len(report.problems)} problem(s)"
          + (f", {len(report.missing_tokens)} missing token(s)" if report.missing_tokens else ""))
    return 1

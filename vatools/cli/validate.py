"""``vatools validate``: check a predictions file as ``vatools score`` will, one line per problem."""

from __future__ import annotations

from ._common import add_dataset_args, add_family_args, dataset_options, dataset_split, family_options


def add_parser(sub) -> None:
    """Register the subcommand on ``sub`` (the subparsers of :func:`vatools.cli.build_parser`)."""
    p = sub.add_parser("validate", help="check a predictions file as score will; one line per problem",
                       epilog="example: vatools validate preds.jsonl --dataset synthetic --split test")
    p.add_argument("file", help="the predictions file (Parquet or JSON-lines)")
    p.add_argument("--tokens", default=None, help="text file with the expected tokens, one per line (file checks "
                                                  "only; --dataset also checks what each metric needs)")
    add_dataset_args(p, default=None)
    add_family_args(p)
    p.set_defaults(func=run)


def run(args) -> int:
    """Run the subcommand with the parsed ``args``; returns the exit code (1 when there are problems)."""
    from vatools.io import read_token_list
    from vatools.runner import choose_families, resolve_dataset
    from vatools.validation import validate

    loader, families, expected = None, (), None
    if args.tokens:
        expected = read_token_list(args.tokens)
    if args.dataset:
        loader = resolve_dataset(args.dataset, split=dataset_split(args), root=args.root, **dataset_options(args))
        families, _ = choose_families(args.metrics, family_options(args), planning=args.planning, pdms=args.pdms)
    report = validate(args.file, loader=loader, families=families, expected_tokens=expected,
                      video_roots=[args.video_root] if args.video_root else [])
    for line in report.lines():
        print(line)
    if report.ok:
        extra = f" for {len(report.predictions)} expected tokens" if loader is not None or expected else ""
        print(f"{args.file}: OK, {report.num_rows} predictions{extra}")
        return 0
    print(f"{args.file}: {len(report.problems)} problem(s)"
          + (f", {len(report.missing_tokens)} missing token(s)" if report.missing_tokens else ""))
    return 1

"""``vatools table``: paper-layout tables of run directories."""

from __future__ import annotations

from ._common import read_runs


def add_parser(sub) -> None:
    """Register the subcommand on ``sub`` (the subparsers of :func:`vatools.cli.build_parser`)."""
    from vatools.tables import FORMATS, layouts

    p = sub.add_parser("table", help="paper-layout tables of run directories (RUN_DIR or RUN_DIR=label)")
    p.add_argument("runs", nargs="+", help="run directories, each optionally =label")
    p.add_argument("--layout", default="planning", choices=tuple(layouts()), help="the table layout")
    p.add_argument("--format", default="md", choices=FORMATS, help="Markdown, LaTeX (booktabs), CSV or an HTML table")
    p.add_argument("--protocol", default=None, help="a secondary planning preset of the runs to show (e.g. "
                                                    "uniad_legacy of a --planning all run)")
    p.add_argument("--allow-different-tokens", action="store_true",
                   help="tabulate runs scored on different samples (a column 'n' then shows each run's count)")
    p.add_argument("--out", default=None, help="also write the table to this file")
    p.set_defaults(func=run)


def run(args) -> int:
    """Run the subcommand with the parsed ``args``; returns the exit code."""
    from vatools.tables import build_table, render_table

    table = build_table(read_runs(args.runs), args.layout, allow_different_tokens=args.allow_different_tokens,
                        protocol=args.protocol)
    text = render_table(table, args.format)
    if args.out:
        from vatools.atomic import atomic_write
        atomic_write(args.out, text)
    print(text, end="")
    return 0

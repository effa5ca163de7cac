"""``vatools ls``: registered models, loaders, feature extractors and metric families."""

from __future__ import annotations


def add_parser(sub) -> None:
    """Register the subcommand on ``sub`` (the subparsers of :func:`vatools.cli.build_parser`)."""
    from vatools.registry import REGISTRIES

    p = sub.add_parser("ls", help="list registered models, loaders, feature extractors and metric families")
    p.add_argument("kind", nargs="?", choices=tuple(REGISTRIES), help="only this kind")
    p.set_defaults(func=run)


def run(args) -> int:
    """Run the subcommand with the parsed ``args``; returns the exit code."""
    from vatools.registry import REGISTRIES
    from vatools.tables import markdown_table

    rows = [[kind, info.name, info.distribution, info.version, info.target]
            for kind, reg in REGISTRIES.items() if not args.kind or args.kind == kind for info in reg.info()]
    print(markdown_table(["kind", "name", "distribution", "version", "target"], rows))
    return 0

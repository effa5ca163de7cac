"""The ``vatools`` command line: one module per command, each a thin layer over a library function.

Every command module has ``add_parser(subparsers)`` and ``run(args) -> exit code``. Errors that vatools
raises for bad input (:class:`vatools.errors.VatoolsError`, the metric leaves'
:class:`vatools.metrics.errors.MetricError`, unknown plugins, missing extras) are printed as one line and
exit with 2, and so are the file system's refusals (a missing file, no permission, no space: the file is
named); anything else is a bug and keeps its traceback. ``-v`` prints the traceback of a reported error too.
"""

from __future__ import annotations

import argparse
import importlib
import logging
import sys
import traceback

#: command modules, in ``--help`` order
COMMANDS = ("demo", "synth", "evaluate", "inputs", "score", "validate", "table", "plot", "consistency", "train",
            "pdms_aggregate", "navsim", "inspect_scene", "weights", "frechet", "stats", "ls")


def build_parser() -> argparse.ArgumentParser:
    """The ``vatools`` argument parser with every command module's subcommand."""
    from vatools import __version__

    parser = argparse.ArgumentParser(prog="vatools", description="Score world-action models for autonomous driving.")
    parser.add_argument("--version", action="version", version=f"vatools {__version__}")
    parser.add_argument("-v", "--verbose", action="count", default=0,
                        help="more log output (-vv for debug) and tracebacks of reported errors")
    parser.add_argument("-q", "--quiet", action="store_true", help="only warnings and errors")
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    for name in COMMANDS:
        importlib.import_module(f"{__name__}.{name}").add_parser(sub)
    return parser


def reported_errors() -> tuple[type, ...]:
    """The exception classes the CLI reports as one line (everything else is a bug)."""
    from vatools.errors import MissingExtraError, RegistryError, VatoolsError
    from vatools.metrics.errors import MetricError

    return (VatoolsError, MetricError, RegistryError, MissingExtraError)


def main(argv=None) -> int:
    """Run the command line ``argv`` (default ``sys.argv[1:]``); returns the exit code."""
    parser = build_parser()
    args = parser.parse_args(argv)
    level = logging.WARNING if args.quiet else (logging.DEBUG if args.verbose > 1 else logging.INFO)
    logging.basicConfig(level=level, format="%(levelname)s %(name)s: %(message)s", stream=sys.stderr)
    try:
        return args.func(args)
    except reported_errors() as exc:
        if args.verbose:
            traceback.print_exc()
        print(f"vatools {args.command}: error: {exc}", file=sys.stderr)
        return 2
    except OSError as exc:   # the file system said no (missing file, permission, no space): name the file
        if args.verbose:
            traceback.print_exc()
        where = exc.filename or "a file"
        print(f"vatools {args.command}: error: {where}: {exc.strerror or exc}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    raise SystemExit(main())

"""``vatools inspect``: export the 3-D scene (.glb) of a scored sample."""

from __future__ import annotations

import sys


def add_parser(sub) -> None:
    """Register the subcommand on ``sub`` (the subparsers of :func:`vatools.cli.build_parser`)."""
    p = sub.add_parser("inspect", help="export the 3-D scene (.glb) of a scored sample")
    p.add_argument("run_dir", help="a run directory")
    p.add_argument("--token", default=None, help="the sample to export")
    p.add_argument("--out", default=None, help="the .glb file (or a folder with --all-collisions)")
    p.add_argument("--all-collisions", action="store_true", help="every sample whose box collision fired")
    p.add_argument("--view", action="store_true", help="open the scene in an open3d window")
    p.set_defaults(func=run)


def run(args) -> int:
    """Run the subcommand with the parsed ``args``; returns the exit code."""
    from vatools.viz3d.inspect import inspect_run, view

    written = inspect_run(args.run_dir, token=args.token, out=args.out, all_collisions=args.all_collisions)
    for path in written:
        print(path)
    if not written:
        print(f"{args.run_dir}: no sample to export (no box collision fired)")
    if args.view and written:
        try:
            view(written[0])
        except RuntimeError as exc:
            print(f"vatools inspect: error: {exc}", file=sys.stderr)
            return 2   # a missing viewer dependency: a usage error, like every missing extra
    return 0

"""``vatools demo``: the embedded synthetic benchmark end to end (:func:`vatools.demo.run_demo`)."""

from __future__ import annotations


def add_parser(sub) -> None:
    """Register the subcommand on ``sub`` (the subparsers of :func:`vatools.cli.build_parser`)."""
    from vatools.metrics import protocols

    p = sub.add_parser("demo", help="run the baselines on the embedded synthetic benchmark and print the tables")
    p.add_argument("--out", default="vatools-demo", help="output directory (default ./vatools-demo)")
    p.add_argument("--scenes", type=int, default=64, help="number of synthetic scenes (default 64)")
    p.add_argument("--seed", type=int, default=0, help="world seed (default 0)")
    p.add_argument("--consistency-samples", type=int, default=32,
                   help="test clips for the consistency GT-reference row (default 32)")
    p.add_argument("--video-clips", type=int, default=8, help="clips per set for the FID/FVD check (default 8)")
    p.add_argument("--planning", default="vatools", type=lambda v: v.split(",") if "," in v else v,
                   help=f"planning preset(s): {', '.join(protocols.names('planning'))}, or 'all'")
    p.set_defaults(func=run)


def run(args) -> int:
    """Run the subcommand with the parsed ``args``; returns the exit code."""
    from vatools.demo import run_demo

    run_demo(args.out, scenes=args.scenes, seed=args.seed, planning=args.planning,
             consistency_samples=args.consistency_samples, video_clips=args.video_clips, emit=print)
    return 0

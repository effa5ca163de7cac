"""``vatools navsim cache``: precompute the PDMS scenes of a NAVSIM split (PDM-Closed references included)."""

from __future__ import annotations


def add_parser(sub) -> None:
    """Register the subcommand on ``sub`` (the subparsers of :func:`vatools.cli.build_parser`)."""
    from vatools.metrics import protocols

    p = sub.add_parser("navsim", help="NAVSIM tools (`vatools navsim cache`)")
    actions = p.add_subparsers(dest="navsim_command", required=True, metavar="ACTION",
                               help="cache: build the PDMS scene cache of a split")
    c = actions.add_parser("cache", help="precompute per-token PDMS scene files so that PDMS is rescored in seconds")
    c.add_argument("--root", required=True, help="the OpenScene data root (navsim_logs/, sensor_blobs/)")
    c.add_argument("--split", default="test", help="the data split folder (default test, navtest's)")
    c.add_argument("--tokens", default=None, help="a token file or NAVSIM scene-filter YAML (e.g. navtest.yaml)")
    c.add_argument("--maps-root", default=None, help="the nuPlan maps folder: scenes are built from the logs + maps "
                                                     "as NAVSIM's metric caching does (else from ROOT/pdms_maps)")
    c.add_argument("--out", default=None, help="output folder (default ROOT/pdms_scenes/SPLIT, where the loader "
                                               "finds it)")
    c.add_argument("--pdms", default=protocols.default("pdms"), choices=protocols.names("pdms"),
                   help="the PDMS protocol of the PDM-Closed references")
    c.add_argument("--executor", default="local", choices=("serial", "local", "ray"))
    c.add_argument("--workers", type=int, default=None, help="processes (default: every core)")
    c.set_defaults(func=run)


def run(args) -> int:
    """Run the subcommand with the parsed ``args``; returns the exit code."""
    from vatools.loaders.navsim import NavsimLoader
    from vatools.navsim_cache import build_scene_cache

    loader = NavsimLoader(args.root, args.split, tokens=args.tokens, verify="none", maps_root=args.maps_root)
    report = build_scene_cache(loader, args.out, protocol=args.pdms, executor=args.executor, workers=args.workers)
    print(f"{report.out}: {report.written} scene files written, {report.reused} kept from before, "
          f"{len(report.not_eligible)} tokens without a PDMS scene (no map record or under 5 s of future)")
    return 0

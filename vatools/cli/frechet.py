"""``vatools fid`` / ``vatools fvd``: Fréchet distances between two folders or ``.npz`` statistics files."""

from __future__ import annotations

import sys


def add_parser(sub) -> None:
    """Register the subcommand on ``sub`` (the subparsers of :func:`vatools.cli.build_parser`)."""
    from vatools.metrics import protocols

    for name, kind in (("fid", "images"), ("fvd", "clips (MP4 files or frame folders)")):
        p = sub.add_parser(name, help=f"{name.upper()} between two folders of {kind} (or .npz statistics files)")
        p.add_argument("real", help=f"folder of {kind}, or a .npz statistics file")
        p.add_argument("fake", help=f"folder of {kind}, or a .npz statistics file")
        p.add_argument("--protocol", default=protocols.default(name), choices=protocols.names(name),
                       help=f"{name.upper()} protocol (default {protocols.default(name)})")
        p.add_argument("--device", default="auto", help="feature extraction device (auto: cuda if available)")
        p.set_defaults(func=run)


def run(args) -> int:
    """Run the subcommand with the parsed ``args``; returns the exit code."""
    import warnings

    from vatools.distributed import folder_stats, init_from_env
    from vatools.features import fid_inception, i3d_tfhub
    from vatools.metrics.frechet import frechet_distance

    rank, world = init_from_env()   # under torchrun: each rank extracts a shard
    clips = args.command == "fvd"
    extractor = (i3d_tfhub if clips else fid_inception)(protocol=args.protocol, device=args.device)
    real = folder_stats(args.real, extractor, clips=clips, rank=rank, world=world)
    fake = folder_stats(args.fake, extractor, clips=clips, rank=rank, world=world)
    if rank != 0:
        return 0
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        value = frechet_distance(real, fake)
    for w in caught:
        print(f"warning: {w.message}", file=sys.stderr)
    print(f"{args.command.upper()} {value:.4f} (protocol {args.protocol}, weights sha256 "
          f"{extractor.weights_sha256[:12]}…, n = {real.n} / {fake.n}"
          + (f", {world} ranks" if world > 1 else "") + ")")
    return 0

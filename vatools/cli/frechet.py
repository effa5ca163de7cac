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
        p.add_argument("--rtol", type=float, default=None,
                       help="error bound of the trace term relative to itself (default 1e-9; a larger one "
                            "takes the fast eigenvalue path for ill-conditioned covariances more often)")
        p.add_argument("--kid", action="store_true",
                       help="also the kernel inception distance (mean and std over subsets; folders only)")
        p.add_argument("--kid-subsets", type=int, default=100, help="KID subsets (default 100)")
        p.add_argument("--kid-subset-size", type=int, default=1000,
                       help="samples per KID subset (default 1000, capped at the smaller set)")
        p.set_defaults(func=run)


def run(args) -> int:
    """Run the subcommand with the parsed ``args``; returns the exit code."""
    import warnings

    from vatools.distributed import folder_stats, init_from_env
    from vatools.errors import VatoolsError
    from vatools.features import fid_inception, i3d_tfhub
    from vatools.metrics.frechet import TRACE_RTOL, frechet_distance, kid

    if args.kid and any(str(p).endswith(".npz") for p in (args.real, args.fake)):
        raise VatoolsError("--kid needs the feature rows: pass folders, not .npz statistics")
    rtol = TRACE_RTOL if args.rtol is None else args.rtol
    if not rtol >= 0.0:      # refused before any feature is extracted
        raise VatoolsError(f"--rtol: rtol must be a non-negative number, got {args.rtol}")
    rank, world = init_from_env()   # under torchrun: each rank extracts a shard
    clips = args.command == "fvd"
    extractor = (i3d_tfhub if clips else fid_inception)(protocol=args.protocol, device=args.device)
    real = folder_stats(args.real, extractor, clips=clips, rank=rank, world=world, keep_features=args.kid)
    fake = folder_stats(args.fake, extractor, clips=clips, rank=rank, world=world, keep_features=args.kid)
    if rank != 0:
        return 0
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        value = frechet_distance(real, fake, rtol=rtol)
    for w in caught:
        print(f"warning: {w.message}", file=sys.stderr)
    print(f"{args.command.upper()} {value:.4f} (protocol {args.protocol}, weights sha256 "
          f"{extractor.weights_sha256[:12]}…, n = {real.n} / {fake.n}"
          + (f", {world} ranks" if world > 1 else "") + ")")
    if args.kid:
        size = min(args.kid_subset_size, real.n, fake.n)
        mean, std = kid(real, fake, subsets=args.kid_subsets, subset_size=size)
        print(f"KID {mean:.6f} ± {std:.6f} ({args.kid_subsets} subsets of {size})")
    return 0

"""``vatools stats``: reference statistics of a dataset's GT future frames (FID) or clips (FVD)."""

from __future__ import annotations

import sys

from ._common import add_dataset_args, dataset_options, dataset_split


def add_parser(sub) -> None:
    """Register the subcommand on ``sub`` (the subparsers of :func:`vatools.cli.build_parser`)."""
    from vatools.metrics import protocols

    p = sub.add_parser("stats", help="reference statistics of a folder of images or clips, or of a dataset's "
                                     "future frames or clips")
    p.add_argument("folder", nargs="?", default=None,
                   help="a folder of images (FID protocols) or clips (FVD protocols) instead of --dataset")
    add_dataset_args(p)
    p.add_argument("--protocol", default=protocols.default("fid"),
                   choices=(*protocols.names("fid"), *protocols.names("fvd")), help="FID or FVD protocol")
    p.add_argument("--frames", type=int, default=8, help="future frames per sample (default 8)")
    p.add_argument("--device", default="auto", help="feature extraction device (auto: cuda if available)")
    p.add_argument("--out", required=True, help="the .npz file to write")
    p.add_argument("--format", choices=("vatools", "pytorch-fid"), default="vatools",
                   help="vatools: mergeable, protocol-checked statistics (default); pytorch-fid: mu and sigma only, "
                        "what pytorch-fid and clean-fid read")
    p.set_defaults(func=run)


def run(args) -> int:
    """Run the subcommand with the parsed ``args``; returns the exit code."""
    from vatools.distributed import init_from_env
    from vatools.features import fid_inception, i3d_tfhub
    from vatools.runner import resolve_dataset
    from vatools.video_stats import dataset_statistics

    rank, world = init_from_env()
    fvd = args.protocol.startswith("fvd")
    extractor = (i3d_tfhub if fvd else fid_inception)(protocol=args.protocol, device=args.device)
    if args.folder is not None:
        from vatools.distributed import folder_stats

        stats = folder_stats(args.folder, extractor, clips=fvd, rank=rank, world=world)
        if rank == 0:
            stats.save(args.out, format=args.format)
            print(f"{args.out}: {stats.n} feature vectors of dimension {stats.dim} ({args.protocol})")
        return 0
    loader = resolve_dataset(args.dataset, split=dataset_split(args), root=args.root, **dataset_options(args))
    frames = extractor.frames if fvd else args.frames
    result = dataset_statistics(loader, extractor, kind="clips" if fvd else "frames", frames=frames,
                                metadata={"dataset": loader.name, "split": dataset_split(args)}, rank=rank, world=world)
    if rank != 0:
        return 0
    result.stats.save(args.out, format=args.format)
    print(f"{args.out}: {result.stats.n} feature vectors of dimension {result.stats.dim} ({args.protocol})")
    if result.skipped:
        print(f"{len(result.skipped)} samples left out (fewer than {frames} future frames), e.g. "
              + "; ".join(f"{t}: {why}" for t, why in result.skipped[:3]), file=sys.stderr)
    return 0

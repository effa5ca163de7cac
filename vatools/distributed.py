"""torch.distributed for feature statistics: every rank extracts a shard, rank 0 reports.

Launched with ``torchrun --nproc-per-node N -m vatools fid REAL FAKE`` (or any launcher that sets ``RANK``,
``WORLD_SIZE``, ``MASTER_ADDR`` and ``MASTER_PORT``), :func:`init_from_env` joins the process group (gloo on
CPU, NCCL when CUDA is there). :func:`folder_stats` gives rank r the items ``r, r + N, r + 2N, ...``; the
per-rank float64 moments are gathered and merged in rank order, so every rank ends with the same statistics.
They equal one process's to float64 rounding (the summation order differs); rank 0 prints and writes.
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np


def init_from_env(backend: str | None = None) -> tuple[int, int]:
    """``(rank, world_size)``, joining the process group when the launcher asked for more than one process."""
    world = int(os.environ.get("WORLD_SIZE", "1"))
    if world <= 1:
        return 0, 1
    import torch
    import torch.distributed as dist

    if not dist.is_initialized():
        dist.init_process_group(backend or ("nccl" if torch.cuda.is_available() else "gloo"))
    return dist.get_rank(), dist.get_world_size()


def reduce_stats(stats):
    """Merge every rank's :class:`~vatools.metrics.frechet.GaussianStats` (in rank order) on every rank."""
    import torch.distributed as dist

    from vatools.metrics.frechet import GaussianStats

    if not (dist.is_available() and dist.is_initialized()) or dist.get_world_size() == 1:
        return stats
    parts = [None] * dist.get_world_size()
    payload = (stats.n, stats.dim, np.asarray(stats.mean, np.float64), np.asarray(stats.m2, np.float64))
    dist.all_gather_object(parts, payload)
    total = GaussianStats(protocol=stats.protocol)
    for n, dim, mean, m2 in parts:
        if n:
            part = GaussianStats(dim, protocol=stats.protocol)
            part.n, part.mean, part.m2 = n, mean, m2
            total.merge(part)
    return total


def folder_stats(path, extractor, *, clips: bool, rank: int = 0, world: int = 1, batch_size: int = 32,
                 keep_features: bool = False):
    """GaussianStats of a folder of images (or of clips: videos / frame folders) or of a saved ``.npz``.

    ``keep_features`` keeps the feature rows of a folder (what KID needs; a ``.npz`` has none).

    Clips shorter than the extractor's frame count are left out; their names are logged as a warning.
    """
    import logging

    from .errors import MediaError, MissingFileError
    from .metrics.frechet import GaussianStats
    from .schema import load_frame
    from .video import IMAGE_SUFFIXES, load_clip
    from .video_stats import extractor_identity, feature_statistics

    path = Path(path)
    if path.suffix == ".npz":
        stats = GaussianStats.load(path)
        if stats.foreign:   # a pytorch-fid / clean-fid file says nothing of its features: the user vouches
            identity = extractor_identity(extractor)
            stats.protocol = {**identity, "assumed": True}
            logging.getLogger("vatools.stats").warning(
                "%s: pytorch-fid/clean-fid statistics (mu, sigma) carry no protocol and no count; assuming they "
                "were computed under %s with these weights", path, identity.get("name"))
        return stats
    if not path.is_dir():
        raise MissingFileError("expected a folder or a .npz statistics file", path=str(path))
    if clips:
        items = sorted(p for p in path.iterdir() if p.is_dir() or p.suffix.lower() in (".mp4", ".avi", ".mov"))
    else:
        items = sorted(p for p in path.iterdir() if p.suffix.lower() in IMAGE_SUFFIXES)
    if not items:
        raise MediaError(f"no {'clips' if clips else 'images'} found", path=str(path))
    frames = getattr(extractor, "frames", None)
    loaded = [(p.name, (lambda p=p: load_clip(p, frames)) if clips else (lambda p=p: load_frame(p))) for p in items]
    result = feature_statistics(loaded, extractor, kind="clips" if clips else "images",
                                frames=getattr(extractor, "frames", None), batch_size=batch_size, rank=rank,
                                world=world, keep_features=keep_features, desc=path.name)
    if result.skipped:
        logging.getLogger("vatools.stats").warning("%s: %d clips left out: %s", path, len(result.skipped),
                                                   "; ".join(f"{n}: {why}" for n, why in result.skipped[:5]))
    return result.stats

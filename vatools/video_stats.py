"""Feature statistics of images and clips: one loop for every FID/FVD/KID computation.

It serves the runner's video family, the demo's check, ``vatools stats``, ``vatools fid|fvd`` and
their torchrun sharding.

Items are ``(item_id, load)`` pairs; ``load()`` returns ``uint8`` RGB pixels: one image ``(H, W, 3)`` for
``kind="images"``, a clip ``(T, H, W, 3)`` (array or list of frames) for ``"frames"`` and ``"clips"``.

- ``images``: every image is a feature vector; images are extracted ``batch_size`` at a time.
- ``frames``: the first ``frames`` frames of each clip are a batch of images (one feature vector each).
- ``clips``: the first ``frames`` frames of each clip are one video (one feature vector).

A clip shorter than ``frames`` is never padded: it is left out and named in :attr:`FeatureStats.skipped`.
Under torch.distributed (``world > 1``) rank r takes items r, r + world, …, and the float64 moments are
merged in rank order on every rank (:func:`vatools.distributed.reduce_stats`).
"""

from __future__ import annotations

from collections.abc import Callable, Iterable
from dataclasses import dataclass, field

import numpy as np

from vatools.errors import ConfigError
from vatools.metrics.frechet import GaussianStats

from .progress import progress

KINDS = ("images", "frames", "clips")


@dataclass
class FeatureStats:
    """Statistics of the extracted features and the items left out, as ``(item_id, reason)``."""

    stats: GaussianStats
    skipped: list = field(default_factory=list)


def extractor_identity(extractor) -> dict:
    """``{name, version, weights_sha256}`` of an extractor.

    Its ``identity()``, or else its ``protocol`` (a protocol name, versioned by the protocol files) and
    ``weights_sha256`` attributes.
    """
    if hasattr(extractor, "identity"):
        return dict(extractor.identity())
    from vatools.metrics import protocols

    name = getattr(extractor, "protocol", None)
    version = None
    for family in ("fid", "fvd"):
        if name in protocols.names(family):
            version = protocols.load(family, name)["version"]
    return {"name": name, "version": version, "weights_sha256": getattr(extractor, "weights_sha256", None)}


def feature_statistics(items: Iterable[tuple[str, Callable[[], object]]], extractor, *, kind: str,
                       frames: int | None = None, batch_size: int = 32, rank: int = 0, world: int = 1,
                       keep_features: bool = False, metadata: dict | None = None,
                       desc: str = "features") -> FeatureStats:
    """Gaussian statistics of ``extractor``'s features of ``items`` (see the module docstring).

    The statistics carry the extractor's identity (protocol name, version, weights sha256) plus ``metadata``.
    """
    if kind not in KINDS:
        raise ConfigError(f"kind must be one of {KINDS}, got {kind!r}")
    if kind != "images" and (frames is None or frames < 1):
        raise ConfigError(f"kind {kind!r} needs the number of frames per clip")
    stats = GaussianStats(protocol={**extractor_identity(extractor), **(metadata or {})}, keep_features=keep_features)
    skipped = []
    pending: list[np.ndarray] = []
    mine = [item for i, item in enumerate(items) if i % world == rank]
    for item_id, load in progress(mine, desc=desc, unit="image" if kind == "images" else "clip"):
        pixels = load()
        if kind == "images":
            pending.append(np.asarray(pixels))
            if len(pending) == batch_size:
                stats.update(extractor(np.stack(pending)))
                pending = []
            continue
        clip = list(pixels) if not isinstance(pixels, np.ndarray) else pixels
        if len(clip) < frames:
            skipped.append((item_id, f"{len(clip)} frames, the protocol compares {frames}"))
            continue
        clip = np.stack(clip[:frames])
        stats.update(extractor(clip) if kind == "frames" else extractor(clip[None]))
    if pending:
        stats.update(extractor(np.stack(pending)))
    if world > 1:
        from .distributed import reduce_stats

        stats = reduce_stats(stats)
    return FeatureStats(stats, skipped)


def dataset_statistics(samples: Iterable, extractor, *, kind: str, frames: int, metadata: dict | None = None,
                       rank: int = 0, world: int = 1) -> FeatureStats:
    """Reference statistics of the GT future frames or clips of ``samples``.

    ``kind="frames"`` or ``"clips"``; samples with fewer than ``frames`` future frames are left out and
    named in ``skipped``.
    """
    from .schema import load_frame

    items = [(s.token, lambda s=s: [load_frame(f) for f in s.future_frames[:frames]]) for s in samples]
    return feature_statistics(items, extractor, kind=kind, frames=frames, metadata=metadata, rank=rank, world=world,
                              desc="reference")

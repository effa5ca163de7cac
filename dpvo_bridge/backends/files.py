"""Precomputed trajectories: ``<directory>/<clip_id>.txt`` in TUM or KITTI format."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from vatools.metrics.errors import MetricError

from ..trajectory_io import read_kitti, read_tum
from .base import VOResult


class FilesBackend:
    """Precomputed trajectories: ``<clip_id>.txt`` files (TUM or KITTI) in ``directory``."""
    name = "files"

    def __init__(self, directory, format: str = "tum"):
        if format not in ("tum", "kitti"):
            raise MetricError(f"format must be 'tum' or 'kitti', got {format!r}")
        self.directory = Path(directory)
        self.format = format

    def estimate(self, frames, K=None, *, clip_id: str | None = None) -> VOResult:
        """The stored trajectory of ``clip_id`` (``frames`` only fixes how many poses are needed)."""
        if clip_id is None:
            raise MetricError("the files backend needs clip_id to find <directory>/<clip_id>.txt")
        path = self.directory / f"{clip_id}.txt"
        if not path.exists():
            return VOResult(np.tile(np.eye(4), (len(frames) if frames is not None else 1, 1, 1)), False,
                            f"no trajectory file {path}", method="files")
        T = read_tum(path)[1] if self.format == "tum" else read_kitti(path)
        # re-anchor at the first pose so that the world is the first camera, as every backend returns
        T = np.linalg.inv(T[0]) @ T
        return VOResult(T, True, None, np.ones(len(T) - 1, bool), "files", {"path": str(path)})

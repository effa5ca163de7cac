"""Trajectory files: TUM (``t x y z qx qy qz qw`` per line) and KITTI (12 numbers of ``[R | t]`` per line).

Both hold camera-to-world poses. TUM stores quaternions in x, y, z, w order (evo's in-memory order is
w, x, y, z — mixing them up is a classic bug); this module converts to and from 4x4 matrices.
"""

from __future__ import annotations

import os
import tempfile

import numpy as np
from scipy.spatial.transform import Rotation

from vatools.metrics.errors import MetricError


def _write_text(path, text: str) -> None:
    """Atomic text write (temp file beside the target, then rename)."""
    path = os.fspath(path)
    fd, tmp = tempfile.mkstemp(dir=os.path.dirname(os.path.abspath(path)), suffix=".tmp")
    try:
        with os.fdopen(fd, "w", encoding="utf-8") as f:
            f.write(text)
        os.replace(tmp, path)
    except BaseException:
        os.unlink(tmp)
        raise


def _rows(path, ncols: int, what: str) -> np.ndarray:
    rows = []
    with open(path, encoding="utf-8") as f:
        for lineno, line in enumerate(f, 1):
            line = line.strip()
            if not line or line.startswith("#"):
                continue
            parts = line.replace(",", " ").split()
            if len(parts) != ncols:
                raise MetricError(f"{path}: line {lineno}: {len(parts)} values, a {what} line has {ncols}")
            try:
                rows.append([float(p) for p in parts])
            except ValueError:
                raise MetricError(f"{path}: line {lineno}: not a number in {line!r}") from None
    if not rows:
        raise MetricError(f"{path}: no poses")
    arr = np.asarray(rows)
    if not np.isfinite(arr).all():
        raise MetricError(f"{path}: non-finite values")
    return arr


def read_tum(path) -> tuple[np.ndarray, np.ndarray]:
    """Timestamps ``(N,)`` and camera-to-world poses ``(N, 4, 4)`` of a TUM file."""
    a = _rows(path, 8, "TUM")
    T = np.tile(np.eye(4), (len(a), 1, 1))
    T[:, :3, :3] = Rotation.from_quat(a[:, 4:8]).as_matrix()  # scipy's order is x, y, z, w like TUM
    T[:, :3, 3] = a[:, 1:4]
    return a[:, 0], T


def write_tum(path, timestamps, T_wc) -> None:
    """Write camera-to-world poses as a TUM file (``t x y z qx qy qz qw`` per line)."""
    T_wc = np.asarray(T_wc, np.float64)
    q = Rotation.from_matrix(T_wc[:, :3, :3]).as_quat()
    lines = [" ".join(repr(float(v)) for v in (t, *p, *qq))
             for t, p, qq in zip(timestamps, T_wc[:, :3, 3], q, strict=True)]
    _write_text(path, "\n".join(lines) + "\n")


def read_kitti(path) -> np.ndarray:
    """Camera-to-world poses ``(N, 4, 4)`` of a KITTI poses file."""
    a = _rows(path, 12, "KITTI")
    T = np.tile(np.eye(4), (len(a), 1, 1))
    T[:, :3, :] = a.reshape(-1, 3, 4)
    return T


def write_kitti(path, T_wc) -> None:
    """Write camera-to-world poses as a KITTI file (the top 3 rows of each matrix per line)."""
    T_wc = np.asarray(T_wc, np.float64)
    lines = [" ".join(repr(float(v)) for v in T[:3, :].ravel()) for T in T_wc]
    _write_text(path, "\n".join(lines) + "\n")

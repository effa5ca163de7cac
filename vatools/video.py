"""Video clips as lists of frames: from arrays, frame-reference sequences, MP4 files or image folders."""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from .errors import MediaError, MissingFileError
from .schema import load_frame

IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg", ".bmp")


def load_clip(video, max_frames: int | None = None) -> list[np.ndarray]:
    """``uint8 (H, W, 3)`` RGB frames of ``video``: the first ``max_frames`` of them (all when None).

    ``video`` is a ``(T, H, W, 3)`` array, a sequence of frame references, a video file (read with OpenCV,
    which stops decoding after ``max_frames``) or a folder of images (sorted by name; only the needed files
    are read).
    """
    stop = None if max_frames is None else max(0, int(max_frames))
    if isinstance(video, np.ndarray):
        return [np.asarray(f) for f in video[:stop]]
    if isinstance(video, (list, tuple)):
        return [load_frame(f) for f in video[:stop]]
    path = Path(os.fspath(video))
    if path.is_dir():
        files = sorted(p for p in path.iterdir() if p.suffix.lower() in IMAGE_SUFFIXES)
        if not files:
            raise MediaError("no image files in the video folder", path=str(path))
        return [load_frame(p) for p in files[:stop]]
    if not path.exists():
        raise MissingFileError("video not found", path=str(path))
    import cv2

    cap = cv2.VideoCapture(str(path))
    frames: list[np.ndarray] = []
    while stop is None or len(frames) < stop:
        ok, frame = cap.read()
        if not ok:
            break
        frames.append(np.ascontiguousarray(frame[..., ::-1]))
    cap.release()
    if not frames and stop != 0:
        raise MediaError("cannot decode any frame", path=str(path))
    return frames

"""Video clips as lists of frames: from arrays, frame-reference sequences, MP4 files or image folders."""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from .errors import MediaError, MissingFileError
from .schema import load_frame

IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg", ".bmp")


def load_clip(video) -> list[np.ndarray]:
    """``uint8 (H, W, 3)`` RGB frames of ``video``.

    ``video`` is a ``(T, H, W, 3)`` array, a sequence of frame references, a video file (read with OpenCV)
    or a folder of images (sorted by name).
    """
    if isinstance(video, np.ndarray):
        return [np.asarray(f) for f in video]
    if isinstance(video, (list, tuple)):
        return [load_frame(f) for f in video]
    path = Path(os.fspath(video))
    if path.is_dir():
        files = sorted(p for p in path.iterdir() if p.suffix.lower() in IMAGE_SUFFIXES)
        if not files:
            raise MediaError("no image files in the video folder", path=str(path))
        return [load_frame(p) for p in files]
    if not path.exists():
        raise MissingFileError("video not found", path=str(path))
    import cv2

    cap = cv2.VideoCapture(str(path))
    frames = []
    while True:
        ok, frame = cap.read()
        if not ok:
            break
        frames.append(np.ascontiguousarray(frame[..., ::-1]))
    cap.release()
    if not frames:
        raise MediaError("cannot decode any frame", path=str(path))
    return frames

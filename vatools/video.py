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


def write_h264(path, frames, fps: float = 2.0) -> Path:
    """Write ``uint8 (H, W, 3)`` RGB ``frames`` as an H.264 MP4 that browsers play (PyAV's bundled FFmpeg).

    yuv420p (the profile every browser decodes) needs even sizes: odd frames are padded by one black row or
    column. ``+faststart`` puts the index first, so a page can start playing before the file is loaded. The
    file is written next to ``path`` and moved into place. Needs the ``video`` extra.
    """
    try:
        import av
    except ImportError as exc:
        from .errors import MissingExtraError
        raise MissingExtraError('browser-playable videos need PyAV: pip install "vatools[video]"') from exc
    frames = [np.asarray(f, np.uint8) for f in frames]
    if not frames or any(f.ndim != 3 or f.shape[2] != 3 or f.shape != frames[0].shape for f in frames):
        raise MediaError("expected equal-sized (H, W, 3) frames", path=str(path))
    h, w = frames[0].shape[:2]
    H, W = h + h % 2, w + w % 2
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.name + ".part.mp4")
    from fractions import Fraction

    with av.open(str(tmp), mode="w", options={"movflags": "+faststart"}) as container:
        stream = container.add_stream("libx264", rate=Fraction(fps).limit_denominator(1000))
        stream.width, stream.height, stream.pix_fmt = W, H, "yuv420p"
        stream.options = {"crf": "20", "preset": "medium"}
        for f in frames:
            padded = np.zeros((H, W, 3), np.uint8)
            padded[:h, :w] = f
            for packet in stream.encode(av.VideoFrame.from_ndarray(padded, format="rgb24")):
                container.mux(packet)
        for packet in stream.encode():
            container.mux(packet)
    os.replace(tmp, path)
    return path

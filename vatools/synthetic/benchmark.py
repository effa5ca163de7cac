"""Write the synthetic benchmark in vatools' folder format (see :mod:`vatools.loaders.folder`).

``write_benchmark`` renders every scene (in parallel worker processes), writes the frames, the index and
the manifest into a temporary directory and renames it into place, so a reader never sees a half-written
dataset. The output is a pure function of the arguments: the same seed gives byte-identical files.
``ensure_benchmark`` keeps one copy per configuration under ``$VATOOLS_HOME/synthetic/`` and reuses it.
"""

from __future__ import annotations

import json
import logging
import multiprocessing as mp
import os
import shutil
import sys
from pathlib import Path

import numpy as np
from tqdm import tqdm

from ..atomic import atomic_write
from ..errors import ConfigError, OutputExistsError
from ..paths import vatools_home
from .samples import DATASET_NAME, default_camera, scene_samples
from .world import (
    EGO_LENGTH_M,
    EGO_REAR_OVERHANG_M,
    EGO_WIDTH_M,
    SPLITS,
    TICK_DT_S,
    TICKS_PER_KEYFRAME,
    WORLD_VERSION,
    make_scene,
)

log = logging.getLogger("vatools.synthetic")

FPS_CHOICES = (2, 10)
IMAGE_FORMATS = ("jpg", "png")
JPEG_QUALITY = 92


def _stride(fps: int) -> int:
    if fps not in FPS_CHOICES:
        raise ConfigError(f"fps must be one of {FPS_CHOICES}, got {fps}")
    return int(round(1.0 / (fps * TICK_DT_S)))


def _write_scene(job) -> list[dict]:
    """Render and write one scene's frames (and clip); return its index rows. Runs in a worker process."""
    import cv2

    from vatools.loaders.folder import sample_to_row

    from .render import FrameRenderer

    cv2.setNumThreads(1)
    root, seed, index, fps, image_format, width, height, video = job
    root = Path(root)
    camera = default_camera(width, height)
    scene = make_scene(seed, index)
    stride = _stride(fps)
    ticks = range(0, len(scene.ego_poses), stride)
    frame_dir = root / "frames" / scene.name
    frame_dir.mkdir(parents=True, exist_ok=True)
    renderer = FrameRenderer(scene, camera)
    refs = {}
    params = [cv2.IMWRITE_JPEG_QUALITY, JPEG_QUALITY] if image_format == "jpg" else [cv2.IMWRITE_PNG_COMPRESSION, 3]
    writer = None
    if video:
        (root / "clips").mkdir(exist_ok=True)
        writer = cv2.VideoWriter(str(root / "clips" / f"{scene.name}.mp4"), cv2.VideoWriter_fourcc(*"mp4v"), fps,
                                 (width, height))
    for tick in ticks:
        frame = renderer.render(tick)
        bgr = np.ascontiguousarray(frame[..., ::-1])
        ok, data = cv2.imencode(f".{image_format}", bgr, params)
        if not ok:
            raise RuntimeError(f"cannot encode frame {tick} of {scene.name}")
        path = frame_dir / f"{tick:04d}.{image_format}"
        path.write_bytes(data.tobytes())
        refs[tick] = str(path)
        if writer is not None:
            writer.write(bgr)
    if writer is not None:
        writer.release()
    samples = scene_samples(scene, camera=camera, frame_refs=refs, frame_stride_ticks=stride)
    return [sample_to_row(s, root, scene.split) for s in samples]


def write_benchmark(out, *, scenes: int = 64, seed: int = 0, fps: int = 2, image_format: str = "jpg",
                    width: int = 448, height: int = 256, video: bool = False, workers: int = 1,
                    overwrite: bool = False) -> Path:
    """Render ``scenes`` scenes of world ``seed`` into a folder dataset at ``out`` and return its path.

    ``workers > 1`` renders in a spawned process pool (the caller's main module must then be import-safe,
    i.e. guarded by ``if __name__ == "__main__"``); ``None`` uses every core.
    """
    import pyarrow as pa
    import pyarrow.parquet as pq

    from vatools.loaders.folder import FORMAT_NAME, FORMAT_VERSION, INDEX, MANIFEST, index_schema

    _stride(fps)
    if image_format not in IMAGE_FORMATS:
        raise ConfigError(f"image_format must be one of {IMAGE_FORMATS}, got {image_format!r}")
    out = Path(out)
    if out.exists() and any(out.iterdir()):
        if not overwrite:
            raise OutputExistsError("exists and is not empty; pass overwrite=True (--overwrite) to replace it",
                                    path=str(out))
    tmp = out.parent / f".{out.name}.partial-{os.getpid()}"
    shutil.rmtree(tmp, ignore_errors=True)
    tmp.mkdir(parents=True)
    jobs = [(str(tmp), seed, i, fps, image_format, width, height, video) for i in range(scenes)]
    workers = max(1, min(workers or os.cpu_count() or 1, scenes))
    bar = dict(total=scenes, desc="synth", unit="scene", disable=not sys.stderr.isatty(), file=sys.stderr)
    try:
        if workers == 1:
            results = [_write_scene(j) for j in tqdm(jobs, **bar)]
        else:
            with mp.get_context("spawn").Pool(workers) as pool:
                results = list(tqdm(pool.imap(_write_scene, jobs), **bar))
        rows = [r for scene_rows in results for r in scene_rows]
        table = pa.Table.from_pylist(rows, schema=index_schema())
        atomic_write(tmp / INDEX, lambda f: pq.write_table(table, f))
        manifest = {"format": FORMAT_NAME, "version": FORMAT_VERSION, "name": DATASET_NAME, "fps": fps,
                    "frame_dt_s": _stride(fps) * TICK_DT_S, "image_format": image_format, "splits": list(SPLITS),
                    "num_samples": len(rows), "num_scenes": scenes, "complete": True,
                    "ego": {"length_m": EGO_LENGTH_M, "width_m": EGO_WIDTH_M,
                            "offset_m": EGO_LENGTH_M / 2 - EGO_REAR_OVERHANG_M},
                    "generator": {"kind": "vatools.synthetic", "world_version": WORLD_VERSION, "seed": seed,
                                  "scenes": scenes, "width": width, "height": height,
                                  "keyframe_ticks": TICKS_PER_KEYFRAME, "video": video}}
        atomic_write(tmp / MANIFEST, json.dumps(manifest, indent=2) + "\n")
        if out.exists():
            shutil.rmtree(out)
        os.replace(tmp, out)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    log.info("wrote %d samples of %d scenes to %s", len(rows), scenes, out)
    return out


def benchmark_cache_dir(*, scenes: int, seed: int, fps: int = 2, image_format: str = "jpg", width: int = 448,
                        height: int = 256) -> Path:
    """Where the benchmark of these settings is cached under ``$VATOOLS_HOME``."""
    return (vatools_home() / "synthetic" /
            f"w{WORLD_VERSION}-seed{seed}-scenes{scenes}-{fps}hz-{width}x{height}-{image_format}")


def ensure_benchmark(*, scenes: int = 64, seed: int = 0, fps: int = 2, image_format: str = "jpg",
                     width: int = 448, height: int = 256, root=None) -> Path:
    """The folder dataset for this configuration, written on first use and reused while it is complete."""
    root = Path(root) if root is not None else benchmark_cache_dir(
        scenes=scenes, seed=seed, fps=fps, image_format=image_format, width=width, height=height)
    manifest = root / "dataset.json"
    if manifest.exists():
        try:
            m = json.loads(manifest.read_text())
            g = m.get("generator", {})
            if (m.get("complete") and g.get("world_version") == WORLD_VERSION and g.get("seed") == seed
                    and g.get("scenes") == scenes and m.get("fps") == fps and (root / "index.parquet").exists()):
                return root
        except (json.JSONDecodeError, AttributeError):
            pass
        log.warning("%s is incomplete or stale; regenerating it", root)
    log.info("generating the synthetic benchmark (%d scenes, seed %d) into %s", scenes, seed, root)
    return write_benchmark(root, scenes=scenes, seed=seed, fps=fps, image_format=image_format, width=width,
                           height=height, overwrite=True)

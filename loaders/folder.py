"""vatools' own on-disk dataset format (what ``vatools synth`` writes), and its loader.

Layout::

    ROOT/
      dataset.json          {"format": "vatools-folder", "version": 1, "name", "fps", "image_format",
                             "splits": [...], "num_samples", "complete": true, "generator": {...},
                             "ego": {"length_m", "width_m", "offset_m"} (optional)}
      index.parquet         one row per sample token (columns below)
      frames/<scene>/<NNNN>.jpg|png    RGB frames (file name = simulation tick / frame number)
      clips/<scene>.mp4     optional video of the whole scene at ``fps``

``index.parquet`` columns: ``token``, ``dataset``, ``scene``, ``split``, ``timestamp_us``, ``trajectory``
(T x [x, y, yaw]), ``trajectory_valid``, ``trajectory_dt_s``, ``ego_velocity`` [vx, vy], ``history_frames``
and ``future_frames`` (paths relative to ROOT), ``history_valid``, ``frame_dt_s``, ``history_poses``,
``command``, ``instruction``, ``camera_name``, ``camera_K`` (9, row-major), ``camera_cam_to_ego`` (16,
row-major), ``camera_width``, ``camera_height``, ``drivable_area`` (list of [[x, y], ...] rings),
``agents_centers`` ((T+1) x M x [x, y]), ``agents_size`` ((T+1) x M x [length, width]), ``agents_yaw``,
``agents_valid``, ``agents_category``, ``agents_track_id``, ``meta_json``. All geometry is in the anchor's
ego frame (x forward, y left), metres and radians, float64, exactly as in :class:`vatools.schema.Sample`.

Missing or corrupt frame files are reported per token: ``on_error="raise"`` raises
:class:`~vatools.errors.DatasetError` naming the file and the token; ``"skip"`` leaves the sample out of
iteration and records it in ``failures`` (see :class:`vatools.loaders.base.SampleIndex`).
"""

from __future__ import annotations

import json
import os
from functools import cached_property
from pathlib import Path

import numpy as np

from vatools.errors import ConfigError, DatasetError
from vatools.schema import AgentBoxes, Camera, Sample

from .base import ON_ERROR, SampleIndex
from .common import choice

FORMAT_NAME = "vatools-folder"
FORMAT_VERSION = 1
INDEX = "index.parquet"
MANIFEST = "dataset.json"
IMAGE_MAGIC = {".jpg": b"\xff\xd8\xff", ".jpeg": b"\xff\xd8\xff", ".png": b"\x89PNG\r\n\x1a\n"}
VERIFY = ("none", "header", "decode")


def sample_to_row(sample: Sample, root: Path, split: str | None) -> dict:
    """The index row of ``sample``; frame references must be files under ``root``."""
    def rel(ref):
        if isinstance(ref, np.ndarray):
            raise DatasetError("frames must be files to be written to a folder dataset", token=sample.token,
                               field="frames")
        return Path(os.path.relpath(os.fspath(ref), root)).as_posix()

    a, cam = sample.agents, sample.camera
    return {
        "token": sample.token, "dataset": sample.dataset, "scene": sample.scene, "split": split,
        "timestamp_us": sample.timestamp_us, "trajectory": sample.trajectory.tolist(),
        "trajectory_valid": sample.trajectory_valid.tolist(), "trajectory_dt_s": sample.trajectory_dt_s,
        "ego_velocity": sample.ego_velocity.tolist(),
        "history_frames": [rel(r) for r in sample.history_frames],
        "history_valid": np.asarray(sample.history_valid).tolist(),
        "future_frames": [rel(r) for r in sample.future_frames], "frame_dt_s": sample.frame_dt_s,
        "history_poses": None if sample.history_poses is None else sample.history_poses.tolist(),
        "command": sample.command, "instruction": sample.instruction,
        "camera_name": None if cam is None else cam.name,
        "camera_K": None if cam is None else cam.K.ravel().tolist(),
        "camera_cam_to_ego": None if cam is None else cam.cam_to_ego.ravel().tolist(),
        "camera_width": None if cam is None else cam.width, "camera_height": None if cam is None else cam.height,
        "drivable_area": None if sample.drivable_area is None else [p.tolist() for p in sample.drivable_area],
        "agents_centers": None if a is None else a.centers.tolist(),
        "agents_size": None if a is None else a.size.tolist(),
        "agents_yaw": None if a is None else a.yaw.tolist(),
        "agents_valid": None if a is None else a.valid.tolist(),
        "agents_category": None if a is None else list(a.category),
        "agents_track_id": None if a is None else list(a.track_id),
        "meta_json": json.dumps(sample.meta, sort_keys=True),
    }


def index_schema():
    """The Arrow schema of ``index.parquet`` (one row per sample)."""
    import pyarrow as pa

    f64, vec = pa.float64(), pa.list_(pa.float64())
    mat, ten = pa.list_(vec), pa.list_(pa.list_(vec))
    return pa.schema([
        ("token", pa.string()), ("dataset", pa.string()), ("scene", pa.string()), ("split", pa.string()),
        ("timestamp_us", pa.int64()), ("trajectory", mat), ("trajectory_valid", pa.list_(pa.bool_())),
        ("trajectory_dt_s", f64), ("ego_velocity", vec), ("history_frames", pa.list_(pa.string())),
        ("history_valid", pa.list_(pa.bool_())), ("future_frames", pa.list_(pa.string())), ("frame_dt_s", f64),
        ("history_poses", mat), ("command", pa.string()), ("instruction", pa.string()),
        ("camera_name", pa.string()), ("camera_K", vec), ("camera_cam_to_ego", vec), ("camera_width", pa.int64()),
        ("camera_height", pa.int64()), ("drivable_area", ten), ("agents_centers", ten), ("agents_size", ten),
        ("agents_yaw", mat), ("agents_valid", pa.list_(pa.list_(pa.bool_()))),
        ("agents_category", pa.list_(pa.string())), ("agents_track_id", pa.list_(pa.string())),
        ("meta_json", pa.string()),
    ])


def row_to_sample(row: dict, root: Path) -> Sample:
    """Rebuild the :class:`Sample` of an index row (frame paths resolved against ``root``)."""
    token = row["token"]
    cam = None
    if row["camera_K"] is not None:
        cam = Camera(K=np.reshape(row["camera_K"], (3, 3)), cam_to_ego=np.reshape(row["camera_cam_to_ego"], (4, 4)),
                     width=row["camera_width"], height=row["camera_height"], name=row["camera_name"])
    agents = None
    if row["agents_valid"] is not None:
        m = len(row["agents_category"])
        steps = len(row["agents_valid"])
        agents = AgentBoxes(
            centers=np.asarray(row["agents_centers"], float).reshape(steps, m, 2),
            size=np.asarray(row["agents_size"], float).reshape(steps, m, 2),
            yaw=np.asarray(row["agents_yaw"], float).reshape(steps, m),
            valid=np.asarray(row["agents_valid"], bool).reshape(steps, m),
            category=np.array(row["agents_category"], dtype=object),
            track_id=np.array(row["agents_track_id"], dtype=object), token=token)
    drivable = None if row["drivable_area"] is None else [np.asarray(p, float) for p in row["drivable_area"]]
    return Sample(
        token=token, dataset=row["dataset"], scene=row["scene"], timestamp_us=row["timestamp_us"],
        trajectory=np.asarray(row["trajectory"], float), trajectory_valid=np.asarray(row["trajectory_valid"], bool),
        trajectory_dt_s=row["trajectory_dt_s"], ego_velocity=np.asarray(row["ego_velocity"], float),
        history_frames=tuple(str(root / p) for p in row["history_frames"]),
        history_valid=np.asarray(row["history_valid"], bool),
        future_frames=tuple(str(root / p) for p in row["future_frames"]), frame_dt_s=row["frame_dt_s"],
        history_poses=None if row["history_poses"] is None else np.asarray(row["history_poses"], float),
        command=row["command"], instruction=row["instruction"], agents=agents, drivable_area=drivable, camera=cam,
        meta=json.loads(row["meta_json"]) if row["meta_json"] else {})


def check_frame_file(path: str, verify: str) -> str | None:
    """Why a frame file is unusable (None when it is fine) under the ``verify`` level."""
    if verify == "none":
        return None
    if not os.path.isfile(path):
        return "frame file not found"
    magic = IMAGE_MAGIC.get(os.path.splitext(path)[1].lower())
    with open(path, "rb") as f:
        head = f.read(16)
    if not head:
        return "frame file is empty"
    if magic is not None and not head.startswith(magic):
        return "frame file is not a valid image (bad header)"
    if verify == "decode":
        import cv2

        # a truncated JPEG or PNG still decodes (the rest is grey), so its end marker is checked too
        with open(path, "rb") as f:
            f.seek(max(0, os.path.getsize(path) - 64))
            tail = f.read().rstrip(b"\x00")
        endings = {b"\xff\xd8\xff": b"\xff\xd9", b"\x89PNG\r\n\x1a\n": b"IEND\xaeB`\x82"}
        ending = endings.get(magic) if magic is not None else None
        if ending is not None and not tail.endswith(ending):
            return "frame file is truncated (no end-of-image marker)"
        if cv2.imread(path, cv2.IMREAD_UNCHANGED) is None:
            return "frame file cannot be decoded"
    return None


class FolderLoader(SampleIndex):
    """Samples of a vatools folder dataset.

    Args:
        root: the dataset directory.
        split: one of the dataset's splits, or None for every sample.
        on_error: ``"raise"`` or ``"skip"`` for samples with missing or corrupt frame files.
        verify: how frame files are checked when a sample is loaded: ``"none"``, ``"header"`` (exists,
            non-empty, image magic bytes; default) or ``"decode"`` (decodes every frame).
    """

    name = "folder"

    def __init__(self, root, split: str | None = None, on_error: str = "raise", verify: str = "header"):
        self.root = Path(root)
        choice("on_error", on_error, ON_ERROR)
        choice("verify", verify, VERIFY)
        self.on_error = on_error
        self.verify = verify
        manifest = self.root / MANIFEST
        if not manifest.exists():
            raise DatasetError(f"not a vatools folder dataset (no {MANIFEST})", path=str(manifest))
        try:
            self.manifest = json.loads(manifest.read_text())
        except json.JSONDecodeError as exc:
            raise DatasetError(f"invalid JSON ({exc.msg})", path=str(manifest)) from None
        if self.manifest.get("format") != FORMAT_NAME or self.manifest.get("version") != FORMAT_VERSION:
            raise DatasetError(f"unsupported format {self.manifest.get('format')!r} version "
                               f"{self.manifest.get('version')!r}", path=str(manifest))
        self.name = self.manifest.get("name", "folder")
        #: the ego box (length_m, width_m, offset_m of its centre ahead of the trajectory point), if declared
        self.ego_box = self.manifest.get("ego")
        if self.ego_box is not None:
            box = self.ego_box
            bad = [k for k in ("length_m", "width_m", "offset_m") if not isinstance(box, dict)
                   or isinstance(box.get(k), bool) or not isinstance(box.get(k), (int, float))
                   or not np.isfinite(box[k])]
            if bad or box["length_m"] <= 0 or box["width_m"] <= 0:
                raise DatasetError(f"the ego box must have positive length_m and width_m and a finite offset_m, "
                                   f"got {box!r}", path=str(manifest), field="ego")
        self.splits = tuple(self.manifest.get("splits", ()))
        if split is not None and split not in self.splits:
            raise ConfigError(f"unknown split {split!r} of {self.root}; the dataset has {self.splits}")
        self.split = split

    @cached_property
    def _rows(self) -> dict[str, dict]:
        import pyarrow as pa
        import pyarrow.parquet as pq

        path = self.root / INDEX
        try:
            table = pq.read_table(path)
        except (pa.ArrowException, OSError) as exc:
            raise DatasetError(f"cannot read the index ({exc})", path=str(path)) from None
        missing = [c for c in index_schema().names if c not in table.column_names]
        if missing:
            raise DatasetError(f"index lacks columns {missing}", path=str(path))
        rows = {}
        for row in table.to_pylist():
            if self.split is None or row["split"] == self.split:
                if row["token"] in rows:
                    raise DatasetError("duplicate token in the index", path=str(path), token=row["token"])
                rows[row["token"]] = row
        return rows

    def _all_tokens(self) -> list[str]:
        return list(self._rows)

    def _load(self, token: str) -> Sample:
        row = self._rows[token]
        for rel in (*row["history_frames"], *row["future_frames"]):
            path = str(self.root / rel)
            why = check_frame_file(path, self.verify)
            if why is not None:
                raise DatasetError(why, path=path, token=token, field="frames")
        return row_to_sample(row, self.root)

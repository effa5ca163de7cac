"""The model-inputs folder: what a model may see of a dataset, and nothing of its future.

``vatools inputs`` writes it so a model in any language can produce a predictions file without ever holding
the answers (the GT trajectory, the future frames, the agents and the map stay behind). Layout::

    ROOT/
      inputs.json        {"format": "vatools-inputs", "version": 1, "dataset", "split", "num_samples",
                          "token_list_sha256", "fields": {...}}
      inputs.parquet     one row per token (columns below)
      tokens.txt         the tokens, one per line, in dataset order
      frames/<scene>/<file>   copies of the history frames (RGB images)

``inputs.parquet`` columns (the fields of :class:`vatools.schema.ModelInput`; ego frame of the anchor, x
forward, y left, metres, radians, microseconds): ``token``, ``dataset``, ``scene``, ``timestamp_us``,
``history_frames`` (paths relative to ROOT, oldest first, the last is the current frame), ``history_valid``,
``history_timestamps_us``, ``frame_dt_s``, ``ego_velocity`` [vx, vy], ``ego_acceleration`` [ax, ay] or null,
``history_poses`` (l x [x, y, yaw]) or null, ``command``, ``command_privileged``, ``instruction``,
``horizon`` (poses to predict), ``trajectory_dt_s`` (their spacing), ``camera_K`` (9, row-major),
``camera_cam_to_ego`` (16, row-major), ``camera_width``, ``camera_height``, ``camera_name``.
"""

from __future__ import annotations

import hashlib
import json
import os
import shutil
import tempfile
from collections.abc import Iterable
from pathlib import Path

import numpy as np

from vatools.errors import DatasetError, OutputExistsError
from vatools.schema import Camera, ModelInput

FORMAT_NAME = "vatools-inputs"
FORMAT_VERSION = 1
MANIFEST = "inputs.json"
TABLE = "inputs.parquet"


def _schema():
    import pyarrow as pa

    f64, vec = pa.float64(), pa.list_(pa.float64())
    return pa.schema([
        ("token", pa.string()), ("dataset", pa.string()), ("scene", pa.string()), ("timestamp_us", pa.int64()),
        ("history_frames", pa.list_(pa.string())), ("history_valid", pa.list_(pa.bool_())),
        ("history_timestamps_us", pa.list_(pa.int64())), ("frame_dt_s", f64), ("ego_velocity", vec),
        ("ego_acceleration", vec), ("history_poses", pa.list_(vec)), ("command", pa.string()),
        ("command_privileged", pa.bool_()), ("instruction", pa.string()), ("horizon", pa.int64()),
        ("trajectory_dt_s", f64), ("camera_K", vec), ("camera_cam_to_ego", vec), ("camera_width", pa.int64()),
        ("camera_height", pa.int64()), ("camera_name", pa.string()),
    ])


def _copy_frame(ref, dest: Path) -> None:
    dest.parent.mkdir(parents=True, exist_ok=True)
    if isinstance(ref, np.ndarray):
        import cv2

        img = ref if ref.ndim == 2 else ref[..., ::-1]
        if not cv2.imwrite(str(dest.with_suffix(".png")), img):
            raise DatasetError("cannot write the frame", path=str(dest))
        return
    try:
        shutil.copyfile(os.fspath(ref), dest)
    except OSError as exc:
        raise DatasetError(f"cannot copy the history frame ({exc.strerror})", path=os.fspath(ref)) from None


def write_model_inputs(inputs: Iterable[ModelInput], out, *, dataset: str, split: str | None,
                       overwrite: bool = False) -> Path:
    """Write ``inputs`` to the folder ``out`` (see the module docstring); returns ``out``.

    The folder is assembled beside ``out`` and moved into place at the end, so an interrupted write leaves
    no half folder; an existing non-empty ``out`` is replaced only with ``overwrite``.
    """
    import pyarrow as pa
    import pyarrow.parquet as pq

    out = Path(out)
    if out.exists() and any(out.iterdir()) and not overwrite:
        raise OutputExistsError("exists and is not empty; pass overwrite=True (--overwrite) to replace it",
                                path=str(out))
    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=f".{out.name}.", dir=out.parent))
    try:
        rows, tokens = [], []
        for m in inputs:
            frames = []
            for k, ref in enumerate(m.history_frames):
                name = f"{k:02d}_{Path(os.fspath(ref)).name}" if not isinstance(ref, np.ndarray) else f"{k:02d}.png"
                rel = Path("frames") / m.scene / m.token / name
                _copy_frame(ref, tmp / rel)
                frames.append(rel.as_posix())
            cam = m.camera
            rows.append({
                "token": m.token, "dataset": m.dataset, "scene": m.scene, "timestamp_us": m.timestamp_us,
                "history_frames": frames, "history_valid": np.asarray(m.history_valid).tolist(),
                "history_timestamps_us": np.asarray(m.history_timestamps_us).tolist(), "frame_dt_s": m.frame_dt_s,
                "ego_velocity": m.ego_velocity.tolist(),
                "ego_acceleration": None if m.ego_acceleration is None else m.ego_acceleration.tolist(),
                "history_poses": None if m.history_poses is None else m.history_poses.tolist(),
                "command": m.command, "command_privileged": m.command_privileged, "instruction": m.instruction,
                "horizon": m.horizon, "trajectory_dt_s": m.trajectory_dt_s,
                "camera_K": None if cam is None else cam.K.ravel().tolist(),
                "camera_cam_to_ego": None if cam is None else cam.cam_to_ego.ravel().tolist(),
                "camera_width": None if cam is None else cam.width,
                "camera_height": None if cam is None else cam.height, "camera_name": None if cam is None else cam.name})
            tokens.append(m.token)
        pq.write_table(pa.Table.from_pylist(rows, schema=_schema()), tmp / TABLE)
        (tmp / "tokens.txt").write_text("".join(t + "\n" for t in tokens))
        manifest = {"format": FORMAT_NAME, "version": FORMAT_VERSION, "dataset": dataset, "split": split,
                    "num_samples": len(tokens),
                    "token_list_sha256": hashlib.sha256("\n".join(tokens).encode()).hexdigest(),
                    "note": "model inputs only: no future trajectory, future frames, agents or map"}
        (tmp / MANIFEST).write_text(json.dumps(manifest, indent=2) + "\n")
        if out.exists():
            shutil.rmtree(out)
        os.replace(tmp, out)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    return out


def read_model_inputs(root) -> list[ModelInput]:
    """The :class:`ModelInput` of every row of an inputs folder (frame paths resolved against ``root``)."""
    import pyarrow.parquet as pq

    root = Path(root)
    manifest_path = root / MANIFEST
    try:
        manifest = json.loads(manifest_path.read_text())
    except FileNotFoundError:
        raise DatasetError(f"not a model-inputs folder (no {MANIFEST})", path=str(manifest_path)) from None
    except json.JSONDecodeError as exc:
        raise DatasetError(f"invalid JSON ({exc.msg})", path=str(manifest_path)) from None
    if manifest.get("format") != FORMAT_NAME or manifest.get("version") != FORMAT_VERSION:
        raise DatasetError(f"unsupported format {manifest.get('format')!r} version {manifest.get('version')!r}",
                           path=str(manifest_path))
    out = []
    for row in pq.read_table(root / TABLE).to_pylist():
        cam = None
        if row["camera_K"] is not None:
            cam = Camera(K=np.reshape(row["camera_K"], (3, 3)), cam_to_ego=np.reshape(row["camera_cam_to_ego"], (4, 4)),
                         width=row["camera_width"], height=row["camera_height"], name=row["camera_name"])
        out.append(ModelInput(
            token=row["token"], dataset=row["dataset"], scene=row["scene"], timestamp_us=row["timestamp_us"],
            history_frames=tuple(str(root / p) for p in row["history_frames"]),
            history_valid=np.asarray(row["history_valid"], bool),
            history_timestamps_us=np.asarray(row["history_timestamps_us"], np.int64), frame_dt_s=row["frame_dt_s"],
            camera=cam, ego_velocity=np.asarray(row["ego_velocity"], float),
            ego_acceleration=None if row["ego_acceleration"] is None else np.asarray(row["ego_acceleration"], float),
            history_poses=None if row["history_poses"] is None else np.asarray(row["history_poses"], float),
            command=row["command"], command_privileged=row["command_privileged"], instruction=row["instruction"],
            horizon=row["horizon"], trajectory_dt_s=row["trajectory_dt_s"]))
    return out

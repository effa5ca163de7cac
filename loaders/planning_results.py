"""Planning result files of other repositories, read as their test scripts write them.

``vad``: VAD's ``tools/test.py --out results.pkl`` (commit 1688c4b) dumps, with ``mmcv.dump`` (pickle), the list
of per-sample ``bbox_results`` of ``VAD.simple_test``: ``{"pts_bbox": {"ego_fut_preds": tensor (3, 6, 2),
"ego_fut_cmd": tensor (1, 1, 1, 3), "boxes_3d": LiDARInstance3DBoxes, ...}, "metric_results": {...}}``. The
entries carry no token: entry ``i`` belongs to the ``i``-th info of the evaluated info file in timestamp order
(mmdet3d's ``NuScenesDataset.load_annotations``; VAD tests with ``load_interval = 1``). The plan is
``ego_fut_preds[argmax(ego_fut_cmd)]``, per-step offsets of the LiDAR origin in the LiDAR frame, cumulated as
VAD's own metric does, then rotated into vatools' axes by the info's LiDAR-to-ego yaw: the frame
:class:`~vatools.loaders.mmdet3d_info.PlanningInfoLoader` gives the GT in.

The pickle goes through the restricted unpickler: torch tensors are rebuilt from their storages with
``torch.load(weights_only=True)``; mmdet3d's box classes become stand-ins; any other global is refused by name.
"""

from __future__ import annotations

import io
import pickle
from pathlib import Path

import numpy as np

from vatools.errors import DatasetError
from vatools.frames import rotate_points, yaw_from_quaternion

from .common import RestrictedUnpickler, StandIn
from .mmdet3d_info import headings, read_infos

FORMATS = ("vad",)
_BOXES = ("LiDARInstance3DBoxes", "CameraInstance3DBoxes", "DepthInstance3DBoxes")
STAND_INS = {(f"mmdet3d.core.bbox.structures.{m}", name): type(name, (StandIn,), {"foreign": f"mmdet3d {name}"})
             for m, name in (("lidar_box3d", _BOXES[0]), ("cam_box3d", _BOXES[1]), ("depth_box3d", _BOXES[2]))}


class _TensorUnpickler(RestrictedUnpickler):
    """Adds torch's tensor reconstruction (storages through ``torch.load(weights_only=True)``)."""

    def find_class(self, module, name):
        if (module, name) == ("torch._utils", "_rebuild_tensor_v2"):
            import torch._utils
            return torch._utils._rebuild_tensor_v2
        if (module, name) == ("torch.storage", "_load_from_bytes"):
            import torch
            return lambda data: torch.load(io.BytesIO(data), weights_only=True)
        return super().find_class(module, name)


def _load(path: Path):
    try:
        import torch  # noqa: F401  (tensors are rebuilt with torch)
    except ImportError:
        raise DatasetError("reading a VAD results file needs torch (pip install 'vatools[torch]')",
                           path=str(path)) from None
    try:
        with open(path, "rb") as f:
            return _TensorUnpickler(f, stand_ins=STAND_INS).load()
    except FileNotFoundError:
        raise DatasetError("results file not found", path=str(path)) from None
    except pickle.UnpicklingError as exc:
        raise DatasetError(str(exc), path=str(path)) from None
    except (EOFError, ValueError, TypeError, AttributeError, IndexError, KeyError, RuntimeError) as exc:
        raise DatasetError(f"not a readable results pickle ({type(exc).__name__}: {exc})"[:300],
                           path=str(path)) from None


def read_vad_results(path, infos_path) -> dict[str, np.ndarray]:
    """``{token: (6, 3) poses}`` of a VAD ``results.pkl`` against the info file it was computed on.

    Raises:
        DatasetError: naming the file (and the entry) for a count that does not match the infos, an entry
            without ``pts_bbox.ego_fut_preds`` / ``ego_fut_cmd``, or a refused global.
    """
    path = Path(path)
    results = _load(path)
    if not isinstance(results, list):
        raise DatasetError(f"a VAD results file is a list of per-sample dicts, got {type(results).__name__}",
                           path=str(path))
    layout, infos = read_infos(infos_path)
    if layout != "planning":
        raise DatasetError("VAD results need the temporal info file they were computed on", path=str(infos_path))
    infos = sorted(infos, key=lambda e: e["timestamp"])             # mmdet3d's NuScenesDataset order
    if len(results) != len(infos):
        raise DatasetError(f"{len(results)} results for {len(infos)} infos: results must cover the info file in "
                           "order (load_interval 1)", path=str(path))
    out: dict[str, np.ndarray] = {}
    for i, (entry, info) in enumerate(zip(results, infos, strict=True)):
        token = str(info["token"])
        bbox = entry.get("pts_bbox") if isinstance(entry, dict) else None
        if not isinstance(bbox, dict) or "ego_fut_preds" not in bbox or "ego_fut_cmd" not in bbox:
            raise DatasetError(f"entry {i} has no pts_bbox.ego_fut_preds / ego_fut_cmd", path=str(path), token=token,
                               field="pts_bbox")
        preds = np.asarray(bbox["ego_fut_preds"], np.float64)
        cmd = np.asarray(bbox["ego_fut_cmd"], np.float64).reshape(-1)
        if preds.ndim != 3 or preds.shape[-1] != 2 or len(cmd) != preds.shape[0] or not cmd.any():
            raise DatasetError(f"entry {i}: ego_fut_preds {preds.shape} and ego_fut_cmd {cmd.shape} do not match",
                               path=str(path), token=token, field="ego_fut_preds")
        plan = np.cumsum(preds[int(np.flatnonzero(cmd)[0])], axis=0)       # VAD: the first set command
        xy = rotate_points(plan, float(yaw_from_quaternion(info["lidar2ego_rotation"])))
        out[token] = np.concatenate([xy, headings(xy)[:, None]], 1)
    return out


def read_results(path, fmt: str, *, infos_path) -> dict[str, np.ndarray]:
    """``{token: poses}`` of a result file in format ``fmt`` (:data:`FORMATS`)."""
    if fmt != "vad":
        raise DatasetError(f"unknown results format {fmt!r}; expected one of {FORMATS}", path=str(path))
    return read_vad_results(path, infos_path)

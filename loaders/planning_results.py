"""Planning result files of other repositories, read as their test scripts write them.

Every format is a pickle of ``mmcv.dump`` (``tools/test.py --out results.pkl``); plans are in the nuScenes LiDAR
frame (x right, y forward) and are rotated into vatools' axes by the sample's LiDAR-to-ego yaw, the frame in
which :class:`~vatools.loaders.mmdet3d_info.PlanningInfoLoader` and
:class:`~vatools.loaders.nuscenes.NuScenesLoader` give the GT.

========== ======================================= =========================================================
format     followed                                 per-sample entry -> plan
========== ======================================= =========================================================
vad        hustvl/VAD 1688c4b, ``VAD.simple_test``  ``pts_bbox.ego_fut_preds`` (3, 6, 2) per-step offsets,
                                                    the row of ``ego_fut_cmd`` (one-hot), cumulated
genad      wzzheng/GenAD b16667f, ``GenAD.py``      as ``vad`` (GenAD keeps VAD's output layout)
sparsedrive swc-17/SparseDrive ec0225d,             ``img_bbox.final_planning`` (6, 2), already cumulated and
           ``HierarchicalPlanningDecoder.decode``   selected by the GT command and the best mode
uniad      OpenDriveLab/UniAD dd161b2,              the file is ``{"bbox_results": [...]}``; each entry has
           ``apis/test.py custom_multi_gpu_test``   ``token`` and ``planning_traj`` (1, 6, 2), cumulated
========== ======================================= =========================================================

VAD, GenAD and SparseDrive entries carry no token: entry ``i`` belongs to the ``i``-th info of the evaluated
info file in timestamp order (mmdet3d's ``NuScenesDataset.load_annotations``, which all three keep; they test
with ``load_interval = 1``). UniAD's entries are keyed by token. Every plan, like each repository's GT, is the
path of the LiDAR origin (the converters take the LiDAR sensor's global pose; UniAD's
``trajectory_api.get_sdc_planning_label`` puts its pseudo ego box there): score UniAD against
``NuScenesLoader(reference="lidar")``, which ``vatools score --format uniad`` selects unless told otherwise.
The rear axle's path differs from it by the lever arm of the mount (~0.94 m ahead), about 0.1 m at a 6 degree
heading change.

The pickle goes through the restricted unpickler: torch tensors are rebuilt from their storages with
``torch.load(weights_only=True, map_location="cpu")`` (CUDA tensors included); mmdet3d's box classes become
stand-ins; any other global is refused by name.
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

FORMATS = ("vad", "genad", "sparsedrive", "uniad")
#: formats whose entries follow the info file's timestamp order (the others carry their tokens)
INFO_ORDERED = ("vad", "genad", "sparsedrive")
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
            return lambda data: torch.load(io.BytesIO(data), weights_only=True, map_location="cpu")
        return super().find_class(module, name)


def _load(path: Path):
    try:
        import torch  # noqa: F401  (tensors are rebuilt with torch)
    except ImportError:
        raise DatasetError("reading a results.pkl needs torch (pip install 'vatools[torch]')",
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


def _ego_poses(plan: np.ndarray, lidar_yaw: float) -> np.ndarray:
    """``(T, 3)`` ego-axes poses of a cumulated LiDAR-frame plan ``(T, 2)``, headings from the waypoints."""
    xy = rotate_points(plan, lidar_yaw)
    return np.concatenate([xy, headings(xy)[:, None]], 1)


def _vad_plan(entry: dict, i: int, path: Path, token: str) -> np.ndarray:
    bbox = entry.get("pts_bbox")
    if not isinstance(bbox, dict) or "ego_fut_preds" not in bbox or "ego_fut_cmd" not in bbox:
        raise DatasetError(f"entry {i} has no pts_bbox.ego_fut_preds / ego_fut_cmd", path=str(path), token=token,
                           field="pts_bbox")
    preds = np.asarray(bbox["ego_fut_preds"], np.float64)
    cmd = np.asarray(bbox["ego_fut_cmd"], np.float64).reshape(-1)
    if preds.ndim != 3 or preds.shape[-1] != 2 or len(cmd) != preds.shape[0] or not cmd.any():
        raise DatasetError(f"entry {i}: ego_fut_preds {preds.shape} and ego_fut_cmd {cmd.shape} do not match",
                           path=str(path), token=token, field="ego_fut_preds")
    return np.cumsum(preds[int(np.flatnonzero(cmd)[0])], axis=0)       # VAD: the first set command


def _sparsedrive_plan(entry: dict, i: int, path: Path, token: str) -> np.ndarray:
    bbox = entry.get("img_bbox")
    if not isinstance(bbox, dict) or "final_planning" not in bbox:
        raise DatasetError(f"entry {i} has no img_bbox.final_planning", path=str(path), token=token,
                           field="img_bbox")
    plan = np.asarray(bbox["final_planning"], np.float64)
    if plan.ndim != 2 or plan.shape[-1] != 2:
        raise DatasetError(f"entry {i}: final_planning has shape {plan.shape}, expected (T, 2)", path=str(path),
                           token=token, field="final_planning")
    return plan


_PLAN_OF = {"vad": _vad_plan, "genad": _vad_plan, "sparsedrive": _sparsedrive_plan}


def read_info_ordered_results(path, infos_path, fmt: str = "vad") -> dict[str, np.ndarray]:
    """``{token: (T, 3) poses}`` of a VAD / GenAD / SparseDrive ``results.pkl`` against its info file.

    Raises:
        DatasetError: naming the file (and the entry) for a count that does not match the infos, an entry
            without the format's plan keys, or a refused global.
    """
    path = Path(path)
    results = _load(path)
    if not isinstance(results, list):
        raise DatasetError(f"a {fmt} results file is a list of per-sample dicts, got {type(results).__name__}",
                           path=str(path))
    layout, infos = read_infos(infos_path)
    if layout != "planning":
        raise DatasetError(f"{fmt} results need the temporal info file they were computed on", path=str(infos_path))
    infos = sorted(infos, key=lambda e: e["timestamp"])             # mmdet3d's NuScenesDataset order
    if len(results) != len(infos):
        raise DatasetError(f"{len(results)} results for {len(infos)} infos: results must cover the info file in "
                           "order (load_interval 1)", path=str(path))
    plan_of = _PLAN_OF[fmt]
    out: dict[str, np.ndarray] = {}
    for i, (entry, info) in enumerate(zip(results, infos, strict=True)):
        token = str(info["token"])
        if not isinstance(entry, dict):
            raise DatasetError(f"entry {i} is a {type(entry).__name__}, not a dict", path=str(path), token=token)
        out[token] = _ego_poses(plan_of(entry, i, path, token), float(yaw_from_quaternion(info["lidar2ego_rotation"])))
    return out


def read_vad_results(path, infos_path) -> dict[str, np.ndarray]:
    """``{token: (6, 3) poses}`` of a VAD ``results.pkl`` against the info file it was computed on."""
    return read_info_ordered_results(path, infos_path, "vad")


def read_uniad_results(path, lidar_yaw) -> dict[str, np.ndarray]:
    """``{token: (T, 3) poses}`` of a UniAD ``results.pkl``; ``lidar_yaw(token)`` gives the LiDAR-to-ego yaw.

    Raises:
        DatasetError: naming the file, entry and token for a missing ``bbox_results`` list, an entry without
            ``token`` / ``planning_traj``, a duplicate token, or a refused global.
    """
    path = Path(path)
    results = _load(path)
    entries = results.get("bbox_results") if isinstance(results, dict) else None
    if not isinstance(entries, list):
        raise DatasetError("a UniAD results file is a dict with a 'bbox_results' list (apis/test.py), got "
                           f"{type(results).__name__}", path=str(path), field="bbox_results")
    out: dict[str, np.ndarray] = {}
    for i, entry in enumerate(entries):
        token = entry.get("token") if isinstance(entry, dict) else None
        if not isinstance(token, str) or "planning_traj" not in entry:
            raise DatasetError(f"entry {i} has no token / planning_traj (a model run without the planning head?)",
                               path=str(path), token=token if isinstance(token, str) else None,
                               field="planning_traj")
        if token in out:
            raise DatasetError(f"entry {i} repeats a token", path=str(path), token=token)
        plan = np.asarray(entry["planning_traj"], np.float64)
        if plan.ndim == 3 and plan.shape[0] == 1:
            plan = plan[0]
        if plan.ndim != 2 or plan.shape[-1] < 2:
            raise DatasetError(f"entry {i}: planning_traj has shape {plan.shape}, expected (1, T, 2)",
                               path=str(path), token=token, field="planning_traj")
        out[token] = _ego_poses(plan[:, :2], lidar_yaw(token))
    return out


def read_results(path, fmt: str, *, infos_path=None, lidar_yaw=None) -> dict[str, np.ndarray]:
    """``{token: poses}`` of a result file in format ``fmt`` (:data:`FORMATS`).

    VAD, GenAD and SparseDrive need ``infos_path`` (the info file the results were computed on); UniAD needs
    ``lidar_yaw(token)`` (e.g. :meth:`NuScenesLoader.lidar_to_ego_yaw`).
    """
    if fmt not in FORMATS:
        raise DatasetError(f"unknown results format {fmt!r}; expected one of {FORMATS}", path=str(path))
    if fmt == "uniad":
        return read_uniad_results(path, lidar_yaw)
    return read_info_ordered_results(path, infos_path, fmt)

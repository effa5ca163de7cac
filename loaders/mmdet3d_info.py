"""mmdet3d-style nuScenes info pickles, read without mmcv or mmdet3d: the GT the planning repositories score.

Two layouts, told apart by their keys:

* **Temporal planning infos** (VAD's ``vad_nuscenes_converter.py``; SparseDrive's infos carry the same
  ``gt_ego_fut_*`` fields; UniAD's do not, it computes its planning GT from the nuScenes tables when loading):
  ``{"infos": [info, ...], "metadata": {"version": ...}}``, one ``info`` per keyframe with
  ``token``, ``scene_token``, ``timestamp`` (µs), ``can_bus`` (18: position, orientation, then acceleration
  [7:10], rotation rate [10:13] and velocity [13:16] in the ego frame), ``lidar2ego_rotation`` (w, x, y, z),
  ``gt_ego_fut_trajs (6, 2)`` per-step offsets of the LiDAR origin in the current LiDAR frame (x right,
  y forward), ``gt_ego_fut_masks (6,)``, ``gt_ego_fut_cmd`` one-hot (right, left, straight) derived from that
  future, and the agents: ``gt_boxes (N, 7+)`` (LiDAR x, y, z, w, l, h and ``-yaw - pi/2``), ``gt_names``,
  ``gt_agent_fut_trajs (N, 12)`` per-step offsets, ``gt_agent_fut_masks (N, 6)``, ``gt_agent_fut_yaw (N, 6)``
  per-step yaw changes.
* **Detection infos** (mmdet3d v1.x: ``{"metainfo", "data_list"}``), read by :func:`read_infos` for their
  tokens, timestamps and poses; they hold no ego future, so :class:`PlanningInfoLoader` refuses them.

Frames: a :class:`~vatools.schema.Sample` keeps the repository's geometry exactly, rotated into vatools' axes
(x forward, y left) by the LiDAR-to-ego yaw: the trajectory is the LiDAR origin's path relative to where it is
now (``cumsum`` of the offsets), the agents' boxes are relative to it too. L2 is therefore the repositories'
own; the ego box of a planning preset sits where the preset puts it relative to these points. Headings come
from the steps (waypoint deltas; 0 for a step under 1 cm). The command is the repository's, derived from the
GT future, so it is marked privileged.
"""

from __future__ import annotations

import pickle
from pathlib import Path

import numpy as np

from vatools.errors import DatasetError
from vatools.frames import rotate_points, yaw_from_quaternion
from vatools.schema import AgentBoxes, Sample

from .base import SampleIndex
from .common import load_pickle

#: VAD / mmdet3d short class names -> the nuScenes categories vatools' presets filter on
CLASS_CATEGORY = {"car": "vehicle.car", "truck": "vehicle.truck", "construction_vehicle": "vehicle.construction",
                  "bus": "vehicle.bus.rigid", "trailer": "vehicle.trailer", "barrier": "movable_object.barrier",
                  "motorcycle": "vehicle.motorcycle", "bicycle": "vehicle.bicycle",
                  "pedestrian": "human.pedestrian.adult", "traffic_cone": "movable_object.trafficcone"}
COMMANDS = ("right", "left", "straight")
PLANNING_KEYS = ("token", "timestamp", "gt_ego_fut_trajs", "gt_ego_fut_masks")
DT_S = 0.5


def read_infos(path) -> tuple[str, list[dict]]:
    """``(layout, records)`` of an info pickle: ``"planning"`` (``infos``) or ``"detection"`` (``data_list``).

    Raises:
        DatasetError: naming the file: unreadable, a global outside numpy's (named), or another layout.
    """
    path = Path(path)
    if not path.is_file():
        raise DatasetError("info file not found", path=str(path))
    try:
        data = load_pickle(path)
    except pickle.UnpicklingError as exc:
        raise DatasetError(str(exc), path=str(path)) from None
    except (EOFError, ValueError, TypeError, AttributeError, IndexError, KeyError) as exc:
        raise DatasetError(f"not a readable pickle ({type(exc).__name__}: {exc})"[:300], path=str(path)) from None
    if isinstance(data, dict) and isinstance(data.get("infos"), list):
        return "planning", data["infos"]
    if isinstance(data, dict) and isinstance(data.get("data_list"), list):
        return "detection", data["data_list"]
    if isinstance(data, list) and all(isinstance(r, dict) for r in data):
        return "planning", data
    raise DatasetError("not an mmdet3d info pickle: expected a dict with 'infos' or 'data_list'", path=str(path))


def _field(info: dict, key: str, path: str, token: str, shape=None) -> np.ndarray:
    if key not in info:
        raise DatasetError(f"info lacks {key!r}", path=path, token=token, field=key)
    value = np.asarray(info[key], np.float64)
    if shape is not None and (value.ndim != len(shape) or any(s not in (None, d) for s, d in
                                                              zip(shape, value.shape, strict=True))):
        raise DatasetError(f"{key} has shape {value.shape}, expected {shape}", path=path, token=token, field=key)
    if not np.isfinite(value).all():
        raise DatasetError(f"{key} is not finite", path=path, token=token, field=key)
    return value


def headings(xy: np.ndarray) -> np.ndarray:
    """Heading of each waypoint from the step that reaches it (0 for steps under 1 cm)."""
    steps = np.diff(np.concatenate([np.zeros((1, 2)), xy]), axis=0)
    yaw = np.arctan2(steps[:, 1], steps[:, 0])
    return np.where(np.hypot(steps[:, 0], steps[:, 1]) < 0.01, 0.0, yaw)


def planning_sample(info: dict, path: str, dataset: str = "nuscenes_infos") -> Sample:
    """The :class:`Sample` of one temporal planning info (see the module docstring)."""
    token = str(info.get("token", ""))
    if not token:
        raise DatasetError("info has no token", path=path, field="token")
    fut = _field(info, "gt_ego_fut_trajs", path, token, (None, 2))
    mask = _field(info, "gt_ego_fut_masks", path, token, (len(fut),)) > 0.5
    theta = float(yaw_from_quaternion(_field(info, "lidar2ego_rotation", path, token, (4,))))
    xy = rotate_points(np.cumsum(fut, axis=0), theta)
    can = _field(info, "can_bus", path, token, (18,)) if "can_bus" in info else np.zeros(18)
    cmd = np.asarray(info.get("gt_ego_fut_cmd", np.zeros(3)), np.float64)
    command = COMMANDS[int(np.argmax(cmd))] if cmd.shape == (3,) and cmd.any() else None
    return Sample(token=token, dataset=dataset, scene=str(info.get("scene_token", "")),
                  timestamp_us=int(info.get("timestamp", 0)),
                  trajectory=np.concatenate([xy, headings(xy)[:, None]], 1), trajectory_valid=mask,
                  trajectory_dt_s=DT_S, ego_velocity=can[13:15], ego_acceleration=can[7:9], command=command,
                  command_privileged=command is not None, agents=_agents(info, theta, path, token, len(fut)),
                  meta={"frame": "lidar origin, ego axes", "info_file": path, "lidar2ego_yaw": theta})


def _agents(info: dict, theta: float, path: str, token: str, steps: int) -> AgentBoxes:
    boxes = _field(info, "gt_boxes", path, token, (None, None)) if len(info.get("gt_boxes", [])) else np.zeros((0, 7))
    n = len(boxes)
    names = [str(v) for v in info.get("gt_names", [])]
    if len(names) != n:
        raise DatasetError(f"gt_names has {len(names)} entries for {n} boxes", path=path, token=token,
                           field="gt_names")
    offsets = (_field(info, "gt_agent_fut_trajs", path, token, (n, 2 * steps)).reshape(n, steps, 2)
               if n else np.zeros((0, steps, 2)))
    masks = _field(info, "gt_agent_fut_masks", path, token, (n, steps)) > 0.5 if n else np.zeros((0, steps), bool)
    dyaw = _field(info, "gt_agent_fut_yaw", path, token, (n, steps)) if n and "gt_agent_fut_yaw" in info \
        else np.zeros((n, steps))
    yaw_now = -(boxes[:, 6] + np.pi / 2) if n else np.zeros(0)              # the box heading in the LiDAR frame
    centre = np.concatenate([boxes[None, :, :2], boxes[None, :, :2] + np.cumsum(offsets, 1).transpose(1, 0, 2)])
    yaw = np.concatenate([yaw_now[None], yaw_now[None] + np.cumsum(dyaw, 1).T]) + theta
    size = np.broadcast_to(np.stack([boxes[:, 4], boxes[:, 3]], -1) if n else np.zeros((0, 2)), (steps + 1, n, 2))
    valid = np.concatenate([np.ones((1, n), bool), masks.T])
    category = np.array([CLASS_CATEGORY.get(c, c) for c in names], dtype=object)
    return AgentBoxes(centers=rotate_points(centre, theta), size=np.array(size), yaw=yaw, valid=valid,
                      category=category, track_id=np.array([str(i) for i in range(n)], dtype=object), token=token)


class PlanningInfoLoader(SampleIndex):
    """Samples of a temporal planning info pickle (VAD / SparseDrive), keyed by sample token.

    Args:
        root: the info pickle (e.g. ``vad_nuscenes_infos_temporal_val.pkl``), or the folder holding
            ``*_infos_temporal_<split>.pkl``.
        split: with a folder, which file (``val``, ``train``).
    """

    name = "nuscenes_infos"

    def __init__(self, root, split: str | None = None, on_error: str = "raise"):
        self.root = Path(root)
        self.split = split
        self.on_error = on_error
        self.path = self.root
        if self.root.is_dir():
            found = sorted(self.root.glob(f"*infos_temporal_{split}.pkl" if split else "*infos_temporal_*.pkl"))
            if len(found) != 1:
                raise DatasetError(f"expected one *infos_temporal_{split or '*'}.pkl, found {[f.name for f in found]}",
                                   path=str(self.root))
            self.path = found[0]
        layout, records = read_infos(self.path)
        if layout != "planning":
            raise DatasetError("a detection info file (mmdet3d data_list) has no ego future: planning needs the "
                               "temporal infos with gt_ego_fut_trajs (VAD/UniAD/SparseDrive converters)",
                               path=str(self.path), field="gt_ego_fut_trajs")
        missing = next((k for r in records for k in PLANNING_KEYS if k not in r), None)
        if missing is not None:
            raise DatasetError(f"an info lacks {missing!r}: not a temporal planning info file", path=str(self.path),
                               field=missing)
        self._records = {str(r["token"]): r for r in records}
        if len(self._records) != len(records):
            raise DatasetError("duplicate sample tokens", path=str(self.path), field="token")

    def _all_tokens(self) -> list[str]:
        return list(self._records)

    def _load(self, token: str) -> Sample:
        return planning_sample(self._records[token], str(self.path), self.name)

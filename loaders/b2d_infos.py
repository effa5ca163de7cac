"""``B2DInfoLoader``: Bench2DriveZoo's ``b2d_infos_<split>.pkl`` as Samples with the GT its test scripts use.

The info file (``mmcv/datasets/prepare_B2D.py``, Thinklab-SJTU/Bench2DriveZoo) is a pickled list of frame
dicts, 10 Hz, clip after clip: ``folder``, ``frame_idx``, ``command_near`` (CARLA RoadOption), ``ego_vel``
(speed, 0, 0), ``ego_accel``, ``sensors`` (``LIDAR_TOP.world2lidar`` and ``lidar2ego`` 4x4, each camera's
``data_path``), and the boxes kept by the converter: ``gt_ids``, ``gt_boxes (N, 9)`` (LiDAR-frame centre,
size (w, l, h), SECOND yaw, velocity), ``gt_names`` (CARLA type ids), ``num_points``, ``npc2world (N, 4, 4)``.

GT, as ``B2D_vad_dataset.get_ego_trajs`` / ``get_box_attr_labels`` compute it (``sample_interval`` 5 = 0.5 s,
``future_frames`` 6):

* Step k of the anchor at list index i is the info at list index ``i + 5k`` while it is in the same folder
  (the repository steps through the list, so a frame the converter dropped, one without boxes, shifts the
  later steps: ``meta["frame_gap"]`` says when a step is not 5 frames on).
* The trajectory is the LiDAR origin's path, ``(world2lidar_now @ inv(world2lidar_k))[:2, 3]``, rotated into
  vatools' axes by the LiDAR-to-ego yaw of ``lidar2ego``; headings are the relative yaws of those matrices.
* Agents: the boxes of the anchor frame with ``num_points != 0`` (``get_ann_info``'s filter), followed
  through the future frames by ``gt_ids``, their positions in the anchor's frame. ``tracks="attr_labels"``
  (default) builds them as the repository's ``attr_labels`` do and the UNIVERSE release's
  ``b2d_planning_metrics.py`` reads them: the current box plus the cumulated per-step offsets of its
  ``npc2world`` track, where a step the id is missing from has track (0, 0) and a zeroed offset, so the
  offset after a gap is the absolute position and the box reappears displaced (a *phantom*;
  ``meta["phantom_steps"]`` counts them). ``tracks="ids"`` places every step at the track itself.
  Categories from the CARLA type id: ``walker.*`` pedestrians, the three bicycle models bicycles,
  motorbikes, trucks/buses/vans by model, other ``vehicle.*`` and parked-car meshes cars,
  ``static.prop.*`` cones and warnings traffic cones; traffic signs and lights (``traffic.*``) are not
  obstacles and are left out (counted in ``meta["signs_left_out"]``).
* Command: ``command_near`` (route based, not privileged); ego velocity ``(speed, 0)``.

Tokens are ``<clip>/<frame:05d>`` (the clip is the folder's last part), as :class:`Bench2DriveLoader`'s.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from vatools.errors import DatasetError
from vatools.frames import rotate_points
from vatools.schema import AgentBoxes, Sample

from .base import ON_ERROR, SampleIndex
from .bench2drive import ROAD_OPTION
from .common import choice
from .mmdet3d_info import read_infos

TRACKS = ("attr_labels", "ids")
KEYS = ("folder", "frame_idx", "sensors", "gt_ids", "gt_boxes", "gt_names", "npc2world")
_BICYCLES = ("vehicle.bh.crossbike", "vehicle.diamondback.century", "vehicle.gazelle.omafiets")
_MOTORBIKES = ("vehicle.harley-davidson", "vehicle.kawasaki", "vehicle.vespa", "vehicle.yamaha")
_TRUCKS = ("vehicle.carlamotors", "vehicle.tesla.cybertruck", "vehicle.mercedes.sprinter", "vehicle.ford.ambulance",
           "vehicle.volkswagen.t2", "vehicle.mitsubishi.fusorosa", "/Game/Carla/Static/Car/4Wheeled/ParkedVehicles/"
           "VolkswagenT2")


def b2d_category(type_id: str) -> str | None:
    """The nuScenes category of a CARLA type id (None: a sign or light, not an obstacle)."""
    t = type_id.lower()
    if t.startswith("walker."):
        return "human.pedestrian.adult"
    if t.startswith(_BICYCLES):
        return "vehicle.bicycle"
    if t.startswith(_MOTORBIKES):
        return "vehicle.motorcycle"
    if t.startswith(tuple(p.lower() for p in _TRUCKS)):
        return "vehicle.truck"
    if t.startswith(("vehicle.", "/game/carla/static/car/")):
        return "vehicle.car"
    if t.startswith("traffic."):
        return None
    if t.startswith("static.prop."):
        return "movable_object.trafficcone"
    return "movable_object.barrier"


def _matrix(value, path: str, token: str, field: str) -> np.ndarray:
    m = np.asarray(value, np.float64)
    if m.shape != (4, 4) or not np.isfinite(m).all():
        raise DatasetError(f"{field} is not a finite 4x4 matrix (shape {m.shape})", path=path, token=token,
                           field=field)
    return m


def _yaw(m: np.ndarray) -> float:
    return math.atan2(m[1, 0], m[0, 0])


class B2DInfoLoader(SampleIndex):
    """Samples of a Bench2DriveZoo info pickle (see the module docstring).

    Args:
        root: ``b2d_infos_<split>.pkl`` or the folder holding it.
        split: with a folder, which file (``val``, ``train``).
        sample_interval: frames per step (5 = 0.5 s at 10 Hz).
        future_frames: GT steps (6 = 3 s).
        anchor_stride: keep the anchors whose ``frame_idx`` is a multiple of it (1 = every frame, as the
            repository's test loop).
        data_root: the Bench2Drive data root; when given, each sample lists its CAM_FRONT history frames.
        history: history frames with ``data_root`` (including the anchor's), ``sample_interval`` apart.
        tracks: ``"attr_labels"`` (the repository's agent futures, phantoms included) or ``"ids"``.
    """

    name = "b2d_infos"

    def __init__(self, root, split: str | None = None, sample_interval: int = 5, future_frames: int = 6,
                 anchor_stride: int = 1, data_root=None, history: int = 4, tracks: str = "attr_labels",
                 on_error: str = "raise"):
        choice("on_error", on_error, ON_ERROR)
        choice("tracks", tracks, TRACKS)
        self.tracks = tracks
        self.on_error = on_error
        self.interval, self.horizon, self.stride = int(sample_interval), int(future_frames), int(anchor_stride)
        self.history = int(history)
        self.data_root = None if data_root is None else Path(data_root)
        root = Path(root)
        self.path = root
        if root.is_dir():
            found = sorted(root.glob(f"b2d_infos_{split}.pkl" if split else "b2d_infos_*.pkl"))
            if len(found) != 1:
                raise DatasetError(f"expected one b2d_infos_{split or '*'}.pkl, found {[f.name for f in found]}",
                                   path=str(root))
            self.path = found[0]
        _, records = read_infos(self.path)
        self._records = records
        self._tokens: dict[str, int] = {}
        for i, r in enumerate(records):
            missing = next((k for k in KEYS if k not in r), None)
            if missing is not None:
                raise DatasetError(f"frame {i} lacks {missing!r}: not a Bench2DriveZoo info file", path=str(self.path),
                                   field=missing)
            token = f"{Path(str(r['folder'])).name}/{int(r['frame_idx']):05d}"
            if token in self._tokens:
                raise DatasetError("duplicate frame", path=str(self.path), token=token, field="frame_idx")
            self._tokens[token] = i

    def _all_tokens(self) -> list[str]:
        return [t for t, i in self._tokens.items() if int(self._records[i]["frame_idx"]) % self.stride == 0]

    def _adjacent(self, i: int, k: int) -> dict | None:
        """The info ``k`` steps from list index ``i`` within its folder (negative = the past), else None."""
        j = i + k * self.interval
        if j < 0 or j >= len(self._records) or self._records[j]["folder"] != self._records[i]["folder"]:
            return None
        return self._records[j]

    def _load(self, token: str) -> Sample:
        i = self._tokens[token]
        info, path = self._records[i], str(self.path)
        lidar = info["sensors"].get("LIDAR_TOP") if isinstance(info["sensors"], dict) else None
        if not isinstance(lidar, dict) or "world2lidar" not in lidar or "lidar2ego" not in lidar:
            raise DatasetError("sensors.LIDAR_TOP needs world2lidar and lidar2ego", path=path, token=token,
                               field="sensors.LIDAR_TOP")
        w2l = _matrix(lidar["world2lidar"], path, token, "sensors.LIDAR_TOP.world2lidar")
        theta = _yaw(_matrix(lidar["lidar2ego"], path, token, "sensors.LIDAR_TOP.lidar2ego"))
        T = self.horizon
        traj, valid = np.zeros((T, 3)), np.zeros(T, bool)
        futures: list[dict | None] = []
        gap = False
        for k in range(1, T + 1):
            adj = self._adjacent(i, k)
            if adj is None:
                break
            futures.append(adj)
            rel = w2l @ np.linalg.inv(_matrix(adj["sensors"]["LIDAR_TOP"]["world2lidar"], path, token,
                                              f"step {k}: world2lidar"))
            traj[k - 1] = [*rotate_points(rel[:2, 3], theta), _yaw(rel)]
            valid[k - 1] = True
            gap |= int(adj["frame_idx"]) - int(info["frame_idx"]) != k * self.interval
        n = int(valid.sum())
        if 0 < n < T:
            traj[n:] = traj[n - 1]
        agents, signs, phantoms = self._agents(info, futures, w2l, theta, path, token)
        cmd = info.get("command_near")
        command = ROAD_OPTION.get(int(cmd) if cmd is not None else -1, "straight")
        vel = np.asarray(info.get("ego_vel", np.zeros(3)), np.float64).reshape(-1)
        acc = np.asarray(info.get("ego_accel", np.zeros(3)), np.float64).reshape(-1)
        frames, hist_valid = self._history(i, token)
        return Sample(token=token, dataset=self.name, scene=Path(str(info["folder"])).name,
                      timestamp_us=int(info["frame_idx"]) * 100_000, trajectory=traj, trajectory_valid=valid,
                      trajectory_dt_s=self.interval / 10, ego_velocity=vel[:2], ego_acceleration=acc[:2],
                      history_frames=frames, history_valid=hist_valid, frame_dt_s=self.interval / 10,
                      command=command, agents=agents,
                      meta={"frame": "lidar origin, ego axes", "info_file": path, "lidar2ego_yaw": theta,
                            "frame_gap": bool(gap), "signs_left_out": signs, "phantom_steps": phantoms,
                            "town": info.get("town_name")})

    def _history(self, i: int, token: str) -> tuple[tuple, np.ndarray | None]:
        if self.data_root is None:
            return (), None
        frames, valid = [], []
        past = [self._adjacent(i, k) for k in range(-(self.history - 1), 1)]   # oldest first; the anchor exists
        earliest = next(p for p in past if p is not None)
        for adj in past:
            valid.append(adj is not None)
            cam = (adj if adj is not None else earliest)["sensors"].get("CAM_FRONT", {})   # padded at clip starts
            if "data_path" not in cam:
                raise DatasetError("no sensors.CAM_FRONT.data_path", path=str(self.path), token=token,
                                   field="sensors.CAM_FRONT")
            frames.append(str(self.data_root / cam["data_path"]))
        return tuple(frames), np.array(valid)

    def _agents(self, info: dict, futures: list, w2l: np.ndarray, theta: float, path: str,
                token: str) -> tuple[AgentBoxes, int, int]:
        boxes = np.asarray(info["gt_boxes"], np.float64).reshape(len(info["gt_ids"]), -1)
        ids = [int(v) for v in np.asarray(info["gt_ids"]).reshape(-1)]
        names = [str(v) for v in np.asarray(info["gt_names"]).reshape(-1)]
        n2w = np.asarray(info["npc2world"], np.float64).reshape(len(ids), 4, 4)
        points = np.asarray(info.get("num_points", np.ones(len(ids))), np.float64).reshape(-1)
        if not len(names) == len(boxes) == len(points) == len(ids):
            raise DatasetError(f"gt_ids / gt_boxes / gt_names / num_points disagree in length ({len(ids)}, "
                               f"{len(boxes)}, {len(names)}, {len(points)})", path=path, token=token, field="gt_boxes")
        cats = [b2d_category(c) for c in names]
        keep = [j for j in range(len(ids)) if points[j] != 0 and cats[j] is not None]
        signs = sum(1 for j in range(len(ids)) if points[j] != 0 and cats[j] is None)
        A = len(keep)
        steps = self.horizon + 1
        centres, yaws = np.zeros((steps, A, 2)), np.zeros((steps, A))
        valid = np.zeros((steps, A), bool)
        track0 = np.array([(w2l @ n2w[j])[:2, 3] for j in keep]).reshape(A, 2)
        yaw0 = np.array([_yaw(w2l @ n2w[j]) for j in keep])
        now_yaw = -boxes[keep, 6] - np.pi / 2 if A else np.zeros(0)        # SECOND yaw -> LiDAR-frame heading
        centres[0], yaws[0], valid[0] = boxes[keep, :2] if A else np.zeros((0, 2)), now_yaw, True
        track = np.zeros((steps, A, 2))                    # the repository's future_track: (0, 0) where missing
        track[0] = track0
        for k, adj in enumerate(futures, start=1):
            where = {int(v): m for m, v in enumerate(np.asarray(adj["gt_ids"]).reshape(-1))}
            adj_n2w = np.asarray(adj["npc2world"], np.float64).reshape(-1, 4, 4)
            for a, j in enumerate(keep):
                m = where.get(ids[j])
                if m is None:
                    continue
                rel = w2l @ adj_n2w[m]
                track[k, a] = rel[:2, 3]
                yaws[k, a] = now_yaw[a] + math.remainder(_yaw(rel) - yaw0[a], 2 * math.pi)
                valid[k, a] = True
        if self.tracks == "ids":
            centres[1:] = centres[:1] + track[1:] - track0[None]
        else:                                              # cumsum of offsets zeroed where the step is missing
            offsets = np.diff(track, axis=0)
            offsets[~valid[1:]] = 0.0
            centres[1:] = centres[:1] + np.cumsum(offsets, axis=0)
        gaps = np.cumsum(~valid, axis=0) > 0              # a step after a missing one
        phantoms = int((valid & gaps).sum()) if self.tracks == "attr_labels" else 0
        size = np.broadcast_to(np.stack([boxes[keep, 4], boxes[keep, 3]], -1) if A else np.zeros((0, 2)),
                               (steps, A, 2))
        return AgentBoxes(centers=rotate_points(centres, theta), size=np.array(size), yaw=yaws + theta, valid=valid,
                          category=np.array([cats[j] for j in keep], dtype=object),
                          track_id=np.array([str(ids[j]) for j in keep], dtype=object), token=token), signs, phantoms

"""``NuScenesLoader``: samples of any nuScenes-schema release read straight from its 13 JSON tables.

No nuscenes-devkit: the loader builds its own reverse index (token -> row, ``sample_data`` channel through
calibrated_sensor -> sensor, keyframe ``sample_data`` per sample and channel, annotations per sample). Lyft
L5's release in this schema is tolerated: float timestamps (rounded to µs) and ``prev``/``next`` links to rows
that are absent (treated as the end of the chain).

Conventions (as UniAD/VAD, but in the ego frame rather than the LiDAR frame):

* Anchors are keyframes (``sample`` rows) of the selected scenes, in chain order.
* The ego pose of a keyframe is the ``ego_pose`` of its LIDAR_TOP keyframe ``sample_data`` (CAM_FRONT's when a
  release has no LIDAR_TOP); the nuScenes ego frame is the rear-axle frame, x forward, y left, z up.
* ``reference="lidar"`` moves every pose to the LIDAR_TOP origin (ego axes kept): the point whose path the
  planning repositories' GT follows.
* **Yaw-only flat frame**: poses are (x, y, yaw) with yaw = ``atan2(2(wz + xy), 1 - 2(y² + z²))`` (the devkit's
  ``quaternion_yaw``); roll and pitch are dropped. Trajectory, history poses and agent boxes are expressed in
  the flat ego frame of the anchor.
* The GT trajectory is the next ``horizon`` keyframes; steps past the scene end, or after a keyframe gap (a
  timestamp off the 0.5 s grid by more than ``gap_tolerance_s``), are invalid and repeat the last valid pose.
  ``trajectory_timestamps_us`` keeps the keyframes' real times (timestamp-based protocols read them).
* Ego velocity: centred difference of the neighbouring keyframes' positions divided by their timestamp
  difference (one-sided at scene ends), rotated into the anchor's flat ego frame.
* Agents: every annotation of the anchor and future keyframes, box centre and yaw in the anchor frame, size
  ``[w, l, h]`` -> (length, width); track id = instance token, category = the ``category`` name (Lyft's
  class names are mapped to nuScenes categories, :data:`LYFT_CATEGORIES`).
* Command: None (nuScenes has no route). ``command="gt_future"`` sets UniAD/VAD's command derived from the GT
  endpoint (lateral ±2 m), which leaks the answer: the sample's ``meta["command_privileged"]`` says so.
* Frames: CAM_FRONT keyframe images (paths, loaded lazily), ``history`` of them ending at the anchor (padded
  with the earliest available and flagged invalid at scene starts).
"""

from __future__ import annotations

import json
import math
import os
from collections import defaultdict
from functools import cached_property
from importlib import resources
from pathlib import Path
from typing import Any

import numpy as np

from vatools.errors import ConfigError, DatasetError
from vatools.frames import global_to_ego_poses, rotate_points
from vatools.schema import AgentBoxes, Camera, Sample

from .base import ON_ERROR, LoadFailure, SampleIndex
from .common import choice, command_from_future, numbers, on_grid, quaternion, transform, yaw_zyx

TABLES = ("attribute", "calibrated_sensor", "category", "ego_pose", "instance", "log", "map", "sample",
          "sample_annotation", "sample_data", "scene", "sensor", "visibility")
REQUIRED = ("calibrated_sensor", "category", "ego_pose", "instance", "sample", "sample_annotation", "sample_data",
            "scene", "sensor")
CAMERA = "CAM_FRONT"
POSE_CHANNELS = ("LIDAR_TOP", CAMERA)
REFERENCES = ("rear_axle", "lidar")
KEYFRAME_DT_S = 0.5
#: Lyft L5's class names (same schema, other names) -> nuScenes categories; nuScenes names pass unchanged
LYFT_CATEGORIES = {"car": "vehicle.car", "truck": "vehicle.truck", "bus": "vehicle.bus.rigid",
                   "other_vehicle": "vehicle.construction", "emergency_vehicle": "vehicle.emergency.police",
                   "motorcycle": "vehicle.motorcycle", "bicycle": "vehicle.bicycle",
                   "pedestrian": "human.pedestrian.adult", "animal": "animal"}


def _split_table() -> dict[str, set[str]]:
    data = json.loads(resources.files("vatools.loaders").joinpath("data", "nuscenes_splits.json").read_text())
    out = {}
    for name, spec in data.items():
        if name == "source":
            continue
        numbers: list[int] = []
        for part in spec.split(","):
            a, _, b = part.partition("-")
            numbers += range(int(a), int(b or a) + 1)
        out[name] = {f"scene-{n:04d}" for n in numbers}
    return out


#: the devkit's scene-name splits (``nuscenes/utils/splits.py``)
SPLITS = ("train", "val", "test", "mini_train", "mini_val")


class _PoseCache(dict):
    """Keyframe poses read on first access: a bad ego-pose record fails its own samples, not the loader."""

    def __init__(self, loader):
        super().__init__()
        self._loader = loader

    def __missing__(self, tok: str):
        value = self[tok] = self._loader._flat_pose(tok)
        return value


class NuScenesLoader(SampleIndex):
    """Keyframe samples of a nuScenes-schema dataset.

    Args:
        root: the dataroot (holding ``<version>/*.json`` and the ``samples/`` image folders).
        version: the table folder, e.g. ``"v1.0-mini"``, ``"v1.0-trainval"``, ``"v1.01-train"`` (Lyft).
        split: a devkit split name (:data:`SPLITS`), a sequence of scene names, or None for every scene.
        history: history CAM_FRONT frames including the anchor's (4 = 1.5 s).
        horizon: future keyframes (8 = 4 s).
        command: None or ``"gt_future"`` (privileged, see the module docstring).
        on_error: ``"raise"`` or ``"skip"`` for missing image files.
        verify: ``"exists"`` (check every frame file when a sample is loaded) or ``"none"``.
        gap_tolerance_s: how far a keyframe may sit off the 0.5 s grid before it counts as a gap.
        pose_channel: the keyframe ``sample_data`` whose ``ego_pose`` is the ego pose; None = LIDAR_TOP, else
            CAM_FRONT. ``"CAM_FRONT"`` reproduces the UNIVERSE release's nuScenes metric, which anchors there.
        reference: the point whose path is the trajectory and the origin of every box: ``"rear_axle"`` (the
            nuScenes ego frame) or ``"lidar"`` (the LIDAR_TOP origin, in ego axes: the GT of UniAD's, VAD's and
            SparseDrive's planning, whose converters take the LiDAR sensor's global pose).
    """

    name = "nuscenes"
    splits = SPLITS

    def __init__(self, root, version: str = "v1.0-mini", split=None, history: int = 4, horizon: int = 8,
                 command: str | None = None, on_error: str = "raise", verify: str = "exists",
                 gap_tolerance_s: float = 0.15, pose_channel: str | None = None, reference: str = "rear_axle"):
        choice("on_error", on_error, ON_ERROR)
        if verify not in ("exists", "none"):
            raise ConfigError(f"verify must be 'exists' or 'none', got {verify!r}")
        if command not in (None, "gt_future"):
            raise ConfigError(f"command must be None or 'gt_future', got {command!r}")
        self.root = Path(root)
        self.version = version
        self.on_error, self.verify, self.command_mode = on_error, verify, command
        self.history, self.horizon, self.gap_tolerance_s = int(history), int(horizon), float(gap_tolerance_s)
        self.split = split
        if pose_channel is not None and pose_channel not in POSE_CHANNELS:
            raise ConfigError(f"pose_channel must be None or one of {POSE_CHANNELS}, got {pose_channel!r}")
        self.pose_channels = POSE_CHANNELS if pose_channel is None else (pose_channel,)
        choice("reference", reference, REFERENCES)
        self.reference = reference
        self.tables = self._read_tables()
        if isinstance(split, str):
            if split not in SPLITS:
                raise ConfigError(f"unknown nuScenes split {split!r}; expected one of {SPLITS} or a list of "
                                 "scene names")
            self.scene_names: set[str] | None = _split_table()[split]
        else:
            self.scene_names = None if split is None else set(split)
        self._index()

    # ------------------------------------------------------------------------------------ tables
    def _read_tables(self) -> dict[str, dict[Any, dict]]:
        folder = self.root / self.version
        if not folder.is_dir():
            raise DatasetError(f"no table folder {self.version!r} under the dataroot", path=str(folder))
        tables: dict[str, dict[Any, dict]] = {}
        for name in TABLES:
            path = folder / f"{name}.json"
            if not path.exists():
                if name in REQUIRED:
                    raise DatasetError("required nuScenes table missing", path=str(path))
                tables[name] = {}
                continue
            try:
                rows = json.loads(path.read_text())
            except (json.JSONDecodeError, UnicodeDecodeError) as exc:
                raise DatasetError(f"invalid JSON ({exc})", path=str(path)) from None
            if not isinstance(rows, list):
                raise DatasetError("a nuScenes table is a JSON list of records", path=str(path))
            table = {}
            for i, row in enumerate(rows):
                if not isinstance(row, dict) or "token" not in row:
                    raise DatasetError(f"record {i} has no token", path=str(path))
                table[row["token"]] = row
            tables[name] = table
        return tables

    def _field(self, table: str, token: str, field: str):
        row = self.tables[table].get(token)
        if row is None:
            raise DatasetError(f"links to a missing {table} record",
                               path=str(self.root / self.version / f"{table}.json"),
                               token=token, field=field)
        if field not in row:
            raise DatasetError(f"{table} record lacks field {field!r}", token=token, field=field,
                               path=str(self.root / self.version / f"{table}.json"))
        return row[field]

    def _index(self) -> None:
        t = self.tables
        channel_of_cs = {tok: t["sensor"].get(cs.get("sensor_token"), {}).get("channel")
                         for tok, cs in t["calibrated_sensor"].items()}
        self._keyframe_data: dict[str, dict[str, dict]] = defaultdict(dict)
        for sd in t["sample_data"].values():
            if sd.get("is_key_frame"):
                channel = channel_of_cs.get(sd.get("calibrated_sensor_token"))
                if channel is not None:
                    self._keyframe_data[sd["sample_token"]][channel] = sd
        self._anns: dict[str, list[dict]] = defaultdict(list)
        for ann in t["sample_annotation"].values():
            self._anns[ann["sample_token"]].append(ann)
        names = {tok: c.get("name", "unknown") for tok, c in t["category"].items()}
        self._category_of_instance = {tok: LYFT_CATEGORIES.get(n, n) for tok, inst in t["instance"].items()
                                      for n in [names.get(inst.get("category_token"), "unknown")]}
        # keyframe chains per scene: heads are samples whose prev is empty or missing (Lyft's dangling links)
        by_scene: dict[str, list[dict]] = defaultdict(list)
        for s in t["sample"].values():
            by_scene[s["scene_token"]].append(s)
        self._chain: dict[str, list[str]] = {}
        self._pos: dict[str, tuple[str, int]] = {}
        tokens = []
        scenes = sorted(t["scene"].values(), key=lambda sc: sc.get("name", ""))
        for scene in scenes:
            if self.scene_names is not None and scene.get("name") not in self.scene_names:
                continue
            members = sorted(by_scene.get(scene["token"], []), key=lambda s: s["timestamp"])
            present = {s["token"] for s in members}
            chain: list[str] = []
            for head in (s for s in members if s.get("prev") not in present):
                tok = head["token"]
                while tok in present and tok not in chain:
                    chain.append(tok)
                    tok = t["sample"][tok].get("next", "")
            self._chain[scene["token"]] = chain
            for i, tok in enumerate(chain):
                self._pos[tok] = (scene["token"], i)
            tokens += chain
            reached = set(chain)
            for s in members:   # cut off by a dangling link: accounted for, never dropped silently
                if s["token"] not in reached:
                    self.failures.append(LoadFailure(
                        s["token"], str(self.root / self.version / "sample.json"),
                        "not reachable along the scene's keyframe links (a 'next' link before it points to a "
                        "missing sample)"))
        self._tokens = tokens

    def _all_tokens(self) -> list[str]:
        return self._tokens

    # ------------------------------------------------------------------------------------ per sample
    def _pose_record(self, sample_token: str) -> dict:
        data = self._keyframe_data.get(sample_token, {})
        for channel in self.pose_channels:
            if channel in data:
                pose = self.tables["ego_pose"].get(data[channel].get("ego_pose_token"))
                if pose is None:
                    raise DatasetError("the keyframe's ego_pose record is missing", token=sample_token,
                                       field="ego_pose_token", path=str(self.root / self.version / "ego_pose.json"))
                return pose
        raise DatasetError(f"no keyframe sample_data of {self.pose_channels} for the ego pose", token=sample_token,
                           field="sample_data")

    @cached_property
    def _flat_poses(self) -> _PoseCache:
        """(x, y, yaw) and integer µs timestamp of an indexed keyframe, read when first asked for."""
        return _PoseCache(self)

    def _flat_pose(self, tok: str) -> tuple[np.ndarray, int]:
        pose = self._pose_record(tok)
        path = self.root / self.version / "ego_pose.json"
        t = numbers(pose, "translation", 3, token=tok, path=path, table="ego_pose")
        q = quaternion(pose, "rotation", token=tok, path=path, table="ego_pose")
        stamp = self.tables["sample"][tok].get("timestamp")
        if not isinstance(stamp, (int, float)) or not math.isfinite(stamp):
            raise DatasetError(f"sample timestamp {stamp!r} is not a number", token=tok, field="sample.timestamp",
                               path=str(self.root / self.version / "sample.json"))
        flat = np.array([t[0], t[1], float(yaw_zyx(q))])
        if self.reference == "lidar":            # the LiDAR origin: the ego pose moved by the mount translation
            mount = self._lidar_mount(tok)[:2]
            c, s = math.cos(flat[2]), math.sin(flat[2])
            flat[:2] += [c * mount[0] - s * mount[1], s * mount[0] + c * mount[1]]
        return flat, int(round(stamp))

    def _camera(self, token: str) -> tuple[Camera, dict]:
        sd = self._keyframe_data.get(token, {}).get(CAMERA)
        if sd is None:
            raise DatasetError(f"the sample has no {CAMERA} keyframe", token=token, field="sample_data")
        cs = self.tables["calibrated_sensor"].get(sd["calibrated_sensor_token"])
        if cs is None or not cs.get("camera_intrinsic"):
            raise DatasetError(f"{CAMERA} calibration missing or without intrinsics", token=token,
                               field="calibrated_sensor.camera_intrinsic")
        T = transform(cs["rotation"], cs["translation"])
        return Camera(K=np.asarray(cs["camera_intrinsic"], float), cam_to_ego=T, width=int(sd["width"]),
                      height=int(sd["height"]), name=CAMERA), sd

    def _frame_path(self, token: str) -> str | None:
        sd = self._keyframe_data.get(token, {}).get(CAMERA)
        return None if sd is None else str(self.root / sd["filename"])

    def _load(self, token: str) -> Sample:
        scene_token, i = self._pos[token]
        chain = self._chain[scene_token]
        poses = self._flat_poses
        ego, t0 = poses[token]
        # future keyframes: valid while they exist and stay on the 0.5 s grid
        fut = chain[i + 1:i + 1 + self.horizon]
        times = [t0] + [poses[f][1] for f in fut]
        grid = on_grid(times, KEYFRAME_DT_S, self.gap_tolerance_s)[1:]
        valid = np.zeros(self.horizon, bool)
        valid[:len(fut)] = grid
        gap = len(fut) > 0 and not grid.all()
        n_valid = int(valid.sum())
        traj = np.zeros((self.horizon, 3))
        # real keyframe times; steps past the scene end continue the 0.5 s grid (they are invalid)
        fut_ts = np.array([poses[f][1] for f in fut] + [t0 + round(1e6 * KEYFRAME_DT_S * (k + 1))
                                                        for k in range(len(fut), self.horizon)], np.int64)
        if n_valid:
            traj[:n_valid] = global_to_ego_poses(np.stack([poses[f][0] for f in fut[:n_valid]]), ego)
            traj[n_valid:] = traj[n_valid - 1]
        # history keyframes, oldest first, ending at the anchor
        hist = chain[max(0, i - self.history + 1):i + 1]
        h_times = [poses[h][1] for h in hist][::-1]
        h_grid = on_grid(h_times, -KEYFRAME_DT_S, self.gap_tolerance_s)[::-1]
        pad = self.history - len(hist)
        hist_tokens = [hist[0]] * pad + hist
        hist_valid = np.concatenate([np.zeros(pad, bool), h_grid])
        hist_ts = np.array([poses[h][1] for h in hist_tokens], np.int64)
        history_poses = global_to_ego_poses(np.stack([poses[h][0] for h in hist_tokens]), ego)
        velocity = self._velocity(chain, i, ego)
        camera, _ = self._camera(token)
        frames = []
        for tok in hist_tokens + fut[:n_valid]:
            path = self._frame_path(tok)
            if path is None:
                raise DatasetError(f"keyframe has no {CAMERA} image", token=token, field="sample_data")
            if self.verify == "exists" and not os.path.isfile(path):
                raise DatasetError("frame file not found", path=path, token=token, field="frames")
            frames.append(path)
        scene = self.tables["scene"].get(scene_token, {})
        meta = {"scene_description": scene.get("description", ""), "pose_channel": self._pose_channel(token),
                "reference": self.reference,
                "yaw_formula": "zyx (devkit quaternion_yaw)", "frame": "flat (yaw-only) ego frame",
                "timestamp_gap": bool(gap or not h_grid.all())}
        command = None
        if self.command_mode == "gt_future":
            command = command_from_future(traj[n_valid - 1] if n_valid else (0.0, 0.0), n_valid > 0)
            meta["command_privileged"] = "derived from the GT future endpoint (UniAD/VAD rule); leaks the answer"
        return Sample(
            token=token, dataset=self.name, scene=scene.get("name", scene_token), timestamp_us=t0,
            trajectory=traj, trajectory_valid=valid, trajectory_dt_s=KEYFRAME_DT_S, ego_velocity=velocity,
            history_frames=tuple(frames[:self.history]), history_valid=hist_valid,
            future_frames=tuple(frames[self.history:]), frame_dt_s=KEYFRAME_DT_S, history_poses=history_poses,
            command=command, agents=self._agents([token] + fut, valid, ego, token), camera=camera, meta=meta,
            history_timestamps_us=hist_ts, command_privileged=self.command_mode == "gt_future",
            trajectory_timestamps_us=fut_ts)

    def _lidar_calibration(self, token: str) -> dict:
        sd = self._keyframe_data.get(token, {}).get("LIDAR_TOP")
        if sd is None:
            raise DatasetError("the sample has no LIDAR_TOP keyframe", token=token, field="sample_data")
        cs = self.tables["calibrated_sensor"].get(sd["calibrated_sensor_token"])
        if cs is None:
            raise DatasetError("LIDAR_TOP calibration missing", token=token, field="calibrated_sensor")
        return cs

    def _lidar_mount(self, token: str) -> np.ndarray:
        path = self.root / self.version / "calibrated_sensor.json"
        return numbers(self._lidar_calibration(token), "translation", 3, token=token, path=path,
                       table="calibrated_sensor")

    def lidar_to_ego_yaw(self, token: str) -> float:
        """Yaw (rad) of the keyframe's LIDAR_TOP in the ego frame (``calibrated_sensor.rotation``).

        The rotation from the LiDAR frame, which UniAD's planning outputs use, into vatools' ego axes.
        """
        path = self.root / self.version / "calibrated_sensor.json"
        return float(yaw_zyx(quaternion(self._lidar_calibration(token), "rotation", token=token, path=path,
                                        table="calibrated_sensor")))

    def _pose_channel(self, token: str) -> str:
        data = self._keyframe_data.get(token, {})
        return next(c for c in self.pose_channels if c in data)

    def _velocity(self, chain, i, ego) -> np.ndarray:
        poses = self._flat_poses
        lo, hi = max(i - 1, 0), min(i + 1, len(chain) - 1)
        if lo == hi:
            return np.zeros(2)
        (p0, t0), (p1, t1) = poses[chain[lo]], poses[chain[hi]]
        dt = (t1 - t0) * 1e-6
        if dt <= 0:
            raise DatasetError("keyframe timestamps do not increase", token=chain[i], field="timestamp")
        return rotate_points((p1[:2] - p0[:2]) / dt, -ego[2])

    def _agents(self, step_tokens, valid, ego, token) -> AgentBoxes | None:
        steps = self.horizon + 1
        per_step = [self._anns.get(tok, []) if k == 0 or valid[k - 1] else [] for k, tok in enumerate(step_tokens)]
        instances = sorted({a["instance_token"] for anns in per_step for a in anns})
        if not instances:
            return None
        col = {inst: j for j, inst in enumerate(instances)}
        m = len(instances)
        centers, size = np.zeros((steps, m, 2)), np.ones((steps, m, 2))
        yaw, ok = np.zeros((steps, m)), np.zeros((steps, m), bool)
        for k, anns in enumerate(per_step):
            for a in anns:
                j = col[a["instance_token"]]
                path = self.root / self.version / "sample_annotation.json"
                size_whl = numbers(a, "size", 3, token=token, path=path, table="sample_annotation")
                xyz = numbers(a, "translation", 3, token=token, path=path, table="sample_annotation")
                w, length = float(size_whl[0]), float(size_whl[1])
                if not (w > 0 and length > 0):
                    raise DatasetError(f"annotation {a.get('token')!r} has a non-positive size {size_whl.tolist()}",
                                       token=token, path=str(path), field="sample_annotation.size")
                q = quaternion(a, "rotation", token=token, path=path, table="sample_annotation")
                pose = global_to_ego_poses(np.array([xyz[0], xyz[1], float(yaw_zyx(q))]), ego)
                centers[k, j], yaw[k, j], size[k, j], ok[k, j] = pose[:2], pose[2], (length, w), True
        return AgentBoxes(centers=centers, size=size, yaw=yaw, valid=ok,
                          category=np.array([self._category_of_instance.get(i, "unknown") for i in instances],
                                            dtype=object),
                          track_id=np.array(instances, dtype=object), token=token)

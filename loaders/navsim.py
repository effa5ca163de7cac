"""``NavsimLoader``: NAVSIM / OpenScene scenes read from the log pickles, without nuplan-devkit.

Layout: ``root/navsim_logs/<split>/<log>.pkl`` (a list of 2 Hz frame dicts per nuPlan log) and
``root/sensor_blobs/<split>/<log>/CAM_F0/*.jpg``. Pickles go through a restricted unpickler (builtin
containers, numpy arrays, dtypes and scalars only; anything else is refused, naming the global).

Scenes as NAVSIM's ``filter_scenes`` builds them: windows of ``history`` (4) + ``future`` (10) consecutive
frames of a log with stride ``frame_interval`` (1, as navtest); the current frame is index ``history - 1``
and names the scene; windows shorter than that at a log end are dropped, and so are scenes whose current
frame has no route (empty ``roadblock_ids``). Every window's timestamps are checked against the 0.5 s grid:
steps after a gap (OpenScene drops frames with missing sensors) are invalid and ``meta["timestamp_gap"]``
is set.

Per scene, in the current frame's rear-axle frame (x forward, y left): the GT trajectory is the next 8 poses
(x, y, yaw) with yaw from pyquaternion's ``yaw_pitch_roll[0]`` (as NAVSIM); the ego velocity is
``ego_dynamic_state[:2]``; the command is the route-based ``driving_command`` one-hot (left, forward, right,
unknown -> None); agents are ``anns`` boxes of the current and future frames moved into the current frame,
with NAVSIM's class names mapped to nuScenes-style categories (:data:`CATEGORY`); the camera is CAM_F0 with
``cam_to_ego = lidar2ego @ sensor2lidar``.

PDMS: :meth:`NavsimLoader.pdm_scene` builds a :class:`~vatools.metrics.pdms.PDMScene` from the pickles (the
initial state and the GT objects of the current + 10 future frames) and the scene's map inputs. With
``maps_root=`` (the nuPlan maps folder, ``$NUPLAN_MAPS_ROOT``) they come from the frame's ``map_location``
GPKG, its ``roadblock_ids`` and the ego pose, as NAVSIM's metric caching derives them
(:mod:`.nuplan_scene`: route correction, route lanes, the 100 m drivable map, the Dijkstra centerline and the
starting lane's speed limit); the PDM-Closed reference is then computed from them. Otherwise a map record
is read from ``maps_dir/<token>.json``: ``{"map_polygons": {layer: {id: WKT}}, "route_lane_ids": [...],
"centerline": [[x, y], ...], "speed_limit_mps": float (optional), "reference": 41 x 11 states (optional)}``
in the global frame. With
``metric_cache=`` (a folder NAVSIM's ``run_metric_caching.py`` wrote), a cached token's scene comes from its
``metric_cache.pkl`` instead, with NAVSIM's own PDM-Closed trajectory (:mod:`.navsim_cache`).
"""

from __future__ import annotations

import json
import os
import pickle
from functools import cached_property
from pathlib import Path

import numpy as np

from vatools.errors import ConfigError, DatasetError
from vatools.frames import compose, global_to_ego_poses
from vatools.schema import AgentBoxes, Camera, Sample

from .base import ON_ERROR, SampleIndex
from .common import choice, load_pickle, numbers, on_grid, quaternion, transform, yaw_pyquaternion
from .navsim_cache import MetricCache
from .nuplan_map import find_map, open_map
from .nuplan_scene import RoadGraph, scene_map_record
from .pdms_scene_file import read_scene_file

FRAME_DT_S = 0.5
CAMERA = "CAM_F0"
#: NAVSIM class -> nuScenes-style category (what vatools' planning metrics match on)
CATEGORY = {"vehicle": "vehicle.car", "pedestrian": "human.pedestrian.adult", "bicycle": "vehicle.bicycle",
            "traffic_cone": "movable_object.trafficcone", "barrier": "movable_object.barrier",
            "czone_sign": "movable_object.barrier", "generic_object": "movable_object.debris"}
COMMANDS = ("left", "straight", "right", None)
TRAJECTORY_POSES = 8


def read_token_file(path) -> list[str]:
    """Tokens from a text file (one per line) or a NAVSIM scene-filter YAML (its ``tokens:`` list)."""
    lines = [ln.strip() for ln in Path(path).read_text().splitlines()]
    if not str(path).endswith((".yaml", ".yml")):
        return [ln for ln in lines if ln and not ln.startswith("#")]
    tokens, inside = [], False
    for ln in lines:
        if ln.startswith("tokens:"):
            inside = True
        elif inside and ln.startswith("- "):
            tokens.append(ln[2:].strip().strip("'\""))
        elif inside and ln and not ln.startswith("#"):
            break
    return tokens


class NavsimLoader(SampleIndex):
    """NAVSIM scenes of one split.

    Args:
        root: the OpenScene data root (holding ``navsim_logs/`` and ``sensor_blobs/``).
        split: the data split folder, e.g. ``"mini"``, ``"test"`` (navtest), ``"trainval"``.
        tokens: keep only these scene tokens (a list, or a token file / scene-filter YAML such as navtest's).
        history, future, frame_interval, has_route: NAVSIM's ``SceneFilter`` (defaults: navtest).
        maps_root: the nuPlan maps folder (``<location>/<version>/map.gpkg``); PDMS scenes are then built from
            the maps, and ``maps_dir`` is not read.
        map_version: the map version folder (default: the newest one holding a ``map.gpkg``).
        maps_dir: folder of per-token PDMS map records (default ``root/pdms_maps/<split>`` when it exists).
        scene_cache: folder of precomputed PDMS scene files (``vatools navsim cache``; default
            ``root/pdms_scenes/<split>`` when it exists); a token's file there is used before its map record.
        on_error: ``"raise"`` or ``"skip"`` for missing camera files.
        verify: ``"exists"`` or ``"none"`` (frame files are checked when a sample is loaded).
        image_size: CAM_F0 (width, height); the pickles do not store it (OpenScene: 1920 x 1080).
    """

    name = "navsim"

    def __init__(self, root, split: str = "mini", tokens=None, history: int = 4, future: int = 10,
                 frame_interval: int = 1, has_route: bool = True, maps_root=None, map_version: str | None = None,
                 maps_dir=None, scene_cache=None,
                 metric_cache=None, on_error: str = "raise",
                 verify: str = "exists", image_size=(1920, 1080), gap_tolerance_s: float = 0.1):
        choice("on_error", on_error, ON_ERROR)
        if future < TRAJECTORY_POSES:
            raise ConfigError(f"future must be >= {TRAJECTORY_POSES} frames (the 4 s GT trajectory)")
        self.root, self.split = Path(root), split
        self.on_error, self.verify = on_error, verify
        self.history, self.future, self.frame_interval, self.has_route = history, future, frame_interval, has_route
        self.image_size, self.gap_tolerance_s = tuple(image_size), gap_tolerance_s
        default_maps = self.root / "pdms_maps" / split
        self.maps_dir = Path(maps_dir) if maps_dir is not None else (default_maps if default_maps.is_dir() else None)
        self.maps_root, self.map_version = (Path(maps_root) if maps_root is not None else None), map_version
        self._graphs: dict[str, RoadGraph] = {}
        default_cache = self.root / "pdms_scenes" / split
        self.scene_cache = (Path(scene_cache) if scene_cache is not None
                            else (default_cache if default_cache.is_dir() else None))
        self.metric_cache = MetricCache(metric_cache) if metric_cache is not None else None
        if isinstance(tokens, (str, os.PathLike)):
            tokens = read_token_file(tokens)
        self.token_filter = None if tokens is None else list(tokens)
        logs = self.root / "navsim_logs" / split
        if not logs.is_dir():
            raise DatasetError(f"no NAVSIM log folder for split {split!r}", path=str(logs))
        self._log_paths = sorted(logs.glob("*.pkl"))
        if not self._log_paths:
            raise DatasetError("no log pickles", path=str(logs))

    def __getstate__(self) -> dict:
        # the maps' road graphs are rebuilt per process, not shipped to workers
        return {**self.__dict__, "_graphs": {}}

    @cached_property
    def _scenes(self) -> dict[str, tuple[list[dict], int, str]]:
        """Token -> (frames of its log, index of the current frame, log path)."""
        scenes = {}
        n = self.history + self.future
        for path in self._log_paths:
            try:
                frames = load_pickle(path)
            except pickle.UnpicklingError as exc:
                raise DatasetError(str(exc), path=str(path)) from None
            except (EOFError, ValueError, TypeError) as exc:
                raise DatasetError(f"corrupt log pickle ({exc})", path=str(path)) from None
            if not isinstance(frames, list):
                raise DatasetError("a NAVSIM log pickle is a list of frame dicts", path=str(path))
            for start in range(0, len(frames) - n + 1, self.frame_interval):
                current = start + self.history - 1
                frame = frames[current]
                if not isinstance(frame, dict) or "token" not in frame:
                    raise DatasetError(f"frame {current} is not a frame dict with a token", path=str(path))
                if self.has_route and not frame.get("roadblock_ids"):
                    continue
                scenes[frame["token"]] = (frames, current, str(path))
        if self.token_filter is not None:
            missing = [t for t in self.token_filter if t not in scenes]
            if missing:
                raise DatasetError(f"{len(missing)} requested tokens are not scenes of split {self.split!r} "
                                   f"(first: {missing[0]!r})", token=missing[0])
            scenes = {t: scenes[t] for t in self.token_filter}
        return scenes

    def _all_tokens(self) -> list[str]:
        return list(self._scenes)

    @staticmethod
    def _get(frame: dict, key: str, token: str, path: str):
        if key not in frame:
            raise DatasetError(f"frame lacks {key!r}", path=path, token=token, field=key)
        return frame[key]

    def _pose(self, frame: dict, token: str, path: str) -> np.ndarray:
        t = numbers(frame, "ego2global_translation", 3, token=token, path=path, table="frame")
        q = quaternion(frame, "ego2global_rotation", token=token, path=path, table="frame")
        return np.array([t[0], t[1], float(yaw_pyquaternion(q))])

    def _load(self, token: str) -> Sample:
        frames, cur, path = self._scenes[token]
        window = frames[cur - self.history + 1:cur + 1 + self.future]
        current = frames[cur]
        ego = self._pose(current, token, path)
        times = [int(self._get(f, "timestamp", token, path)) for f in window]
        # each side of the current frame stays valid while it is on the 0.5 s grid seen from the current frame
        hist_valid = on_grid(times[:self.history][::-1], -FRAME_DT_S, self.gap_tolerance_s)[::-1]
        fut_valid = on_grid(times[self.history - 1:], FRAME_DT_S, self.gap_tolerance_s)[1:TRAJECTORY_POSES + 1]
        gap = not (hist_valid.all() and on_grid(times[self.history - 1:], FRAME_DT_S, self.gap_tolerance_s).all())
        poses = np.stack([self._pose(f, token, path) for f in window])
        rel = global_to_ego_poses(poses, ego)
        traj = rel[self.history:self.history + TRAJECTORY_POSES].copy()
        n_valid = int(np.argmin(fut_valid)) if not fut_valid.all() else TRAJECTORY_POSES
        if n_valid < TRAJECTORY_POSES:
            traj[n_valid:] = traj[n_valid - 1] if n_valid else 0.0
        dyn = np.asarray(self._get(current, "ego_dynamic_state", token, path), float)
        cmd = np.asarray(current.get("driving_command", [0, 0, 0, 1]))
        command = COMMANDS[int(np.argmax(cmd))] if cmd.any() else None
        frame_paths = []
        for f in window[:self.history + TRAJECTORY_POSES]:
            cams = self._get(f, "cams", token, path)
            if CAMERA not in cams:
                raise DatasetError(f"frame has no {CAMERA}", path=path, token=token, field="cams")
            p = str(self.root / "sensor_blobs" / self.split / cams[CAMERA]["data_path"])
            if self.verify == "exists" and not os.path.isfile(p):
                raise DatasetError("frame file not found", path=p, token=token, field="frames")
            frame_paths.append(p)
        return Sample(
            token=token, dataset=self.name, scene=str(current.get("log_name", "")),
            timestamp_us=times[self.history - 1],
            trajectory=traj, trajectory_valid=fut_valid, trajectory_dt_s=FRAME_DT_S, ego_velocity=dyn[:2],
            history_frames=tuple(frame_paths[:self.history]), history_valid=hist_valid,
            history_timestamps_us=np.array(times[:self.history], np.int64), ego_acceleration=dyn[2:4],
            future_frames=tuple(frame_paths[self.history:self.history + n_valid]), frame_dt_s=FRAME_DT_S,
            history_poses=rel[:self.history], command=command,
            agents=self._agents(window[self.history - 1:self.history + TRAJECTORY_POSES],
                                np.concatenate([[True], fut_valid]), ego, token, path),
            camera=self._camera(current, token, path),
            meta={"log_name": current.get("log_name"), "timestamp_gap": gap,
                  "yaw_formula": "pyquaternion yaw_pitch_roll[0] (NAVSIM)",
                  "map_location": current.get("map_location")})

    def _camera(self, frame, token, path) -> Camera:
        cam = self._get(frame, "cams", token, path)[CAMERA]
        sensor2lidar = np.eye(4)
        sensor2lidar[:3, :3] = np.asarray(cam["sensor2lidar_rotation"], float)
        sensor2lidar[:3, 3] = np.asarray(cam["sensor2lidar_translation"], float)
        lidar2ego = transform(self._get(frame, "lidar2ego_rotation", token, path),
                              self._get(frame, "lidar2ego_translation", token, path))
        return Camera(K=np.asarray(cam["cam_intrinsic"], float), cam_to_ego=lidar2ego @ sensor2lidar,
                      width=int(self.image_size[0]), height=int(self.image_size[1]), name=CAMERA)

    def _global_boxes(self, frame, token, path):
        """Track tokens, NAVSIM types, and global (x, y, yaw), length, width, global (vx, vy) of a frame's boxes."""
        anns = self._get(frame, "anns", token, path)
        boxes = np.asarray(anns.get("gt_boxes", np.zeros((0, 7))), float).reshape(-1, 7)
        names, tracks = list(anns.get("gt_names", [])), list(anns.get("track_tokens", []))
        if not (len(names) == len(tracks) == len(boxes)):
            raise DatasetError(f"anns lists differ in length (boxes {len(boxes)}, names {len(names)}, tracks "
                               f"{len(tracks)})", path=path, token=frame.get("token"), field="anns")
        pose = self._pose(frame, token, path)
        glob = compose(pose, np.stack([boxes[:, 0], boxes[:, 1], boxes[:, 6]], -1)) if len(boxes) else np.zeros((0, 3))
        vel = np.asarray(anns.get("gt_velocity_3d", np.zeros((len(boxes), 3))), float).reshape(-1, 3)[:, :2]
        c, s = np.cos(pose[2]), np.sin(pose[2])
        gvel = np.stack([c * vel[:, 0] - s * vel[:, 1], s * vel[:, 0] + c * vel[:, 1]], -1)
        return [str(t) for t in tracks], [str(n) for n in names], glob, boxes[:, 3], boxes[:, 4], gvel

    def _agents(self, frames, valid, ego, token, path) -> AgentBoxes | None:
        per = [self._global_boxes(f, token, path) if ok else ([], [], None, None, None, None)
               for f, ok in zip(frames, valid, strict=True)]
        ids = sorted({t for p in per for t in p[0]})
        steps = TRAJECTORY_POSES + 1
        if not ids:
            return None
        col = {t: j for j, t in enumerate(ids)}
        category = ["unknown"] * len(ids)
        centers, size = np.zeros((steps, len(ids), 2)), np.ones((steps, len(ids), 2))
        yaw, ok = np.zeros((steps, len(ids))), np.zeros((steps, len(ids)), bool)
        for k, (tracks, names, glob, length, width, _) in enumerate(per):
            if not tracks:
                continue
            rel = global_to_ego_poses(glob, ego)
            for i, t in enumerate(tracks):
                j = col[t]
                centers[k, j], yaw[k, j], size[k, j], ok[k, j] = rel[i, :2], rel[i, 2], (length[i], width[i]), True
                category[j] = CATEGORY.get(names[i], names[i])
        return AgentBoxes(centers=centers, size=size, yaw=yaw, valid=ok, category=np.array(category, dtype=object),
                          track_id=np.array(ids, dtype=object), token=token)

    # ------------------------------------------------------------------------------------------ PDMS
    #: GT frames of a PDMS scene: t = 0 ... 5 s at 2 Hz (NAVSIM's metric cache)
    PDMS_FRAMES = 11

    def pdm_scene(self, token: str) -> dict | None:
        """The raw PDMS record of ``token``.

        The fields of :class:`vatools.metrics.pdms.PDMScene` (global frame), or None when no map record exists
        for the token or its log ends within 5 s. A scene file in ``scene_cache`` is read instead when present,
        and before it the token's NAVSIM metric cache when ``metric_cache`` was given and holds it.
        """
        if self.metric_cache is not None and token in self.metric_cache.paths:
            return self.metric_cache.pdm_scene(token)
        if self.scene_cache is not None:
            cached = self.scene_cache / f"{token}.npz"
            if cached.is_file():
                return read_scene_file(cached, token)
        return self.pdm_scene_from_logs(token)

    def has_pdm_scene(self, token: str) -> bool:
        """Whether :meth:`pdm_scene` of ``token`` is a record (not None), without reading it."""
        if self.metric_cache is not None and token in self.metric_cache.paths:
            return True
        if self.scene_cache is not None and (self.scene_cache / f"{token}.npz").is_file():
            return True
        if self.maps_root is None and (self.maps_dir is None or not (self.maps_dir / f"{token}.json").exists()):
            return False
        frames, cur, _ = self._scenes[token]
        return cur + self.PDMS_FRAMES <= len(frames)

    def map_record(self, token: str) -> dict | None:
        """The PDMS map inputs of ``token``: derived from the nuPlan maps, else read from its map record."""
        frames, cur, path = self._scenes[token]
        if self.maps_root is not None:
            current = frames[cur]
            location = str(self._get(current, "map_location", token, path))
            try:
                if location not in self._graphs:
                    self._graphs[location] = RoadGraph(open_map(find_map(self.maps_root, location,
                                                                         self.map_version)))
                graph = self._graphs[location]
                return scene_map_record(graph.map, self._pose(current, token, path),
                                        self._get(current, "roadblock_ids", token, path), token, graph=graph)
            except DatasetError as exc:      # a map problem: say which scene met it
                if exc.token is not None:
                    raise
                raise DatasetError(exc.reason, path=exc.path, token=token, field=exc.field) from None
        if self.maps_dir is None:
            return None
        record_path = self.maps_dir / f"{token}.json"
        if not record_path.exists():
            return None
        try:
            record = json.loads(record_path.read_text())
        except json.JSONDecodeError as exc:
            raise DatasetError(f"invalid JSON ({exc.msg})", path=str(record_path), token=token) from None
        for key in ("map_polygons", "route_lane_ids", "centerline"):
            if key not in record:
                raise DatasetError(f"map record lacks {key!r}", path=str(record_path), token=token, field=key)
        return record

    def pdm_scene_from_logs(self, token: str) -> dict | None:
        """:meth:`pdm_scene` computed from the log pickles and the maps or map record (never from a cache)."""
        frames, cur, path = self._scenes[token]
        if cur + self.PDMS_FRAMES > len(frames):
            return None
        record = self.map_record(token)
        if record is None:
            return None
        current = frames[cur]
        ego = self._pose(current, token, path)
        dyn = np.asarray(self._get(current, "ego_dynamic_state", token, path), float)
        agents = []
        for f in frames[cur:cur + self.PDMS_FRAMES]:
            tracks, names, glob, length, width, gvel = self._global_boxes(f, token, path)
            agents.append({"track_ids": np.array(tracks, dtype=object), "types": np.array(names, dtype=object),
                           "x": glob[:, 0], "y": glob[:, 1], "yaw": glob[:, 2], "length": length, "width": width,
                           "vx": gvel[:, 0], "vy": gvel[:, 1]})
        reference = np.asarray(record["reference"], float) if record.get("reference") is not None else None
        return {"token": token, "initial_state": np.concatenate([ego, dyn[:4]]), "agents": agents,
                "map_polygons": record["map_polygons"], "route_lane_ids": record["route_lane_ids"],
                "centerline": np.asarray(record["centerline"], float), "reference": reference,
                "speed_limit_mps": record.get("speed_limit_mps"), **self._v2_inputs(frames, cur, token, path)}

    #: NAVSIM v2 pairs a frame with its predecessor when their start times are at most this far apart
    ADJACENT_GAP_S = 0.55

    def _v2_inputs(self, frames: list, cur: int, token: str, path: str) -> dict:
        """NAVSIM v2's extra scene inputs from the log: human plan and past, previous frame, traffic lights."""
        ego = self._pose(frames[cur], token, path)
        future = np.stack([self._pose(f, token, path) for f in frames[cur + 1:cur + 1 + TRAJECTORY_POSES]])
        out: dict = {"human_trajectory": global_to_ego_poses(future, ego), "human_past": None,
                     "previous_token": None, "traffic_lights": None}
        if cur >= 3:
            out["human_past"] = np.stack([np.concatenate([self._pose(f, token, path),
                                                          np.asarray(self._get(f, "ego_dynamic_state", token, path),
                                                                     float)[:4]])
                                          for f in frames[cur - 3:cur + 1]])
        if cur >= 1:
            gap = (int(self._get(frames[cur], "timestamp", token, path))
                   - int(self._get(frames[cur - 1], "timestamp", token, path))) * 1e-6
            if 0 < gap <= self.ADJACENT_GAP_S:
                out["previous_token"] = str(self._get(frames[cur - 1], "token", token, path))
        lights = [f.get("traffic_lights") for f in frames[cur:cur + 9]]
        if all(light is not None for light in lights):
            try:
                out["traffic_lights"] = [{str(int(lid)): bool(red) for lid, red in frame} for frame in lights]
            except (TypeError, ValueError):
                raise DatasetError("traffic_lights must be (lane_connector_id, is_red) pairs", path=path,
                                   token=token, field="traffic_lights") from None
        return out

"""Write synthetic-world scenes in the on-disk formats of nuScenes, NAVSIM/OpenScene and Bench2Drive.

The files follow each format's schema (tables, keys, units, frames and quirks as described in the loaders'
docstrings), so they serve as fixtures for the loaders' round-trip tests and as a way to test any pipeline
that reads those formats. They are tiny: one log/scene/clip per synthetic scene, keyframes at 2 Hz (10 Hz
for Bench2Drive), CAM_FRONT images rendered by the synthetic renderer (``render=False`` writes none).

``drop`` names keyframes to leave out, ``{scene_name: [keyframe, ...]}``, to reproduce the dropped frames of
real releases (the remaining keyframes keep their true timestamps, so a loader sees the gap).
"""

from __future__ import annotations

import gzip
import hashlib
import json
import pickle
from pathlib import Path

import numpy as np

from ..atomic import atomic_write, atomic_write_json
from ..frames import global_to_ego_poses
from .nuplan_gpkg import location as map_location
from .nuplan_gpkg import navsim_centerline, scene_layers, write_scene_map
from .pdms_scenes import agent_velocity, ego_initial_state, navsim_type, scene_map
from .samples import default_camera, route_command
from .world import EGO_LENGTH_M, EGO_WIDTH_M, TICKS_PER_KEYFRAME, Scene


def _token(*parts, n: int = 32) -> str:
    return hashlib.sha1("/".join(map(str, parts)).encode()).hexdigest()[:n]


def _yaw_quaternion(yaw) -> list[float]:
    return [float(np.cos(yaw / 2)), 0.0, 0.0, float(np.sin(yaw / 2))]


def _matrix_quaternion(R) -> list[float]:
    """(w, x, y, z) of a rotation matrix (Shepperd's method)."""
    R = np.asarray(R, float)
    tr = np.trace(R)
    if tr > 0:
        s = 2.0 * np.sqrt(tr + 1.0)
        q = [0.25 * s, (R[2, 1] - R[1, 2]) / s, (R[0, 2] - R[2, 0]) / s, (R[1, 0] - R[0, 1]) / s]
    else:
        i = int(np.argmax(np.diag(R)))
        j, k = (i + 1) % 3, (i + 2) % 3
        s = 2.0 * np.sqrt(1.0 + R[i, i] - R[j, j] - R[k, k])
        q = [0.0] * 4
        q[0] = (R[k, j] - R[j, k]) / s
        q[1 + i] = 0.25 * s
        q[1 + j] = (R[j, i] + R[i, j]) / s
        q[1 + k] = (R[k, i] + R[i, k]) / s
    return [float(v) for v in q]


def _keyframes(scene: Scene, drop) -> list[int]:
    n = (len(scene.ego_poses) - 1) // TICKS_PER_KEYFRAME + 1
    skip = set((drop or {}).get(scene.name, ()))
    return [k for k in range(n) if k not in skip]


def _render(scene: Scene, camera, ticks, render: bool) -> dict:
    if not render:
        return {}
    import cv2

    from .render import FrameRenderer
    r = FrameRenderer(scene, camera)
    out = {}
    for tick in ticks:
        ok, data = cv2.imencode(".jpg", np.ascontiguousarray(r.render(tick)[..., ::-1]),
                                [cv2.IMWRITE_JPEG_QUALITY, 90])
        out[tick] = data.tobytes()
    return out


def _write_bytes(path: Path, data: bytes) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_bytes(data)


# ------------------------------------------------------------------------------------------------ nuScenes
def write_nuscenes(scenes: list[Scene], out, *, version: str = "v1.0-mini", camera=None, render: bool = True,
                   drop=None, agent_range_m: float = 60.0, names=None) -> Path:
    """A nuScenes-schema table set (all 13 tables) with CAM_FRONT keyframe images under ``out``.

    ``names`` gives the ``scene.name`` records (default the synthetic scene names), e.g. devkit names such as
    ``"scene-0103"`` to exercise the devkit's scene-name splits.
    """
    out = Path(out)
    camera = camera or default_camera()
    t = {name: [] for name in ("attribute", "calibrated_sensor", "category", "ego_pose", "instance", "log", "map",
                               "sample", "sample_annotation", "sample_data", "scene", "sensor", "visibility")}
    sensors = {"CAM_FRONT": ("camera", _token("sensor", "CAM_FRONT")),
               "LIDAR_TOP": ("lidar", _token("sensor", "LIDAR"))}
    for channel, (modality, tok) in sensors.items():
        t["sensor"].append({"token": tok, "channel": channel, "modality": modality})
    t["visibility"] = [{"token": str(i), "level": lvl, "description": f"visibility {lvl}"}
                       for i, lvl in enumerate(("v0-40", "v40-60", "v60-80", "v80-100"), start=1)]
    t["attribute"] = [{"token": _token("attr", "moving"), "name": "vehicle.moving", "description": ""}]
    categories: dict[str, str] = {}
    names = list(names) if names is not None else [s.name for s in scenes]
    for scene, scene_name in zip(scenes, names, strict=True):
        log_tok, scene_tok = _token("log", scene.name), _token("scene", scene.name)
        t["log"].append({"token": log_tok, "logfile": scene.name, "vehicle": "synthetic", "date_captured": "2026-01-01",
                         "location": "synthetic-world"})
        cam_cs = {"token": _token("cs", scene.name, "CAM_FRONT"), "sensor_token": sensors["CAM_FRONT"][1],
                  "translation": camera.cam_to_ego[:3, 3].tolist(),
                  "rotation": _matrix_quaternion(camera.cam_to_ego[:3, :3]), "camera_intrinsic": camera.K.tolist()}
        lidar_cs = {"token": _token("cs", scene.name, "LIDAR_TOP"), "sensor_token": sensors["LIDAR_TOP"][1],
                    "translation": [0.943713, 0.0, 1.84023], "rotation": _yaw_quaternion(-np.pi / 2),
                    "camera_intrinsic": []}
        t["calibrated_sensor"] += [cam_cs, lidar_cs]
        keyframes = _keyframes(scene, drop)
        ticks = [k * TICKS_PER_KEYFRAME for k in keyframes]
        images = _render(scene, camera, ticks, render)
        sample_toks = [_token("sample", scene.name, k) for k in keyframes]
        prev_sd = {"CAM_FRONT": "", "LIDAR_TOP": ""}
        sd_rows = {"CAM_FRONT": [], "LIDAR_TOP": []}
        for i, (k, tick, s_tok) in enumerate(zip(keyframes, ticks, sample_toks, strict=True)):
            ts = scene.tick_timestamp_us(tick)
            t["sample"].append({"token": s_tok, "timestamp": ts, "scene_token": scene_tok,
                                "prev": sample_toks[i - 1] if i else "",
                                "next": sample_toks[i + 1] if i + 1 < len(sample_toks) else ""})
            x, y, yaw = scene.ego_poses[tick]
            for channel, cs in (("CAM_FRONT", cam_cs), ("LIDAR_TOP", lidar_cs)):
                sd_tok = _token("sd", scene.name, channel, k)
                t["ego_pose"].append({"token": sd_tok, "timestamp": ts, "translation": [float(x), float(y), 0.0],
                                      "rotation": _yaw_quaternion(yaw)})
                is_cam = channel == "CAM_FRONT"
                filename = (f"samples/{channel}/{scene.name}__{channel}__{ts}." + ("jpg" if is_cam else "pcd.bin"))
                row = {"token": sd_tok, "sample_token": s_tok, "ego_pose_token": sd_tok,
                       "calibrated_sensor_token": cs["token"], "timestamp": ts,
                       "fileformat": "jpg" if is_cam else "pcd",
                       "is_key_frame": True, "height": camera.height if is_cam else 0,
                       "width": camera.width if is_cam else 0, "filename": filename,
                       "prev": prev_sd[channel], "next": ""}
                if sd_rows[channel]:
                    sd_rows[channel][-1]["next"] = sd_tok
                sd_rows[channel].append(row)
                prev_sd[channel] = sd_tok
                if is_cam and tick in images:
                    _write_bytes(out / filename, images[tick])
        t["sample_data"] += sd_rows["CAM_FRONT"] + sd_rows["LIDAR_TOP"]
        for agent in scene.agents:
            cat_tok = categories.setdefault(agent.category, _token("category", agent.category))
            inst_tok = _token("instance", scene.name, agent.track_id)
            anns = []
            for k, tick, s_tok in zip(keyframes, ticks, sample_toks, strict=True):
                pose = agent.poses[tick]
                if np.hypot(*(pose[:2] - scene.ego_poses[tick, :2])) > agent_range_m:
                    continue
                anns.append({"token": _token("ann", inst_tok, k), "sample_token": s_tok, "instance_token": inst_tok,
                             "visibility_token": "4", "attribute_tokens": [],
                             "translation": [float(pose[0]), float(pose[1]), agent.height / 2],
                             "size": [agent.width, agent.length, agent.height], "rotation": _yaw_quaternion(pose[2]),
                             "num_lidar_pts": 10, "num_radar_pts": 0, "prev": "", "next": ""})
            for a, b in zip(anns, anns[1:], strict=False):
                a["next"], b["prev"] = b["token"], a["token"]
            if anns:
                t["instance"].append({"token": inst_tok, "category_token": cat_tok, "nbr_annotations": len(anns),
                                      "first_annotation_token": anns[0]["token"],
                                      "last_annotation_token": anns[-1]["token"]})
                t["sample_annotation"] += anns
        t["scene"].append({"token": scene_tok, "log_token": log_tok, "nbr_samples": len(sample_toks),
                           "first_sample_token": sample_toks[0], "last_sample_token": sample_toks[-1],
                           "name": scene_name, "description": scene.scenario})
    t["category"] = [{"token": tok, "name": name, "description": ""} for name, tok in sorted(categories.items())]
    t["map"] = [{"token": _token("map"), "log_tokens": [r["token"] for r in t["log"]], "category": "semantic_prior",
                 "filename": ""}]
    for name, rows in t.items():
        atomic_write_json(out / version / f"{name}.json", rows)
    return out


# ------------------------------------------------------------------------------------------------ NAVSIM
NAVSIM_CAMERA = "CAM_F0"


def write_navsim(scenes: list[Scene], out, *, split: str = "mini", camera=None, render: bool = True, drop=None,
                 maps: bool = True, agent_range_m: float = 60.0) -> Path:
    """OpenScene/NAVSIM log pickles (``navsim_logs/<split>/<log>.pkl``) and CAM_F0 blobs under ``out``.

    With ``maps``, each scene's map is written as a nuPlan GeoPackage ``maps/<location>/1.0/map.gpkg``
    (:mod:`.nuplan_gpkg`; the frames' ``map_location`` and ``roadblock_ids`` name its location and route), and
    each frame that can anchor a NAVSIM scene also gets ``pdms_maps/<split>/<token>.json``: the scene's direct
    PDMS map record (polygons as WKT, on-route lane ids, the route centerline, the speed limit).
    """
    out = Path(out)
    camera = camera or default_camera()
    lidar_to_ego = np.eye(4)
    lidar_to_ego[:3, 3] = (1.0, 0.0, 1.8)
    cam_to_lidar = np.linalg.inv(lidar_to_ego) @ camera.cam_to_ego
    for scene in scenes:
        log = f"2026.01.01.00.00.00_syn_{scene.name}"
        keyframes = _keyframes(scene, drop)
        ticks = [k * TICKS_PER_KEYFRAME for k in keyframes]
        images = _render(scene, camera, ticks, render)
        tokens = [_token("lidar_pc", scene.name, k, n=16) for k in keyframes]
        frames = []
        polygons, route = scene_map(scene)
        route_roadblocks = (write_scene_map(scene, out / "maps") if maps else scene_layers(scene))[1]
        for i, (k, tick, tok) in enumerate(zip(keyframes, ticks, tokens, strict=True)):
            x, y, yaw, v, _, ax, ay = ego_initial_state(scene, tick)
            ego2global = np.eye(4)
            ego2global[:2, :2] = [[np.cos(yaw), -np.sin(yaw)], [np.sin(yaw), np.cos(yaw)]]
            ego2global[:3, 3] = (x, y, 0.0)
            cmd = route_command(scene, tick)
            command = np.zeros(4, np.int64)
            command[{"left": 0, "straight": 1, "right": 2}[cmd]] = 1
            near = [a for a in scene.agents if np.hypot(*(a.poses[tick, :2] - (x, y))) <= agent_range_m]
            boxes = np.zeros((len(near), 7))
            vel = np.zeros((len(near), 3))
            for j, a in enumerate(near):
                rel = global_to_ego_poses(a.poses[tick], (x, y, yaw))
                # NAVSIM's heading is box yaw - ego yaw, not wrapped
                boxes[j] = (rel[0], rel[1], a.height / 2, a.length, a.width, a.height, a.poses[tick, 2] - yaw)
                gv = agent_velocity(a, tick)
                vel[j, :2] = (np.cos(-yaw) * gv[0] - np.sin(-yaw) * gv[1], np.sin(-yaw) * gv[0] + np.cos(-yaw) * gv[1])
            data_path = f"{log}/{NAVSIM_CAMERA}/{tok}.jpg"
            if tick in images:
                _write_bytes(out / "sensor_blobs" / split / data_path, images[tick])
            frames.append({
                "token": tok, "frame_idx": k, "timestamp": scene.tick_timestamp_us(tick), "log_name": log,
                "log_token": _token("log", log, n=16), "scene_name": scene.name, "scene_token": _token("s", log, n=16),
                "map_location": map_location(scene), "vehicle_name": "synthetic", "roadblock_ids": route_roadblocks,
                "can_bus": np.array([x, y, 0.0, *_yaw_quaternion(yaw), ax, ay, 0.0, v, 0.0, 0.0, 0, 0, 0, 0, 0]),
                "ego2global_translation": np.array([x, y, 0.0]), "ego2global_rotation": np.array(_yaw_quaternion(yaw)),
                "ego_dynamic_state": [v, 0.0, ax, ay], "driving_command": command, "traffic_lights": [],
                "lidar_path": f"{log}/MergedPointCloud/{tok}.pcd",
                "lidar2ego_translation": lidar_to_ego[:3, 3].copy(), "lidar2ego_rotation": np.array([1.0, 0, 0, 0]),
                "ego2global": ego2global, "lidar2ego": lidar_to_ego.copy(), "lidar2global": ego2global @ lidar_to_ego,
                "cams": {NAVSIM_CAMERA: {"data_path": data_path, "sensor2lidar_rotation": cam_to_lidar[:3, :3].copy(),
                                         "sensor2lidar_translation": cam_to_lidar[:3, 3].copy(),
                                         "cam_intrinsic": camera.K.copy(), "distortion": np.zeros(5)}},
                "sample_prev": tokens[i - 1] if i else None,
                "sample_next": tokens[i + 1] if i + 1 < len(tokens) else None,
                "anns": {"gt_boxes": boxes, "gt_names": np.array([navsim_type(a.category) for a in near]),
                         "gt_velocity_3d": vel, "instance_tokens": np.array([_token("inst", a.track_id, k, n=16)
                                                                             for a in near]),
                         "track_tokens": np.array([_token("track", scene.name, a.track_id, n=16) for a in near])},
            })
            if maps:
                record = {"map_polygons": {layer: {pid: poly.wkt for pid, poly in items.items()}
                                           for layer, items in polygons.items()},
                          "route_lane_ids": route,
                          "centerline": navsim_centerline(scene, scene.ego_poses[tick]).tolist(),
                          "speed_limit_mps": scene.speed_limit_mps}
                atomic_write_json(out / "pdms_maps" / split / f"{tok}.json", record)
        atomic_write(out / "navsim_logs" / split / f"{log}.pkl", pickle.dumps(frames, protocol=4))
    return out


# ------------------------------------------------------------------------------------------------ Bench2Drive
#: left-handed (CARLA) <-> right-handed: flip y
FLIP_Y = np.diag([1.0, -1.0, 1.0, 1.0])
#: OpenCV camera axes (x right, y down, z forward) -> Unreal camera axes (x forward, y right, z up)
CV_TO_UE = np.array([[0.0, 0, 1, 0], [1, 0, 0, 0], [0, -1, 0, 0], [0, 0, 0, 1]])
ROAD_OPTION = {"left": 1, "right": 2, "straight": 4}


def _pose_matrix(x, y, yaw) -> np.ndarray:
    M = np.eye(4)
    M[:2, :2] = [[np.cos(yaw), -np.sin(yaw)], [np.sin(yaw), np.cos(yaw)]]
    M[:2, 3] = (x, y)
    return M


def _lh(M_rh) -> np.ndarray:
    return FLIP_Y @ M_rh @ FLIP_Y


def write_bench2drive(scenes: list[Scene], out, *, camera=None, render: bool = True, nan_theta_frames=(),
                      none_speed_frames=(), agent_range_m: float = 60.0) -> Path:
    """Bench2Drive clip folders under ``out``, in CARLA's left-handed frames.

    ``<clip>/anno/%05d.json.gz`` at 10 Hz and ``camera/rgb_front/%05d.jpg`` (world y south, vehicle y
    right, degrees, half extents).

    ``nan_theta_frames`` / ``none_speed_frames`` write NaN ``theta`` / None ``speed`` there, as CARLA does.
    """
    out = Path(out)
    camera = camera or default_camera()
    cam2ego_lh = FLIP_Y @ camera.cam_to_ego @ np.linalg.inv(CV_TO_UE)
    fov = float(np.degrees(2 * np.arctan(camera.width / (2 * camera.K[0, 0]))))
    for scene in scenes:
        clip = f"Synthetic_{scene.scenario}_{scene.name}"
        ticks = list(range(len(scene.ego_poses)))
        images = _render(scene, camera, ticks, render)
        for tick in ticks:
            x, y, yaw = scene.ego_poses[tick]
            ego2world_lh = _lh(_pose_matrix(x, y, yaw))
            ego2world_lh[2, 3] = 0.0
            boxes = [{"class": "ego_vehicle", "id": 0, "location": [x, -y, 0.0],
                      "rotation": [0.0, 0.0, -np.degrees(yaw)], "center": [x, -y, 0.8],
                      "extent": [EGO_LENGTH_M / 2, EGO_WIDTH_M / 2, 0.8],
                      "world2ego": np.linalg.inv(ego2world_lh).tolist(), "speed": float(scene.ego_speed[tick]),
                      "state": "dynamic"}]
            for a in scene.agents:
                ax_, ay_, ayaw = a.poses[tick]
                if np.hypot(ax_ - x, ay_ - y) > agent_range_m:
                    continue
                kind = "walker" if a.category.startswith("human.") else (
                    "vehicle" if a.category.startswith("vehicle.") else "static")
                boxes.append({"class": kind, "id": int(a.track_id.replace("-", "")), "type_id": a.category,
                              "location": [ax_, -ay_, 0.0], "rotation": [0.0, 0.0, -float(np.degrees(ayaw))],
                              "center": [ax_, -ay_, a.height / 2], "extent": [a.length / 2, a.width / 2, a.height / 2],
                              "world2vehicle": np.linalg.inv(_lh(_pose_matrix(ax_, ay_, ayaw))).tolist(),
                              "speed": float(np.hypot(*agent_velocity(a, tick))), "state": "dynamic",
                              "distance": float(np.hypot(ax_ - x, ay_ - y))})
            cmd = route_command(scene, tick)
            anno = {"x": float(x), "y": float(-y), "theta": float(np.pi / 2 - yaw),
                    "speed": float(scene.ego_speed[tick]),
                    "acceleration": [0.0, 0.0, 0.0], "angular_velocity": [0.0, 0.0, 0.0], "throttle": 0.0, "steer": 0.0,
                    "brake": 0.0, "reverse": False, "command_near": ROAD_OPTION[cmd], "x_command_near": float(x),
                    "y_command_near": float(-y), "command_far": ROAD_OPTION[cmd], "weather": "synthetic",
                    "sensors": {"CAM_FRONT": {"location": cam2ego_lh[:3, 3].tolist(), "rotation": [0.0, 0.0, 0.0],
                                              "intrinsic": camera.K.tolist(), "cam2ego": cam2ego_lh.tolist(),
                                              "world2cam": np.linalg.inv(ego2world_lh @ cam2ego_lh).tolist(),
                                              "fov": fov, "image_size_x": camera.width, "image_size_y": camera.height}},
                    "bounding_boxes": boxes}
            if tick in nan_theta_frames:
                anno["theta"] = float("nan")
            if tick in none_speed_frames:
                anno["speed"] = None
            payload = json.dumps(anno, allow_nan=True).encode()
            atomic_write(out / clip / "anno" / f"{tick:05d}.json.gz", gzip.compress(payload, mtime=0))
            if tick in images:
                _write_bytes(out / clip / "camera" / "rgb_front" / f"{tick:05d}.jpg", images[tick])
    return out

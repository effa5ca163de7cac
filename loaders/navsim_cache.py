"""NAVSIM metric caches (``metric_cache.pkl``) read without NAVSIM or nuplan-devkit installed.

NAVSIM's ``run_metric_caching.py`` writes one lzma-compressed pickle of its ``MetricCache`` dataclass per token,
at ``<cache>/<log_name>/<scenario_type>/<token>/metric_cache.pkl``. The pickle goes through the restricted
unpickler: each NAVSIM or nuPlan class it names becomes a light stand-in holding its pickled fields (the
allow-list :data:`STAND_INS`), shapely geometries are rebuilt from their WKB, and any other global is refused
by name, so nothing in the file runs. :func:`scene_record` turns one cache into the fields of
:class:`vatools.metrics.pdms.PDMScene` (global frame, NAVSIM's own PDM-Closed trajectory as the reference):

* ``initial_state``: ``ego_state``'s rear axle (x, y, heading) and its rear-axle velocity and acceleration.
* ``reference``: the cached ``trajectory`` sampled as NAVSIM's ``get_trajectory_as_array`` samples it, at
  ``int((start_s + k * 0.1) * 1e6)`` microseconds, k = 0 ... 40 (the float arithmetic included), linear in
  x, y, velocities, accelerations and steering angle, heading unwrapped; the other columns are 0 as in the
  states nuPlan's interpolation builds.
* ``observation``: ``observation``'s 10 Hz occupancy maps (one per step); each box comes back from its
  polygon (nuPlan's corner order front-left, rear-left, rear-right, front-right); object types and the
  speeds that decide "stopped" from ``unique_objects``. Objects NAVSIM lists as already collided are left
  out (it ignores them). Red-light polygons (``red_light_<connector>``, v2) become ``traffic_lights``.
* ``map_polygons`` from ``drivable_area_map`` (tokens, SemanticMapLayer, polygons), ``route_lane_ids``,
  ``centerline`` from the ``PDMPath``.
* v2: ``human_trajectory`` (the logged plan), ``human_past`` (``past_human_trajectory``'s states),
  ``scene_type``, and ``log_name`` / ``timestamp_us`` for pairing consecutive frames
  (:meth:`MetricCache.previous_token`).
"""

from __future__ import annotations

import csv
import io
import lzma
import math
import pickle
from pathlib import Path

import numpy as np
import shapely

from vatools.errors import DatasetError

from .common import RestrictedUnpickler, StandIn

FILE_NAME = "metric_cache.pkl"
#: NAVSIM pairs a frame with its predecessor in the same log when their start times are this close
ADJACENT_GAP_S = 0.55


class Constructed(StandIn):
    """A stand-in built by calling its class (a ``__reduce__`` with arguments): it keeps ``args``."""

    def __init__(self, *args):
        self.args = args


def _stand_in(module: str, name: str, base: type = StandIn) -> type:
    return type(name, (base,), {"foreign": f"{module}.{name}", "__module__": __name__})


_STATE = "nuplan.common.actor_state.state_representation"
_PDM = "navsim.planning.simulation.planner.pdm_planner"
#: (module, class) of every foreign class a metric cache may hold, and whether pickle calls it with arguments
_FOREIGN = {
    ("navsim.planning.metric_caching.metric_cache", "MetricCache"): StandIn,
    ("navsim.planning.metric_caching.metric_cache", "MapParameters"): StandIn,
    ("navsim.common.dataclasses", "Trajectory"): StandIn,
    ("navsim.common.enums", "SceneFrameType"): Constructed,
    ("nuplan.planning.simulation.trajectory.trajectory_sampling", "TrajectorySampling"): StandIn,
    ("nuplan.planning.simulation.trajectory.interpolated_trajectory", "InterpolatedTrajectory"): Constructed,
    ("nuplan.common.actor_state.ego_state", "EgoState"): StandIn,
    ("nuplan.common.actor_state.car_footprint", "CarFootprint"): StandIn,
    ("nuplan.common.actor_state.vehicle_parameters", "VehicleParameters"): Constructed,
    ("nuplan.common.actor_state.dynamic_car_state", "DynamicCarState"): StandIn,
    (_STATE, "StateSE2"): StandIn, (_STATE, "Point2D"): StandIn, (_STATE, "StateVector2D"): StandIn,
    (_STATE, "TimePoint"): StandIn,
    ("nuplan.common.actor_state.oriented_box", "OrientedBox"): StandIn,
    ("nuplan.common.actor_state.oriented_box", "Dimension"): StandIn,
    ("nuplan.common.actor_state.agent", "Agent"): StandIn,
    ("nuplan.common.actor_state.static_object", "StaticObject"): StandIn,
    ("nuplan.common.actor_state.scene_object", "SceneObjectMetadata"): StandIn,
    ("nuplan.common.actor_state.tracked_objects_types", "TrackedObjectType"): Constructed,
    ("nuplan.common.actor_state.tracked_objects", "TrackedObjects"): StandIn,
    ("nuplan.planning.simulation.observation.observation_type", "DetectionsTracks"): StandIn,
    ("nuplan.common.actor_state.waypoint", "Waypoint"): StandIn,
    ("nuplan.common.actor_state.agent_state", "AgentState"): StandIn,
    ("nuplan.planning.simulation.trajectory.predicted_trajectory", "PredictedTrajectory"): StandIn,
    ("nuplan.common.maps.maps_datatypes", "SemanticMapLayer"): Constructed,
    ("nuplan.common.maps.maps_datatypes", "TrafficLightStatusType"): Constructed,
    ("nuplan.common.maps.maps_datatypes", "TrafficLightStatusData"): StandIn,
    (f"{_PDM}.observation.pdm_observation", "PDMObservation"): StandIn,
    (f"{_PDM}.observation.pdm_occupancy_map", "PDMOccupancyMap"): Constructed,
    (f"{_PDM}.observation.pdm_occupancy_map", "PDMDrivableMap"): Constructed,
    (f"{_PDM}.utils.pdm_path", "PDMPath"): Constructed,
    ("pathlib", "PosixPath"): Constructed, ("pathlib", "WindowsPath"): Constructed,
    ("pathlib", "PurePosixPath"): Constructed,
}
STAND_INS = {key: _stand_in(*key, base=base) for key, base in _FOREIGN.items()}


def _from_wkb(data, *args):
    """Shapely's pickled geometry: rebuilt from its WKB bytes (shapely parses, nothing runs)."""
    if not isinstance(data, (bytes, bytearray)):
        raise pickle.UnpicklingError("a pickled shapely geometry must carry WKB bytes")
    return shapely.from_wkb(bytes(data))


class _CacheUnpickler(RestrictedUnpickler):
    def find_class(self, module, name):
        if (module, name) in (("shapely.io", "from_wkb"), ("shapely", "from_wkb"), ("shapely.wkb", "loads")):
            return _from_wkb
        return super().find_class(module, name)


SEMANTIC_LAYERS = {0: "lane", 1: "intersection", 5: "drivable_area", 11: "lane_connector", 15: "carpark_area",
                   17: "roadblock", 18: "roadblock_connector"}
OBJECT_TYPES = {0: "vehicle", 1: "pedestrian", 2: "bicycle", 3: "traffic_cone", 4: "barrier", 5: "czone_sign",
                6: "generic_object"}
SCENE_TYPES = {0: "original", 1: "synthetic"}
RED_LIGHT = "red_light"
NUM_STATES = 41
DT_S = 0.1


def read_metric_cache(path) -> StandIn:
    """The ``MetricCache`` stand-in of one ``metric_cache.pkl`` (lzma + pickle), read through the allow-list.

    Raises:
        DatasetError: naming the file: missing, a truncated or corrupt lzma stream, a global outside
            :data:`STAND_INS` (named), or not a ``MetricCache``.
    """
    path = Path(path)
    try:
        raw = lzma.decompress(path.read_bytes())
    except FileNotFoundError:
        raise DatasetError("metric cache file not found", path=str(path)) from None
    except (OSError, lzma.LZMAError, EOFError) as exc:
        raise DatasetError(f"not a readable lzma stream ({exc})", path=str(path)) from None
    try:
        cache = _CacheUnpickler(io.BytesIO(raw), stand_ins=STAND_INS).load()
    except pickle.UnpicklingError as exc:
        raise DatasetError(str(exc) if str(exc).startswith("refusing") else f"not a readable pickle ({exc})",
                           path=str(path)) from None
    except (EOFError, ValueError, TypeError, AttributeError, IndexError, KeyError) as exc:
        raise DatasetError(f"not a readable pickle ({type(exc).__name__}: {exc})"[:300], path=str(path)) from None
    if not isinstance(cache, STAND_INS[("navsim.planning.metric_caching.metric_cache", "MetricCache")]):
        raise DatasetError(f"not a NAVSIM MetricCache but {type(cache).__name__}", path=str(path))
    assert isinstance(cache, StandIn)
    return cache


# ------------------------------------------------------------------------------------------ conversion
def _get(obj, name: str, path: str, where: str):
    try:
        return obj.__dict__[name]
    except (AttributeError, KeyError):
        raise DatasetError(f"{where} has no field {name!r}", path=path, field=f"{where}.{name}") from None


def _vector(v, path: str, where: str) -> tuple[float, float]:
    return float(_get(v, "_x", path, where)), float(_get(v, "_y", path, where))


def _enum_value(e, path: str, where: str) -> int:
    args = getattr(e, "args", None)
    if not args:
        raise DatasetError(f"{where} is not a pickled enum member", path=path, field=where)
    return int(args[0])


def _rear_axle(ego, path: str) -> tuple[float, float, float]:
    """NuPlan's ``car_footprint.rear_axle``: cached in the pickle, else the centre moved back by the offset."""
    foot = _get(ego, "_car_footprint", path, "ego_state")
    cached = foot.__dict__.get("rear_axle")
    if cached is not None:
        return float(cached.x), float(cached.y), float(cached.heading)
    centre = _get(foot, "_center", path, "ego_state.car_footprint")
    params = _get(foot, "_vehicle_parameters", path, "ego_state.car_footprint").args
    front, rear = float(params[1]), float(params[2])
    back = (front + rear) / 2 - rear
    h = float(centre.heading)
    return float(centre.x) - back * math.cos(h), float(centre.y) - back * math.sin(h), h


def _ego_row(ego, path: str) -> list[float]:
    """``[time_us, x, y, heading, vx, vy, ax, ay, tire angle]`` of an ``EgoState`` stand-in."""
    x, y, h = _rear_axle(ego, path)
    dyn = _get(ego, "_dynamic_car_state", path, "ego_state")
    vx, vy = _vector(_get(dyn, "_rear_axle_velocity_2d", path, "dynamic_car_state"), path, "velocity")
    ax, ay = _vector(_get(dyn, "_rear_axle_acceleration_2d", path, "dynamic_car_state"), path, "acceleration")
    time_us = int(_get(_get(ego, "_time_point", path, "ego_state"), "time_us", path, "time_point"))
    return [time_us, x, y, h, vx, vy, ax, ay, float(_get(ego, "_tire_steering_angle", path, "ego_state"))]


def _trajectory_rows(trajectory, path: str, where: str) -> np.ndarray:
    states = getattr(trajectory, "args", None)
    if not states or not isinstance(states[0], list) or len(states[0]) < 2:
        raise DatasetError(f"{where} is not an InterpolatedTrajectory of ego states", path=path, field=where)
    return np.array([_ego_row(s, path) for s in states[0]], np.float64)


def sample_reference(rows: np.ndarray, start_us: int) -> np.ndarray:
    """``(41, 11)`` states of a trajectory as NAVSIM's ``get_trajectory_as_array`` samples it.

    ``rows`` are :func:`_ego_row` rows in time order. The sample times are ``int(t * 1e6)`` of
    ``arange(0, 4.1, 0.1) + start_s`` (so a sample may fall 1 µs before the state it aims at), clipped to the
    trajectory; x, y, velocities, accelerations and steering angle are linear in time, the heading is
    unwrapped, interpolated and wrapped back.
    """
    times_s = np.arange(0.0, 4.0 + DT_S, DT_S) + start_us * 1e-6
    times_us = np.clip([int(t * 1e6) for t in times_s], rows[0, 0], rows[-1, 0]).astype(np.float64)
    out = np.zeros((NUM_STATES, 11))
    knots = rows[:, 0]
    for col, src in ((0, 1), (1, 2), (3, 4), (4, 5), (5, 6), (6, 7), (7, 8)):
        out[:, col] = np.interp(times_us, knots, rows[:, src])
    heading = np.interp(times_us, knots, np.unwrap(rows[:, 3]))
    out[:, 2] = (heading + np.pi) % (2 * np.pi) - np.pi          # nuPlan's principal_value
    return out


def _box_of(polygon) -> list[float]:
    """(cx, cy, yaw, length, width) of an oriented box polygon (corners front-left, rear-left, rear-right, ...)."""
    c = np.asarray(polygon.exterior.coords)[:4, :2]
    front_left, rear_left, front_right = c[0], c[1], c[3]
    centre = c.mean(axis=0)
    forward = front_left - rear_left
    return [float(centre[0]), float(centre[1]), float(np.arctan2(forward[1], forward[0])),
            float(np.hypot(*forward)), float(np.hypot(*(front_left - front_right)))]


def _observation(obs, path: str) -> tuple[dict, list]:
    """The 10 Hz boxes of a ``PDMObservation`` stand-in and its red lane connectors per step (id -> polygon)."""
    maps = _get(obs, "_occupancy_maps", path, "observation")
    index = _get(obs, "_global_to_local_idcs", path, "observation")
    unique = _get(obs, "_unique_objects", path, "observation")
    collided = set(map(str, obs.__dict__.get("_collided_track_ids") or []))
    steps = min(len(index), NUM_STATES + 10)
    tokens: list[str] = []
    column: dict[str, int] = {}
    for token in unique:
        if str(token) not in collided:
            column[str(token)] = len(tokens)
            tokens.append(str(token))
    boxes = np.zeros((steps, len(tokens), 5))
    present = np.zeros((steps, len(tokens)), bool)
    red: list[dict[str, object]] = []
    for t in range(steps):
        occupancy = maps[int(index[t])]
        step_tokens, geometries = occupancy.args[0], occupancy.args[1]
        red.append({})
        for k, geom in zip(step_tokens, geometries, strict=True):
            if str(k).startswith(RED_LIGHT):
                red[-1][str(k)[len(RED_LIGHT) + 1:]] = geom
                continue
            j = column.get(str(k))
            if j is not None:
                boxes[t, j] = _box_of(geom)
                present[t, j] = True
    types, speed0 = [], []
    for token in tokens:
        obj = unique[token]
        kind = _enum_value(_get(obj, "_tracked_object_type", path, f"unique_objects[{token!r}]"), path,
                           f"unique_objects[{token!r}].tracked_object_type")
        if kind not in OBJECT_TYPES:
            raise DatasetError(f"object {token!r} has tracked-object type {kind}", path=path, token=token)
        types.append(OBJECT_TYPES[kind])
        velocity = obj.__dict__.get("_velocity")
        speed0.append(math.hypot(*_vector(velocity, path, "velocity")) if velocity is not None else 0.0)
    return {"tokens": tokens, "types": types, "boxes": boxes, "present": present, "speed0": speed0}, red


def _drivable_map(drivable, path: str) -> dict:
    if not getattr(drivable, "args", None) or len(drivable.args) < 3:
        raise DatasetError("drivable_area_map is not a PDMDrivableMap", path=path, field="drivable_area_map")
    tokens, kinds, geometries = drivable.args[:3]
    out: dict[str, dict] = {}
    for token, kind, geom in zip(tokens, kinds, geometries, strict=True):
        layer = SEMANTIC_LAYERS.get(_enum_value(kind, path, "drivable_area_map.map_types"))
        if layer is None or layer == "roadblock_connector":
            raise DatasetError(f"drivable_area_map polygon {token!r} has an unexpected map layer", path=path,
                               field="drivable_area_map")
        out.setdefault(layer, {})[str(token)] = geom
    return out


def scene_record(cache, token: str, path: str = "?") -> dict:
    """The :class:`~vatools.metrics.pdms.PDMScene` fields of a ``MetricCache`` stand-in (see the module doc)."""
    d = cache.__dict__
    ego_row = _ego_row(_get(cache, "ego_state", path, "MetricCache"), path)
    rows = _trajectory_rows(_get(cache, "trajectory", path, "MetricCache"), path, "trajectory")
    observation, red = _observation(_get(cache, "observation", path, "MetricCache"), path)
    route = [str(i) for i in _get(cache, "route_lane_ids", path, "MetricCache")]
    polygons = _drivable_map(_get(cache, "drivable_area_map", path, "MetricCache"), path)
    centerline_states = _get(cache, "centerline", path, "MetricCache").args[0]
    centerline = np.array([[float(s.x), float(s.y)] for s in centerline_states], np.float64)
    record: dict = {"token": token, "initial_state": np.array(ego_row[1:8], np.float64), "agents": [],
              "observation": observation, "map_polygons": polygons, "route_lane_ids": route,
              "centerline": centerline, "reference": sample_reference(rows, int(ego_row[0])),
              "traffic_lights": None, "human_trajectory": None, "human_past": None, "previous_token": None}
    if any(red[:NUM_STATES]):
        # 2 Hz light states held for 0.5 s: the 10 Hz steps 0, 5, ..., 40 carry each frame's red connectors;
        # a red connector beyond the drivable map's 100 m joins its lane connectors (NAVSIM tests its polygon)
        record["traffic_lights"] = [sorted(red[5 * f]) if 5 * f < len(red) else [] for f in range(9)]
        connectors = polygons.setdefault("lane_connector", {})
        for step in red:
            for lid, geom in step.items():
                connectors.setdefault(lid, geom)
    human = d.get("human_trajectory")
    if human is not None:
        record["human_trajectory"] = np.asarray(_get(human, "poses", path, "human_trajectory"), np.float64)
    past = d.get("past_human_trajectory")
    if past is not None:
        past_rows = _trajectory_rows(past, path, "past_human_trajectory")
        if len(past_rows) == 4:
            record["human_past"] = past_rows[:, 1:8]
    if d.get("scene_type") is not None:
        record["scene_type"] = SCENE_TYPES.get(_enum_value(d["scene_type"], path, "scene_type"), "original")
    return record


def _header(cache, path: str) -> tuple[str | None, int | None]:
    """``(log name, start time in µs)`` of an original frame; ``(None, None)`` for a synthetic one or v1."""
    d = cache.__dict__
    time_point = d.get("timepoint")
    if d.get("scene_type") is not None and _enum_value(d["scene_type"], path, "scene_type") != 0:
        return None, None
    return d.get("log_name"), (int(time_point.time_us) if time_point is not None else None)


class MetricCache:
    """A NAVSIM metric-cache folder: ``pdm_scene(token)`` from its ``metric_cache.pkl`` files.

    Tokens are found from ``metadata/*.csv`` (NAVSIM's ``MetricCacheLoader`` index of file paths) when present,
    else by walking ``<log>/<scenario type>/<token>/metric_cache.pkl``; the token is the file's parent folder.
    """

    def __init__(self, root):
        self.root = Path(root)
        if not self.root.is_dir():
            raise DatasetError("metric cache folder not found", path=str(self.root))
        self.paths = self._index()
        self._headers: dict[str, tuple[str | None, int | None]] = {}

    def _index(self) -> dict[str, Path]:
        listed = sorted((self.root / "metadata").glob("*.csv")) if (self.root / "metadata").is_dir() else []
        paths: list[Path] = []
        for meta in listed:
            with open(meta, newline="") as f:
                for row in csv.reader(f):
                    if row and row[0].endswith(FILE_NAME):
                        p = Path(row[0])
                        paths.append(p if p.is_absolute() and p.exists() else self.root / Path(*p.parts[-4:]))
        if not paths:
            paths = sorted(self.root.glob(f"*/*/*/{FILE_NAME}"))
        return {p.parent.name: p for p in paths}

    def tokens(self) -> list[str]:
        """The cached tokens, sorted."""
        return sorted(self.paths)

    def pdm_scene(self, token: str) -> dict | None:
        """The PDMS record of ``token`` (None when it is not cached), ``previous_token`` paired as NAVSIM does."""
        path = self.paths.get(token)
        if path is None:
            return None
        cache = read_metric_cache(path)
        self._headers[token] = _header(cache, str(path))
        record = scene_record(cache, token, str(path))
        record["previous_token"] = self.previous_token(token)
        return record

    def previous_token(self, token: str) -> str | None:
        """The original frame of the same log that starts at most 0.55 s before ``token`` (NAVSIM v2's EC pair).

        NAVSIM's ``infer_start_adjacent_mapping`` pairs consecutive original frames of a log whose start times
        differ by at most 0.55 s; this reads the start times of the log's cached frames once (and keeps them).
        """
        log, time_us = self._header_of(token)
        if log is None or time_us is None:
            return None
        best = None
        for other in self.paths:
            if other == token:
                continue
            other_log, other_us = self._header_of(other, log)
            if other_log == log and other_us is not None and 0 < time_us - other_us <= ADJACENT_GAP_S * 1e6 \
                    and (best is None or other_us > best[1]):
                best = (other, other_us)
        return best[0] if best else None

    def _header_of(self, token: str, log: str | None = None) -> tuple[str | None, int | None]:
        if token not in self._headers:
            path = self.paths[token]
            if log is not None and path.parent.parent.parent.name != log:
                return None, None            # another log's folder: no need to read it
            self._headers[token] = _header(read_metric_cache(path), str(path))
        return self._headers[token]


"""NAVSIM metric-cache pickles written as NAVSIM writes them, for tests (vatools never imports these classes).

Each class below carries NAVSIM's or nuPlan's module path, name, fields and pickling behaviour (plain
``__dict__`` state, ``__slots__`` state, or the ``__reduce__`` arguments the original defines), so that
``pickle`` writes the globals and object graph of NAVSIM's ``MetricCache.dump``. :func:`install` registers the
modules while a test runs; :func:`write_metric_cache` turns a vatools ``PDMScene`` into such a file.
"""

from __future__ import annotations

import lzma
import pickle
import sys
import types
from dataclasses import dataclass
from enum import Enum, IntEnum
from pathlib import Path

import numpy as np
import shapely

from vatools.metrics import pdms
from vatools.metrics.geometry import box_corners
from vatools.metrics.pdms.simulation import EGO_FRONT_M, EGO_REAR_M, EGO_WIDTH_M, REAR_AXLE_TO_CENTER_M


@dataclass
class TimePoint:
    __slots__ = "time_us"
    time_us: int


@dataclass
class StateSE2:
    x: float
    y: float
    heading: float


class StateVector2D:
    __slots__ = "_x", "_y", "_array"

    def __init__(self, x, y):
        self._x, self._y = x, y
        self._array = np.array([x, y], np.float64)


class VehicleParameters:
    def __init__(self, width, front_length, rear_length, cog, wheel_base, name, kind, height=None):
        self.args = (width, front_length, rear_length, cog, wheel_base, name, kind, height)

    def __reduce__(self):
        return self.__class__, self.args


class CarFootprint:
    def __init__(self, rear_axle: StateSE2, params: VehicleParameters):
        c, s = np.cos(rear_axle.heading), np.sin(rear_axle.heading)
        self._center = StateSE2(rear_axle.x + REAR_AXLE_TO_CENTER_M * c, rear_axle.y + REAR_AXLE_TO_CENTER_M * s,
                                rear_axle.heading)
        self._length, self._width, self._height = EGO_FRONT_M + EGO_REAR_M, EGO_WIDTH_M, 1.777
        self._vehicle_parameters = params
        self.rear_axle = rear_axle           # nuPlan's cached_property, filled once NAVSIM has read it


class DynamicCarState:
    def __init__(self, velocity, acceleration):
        self._rear_axle_to_center_dist = REAR_AXLE_TO_CENTER_M
        self._angular_velocity = 0.0
        self._angular_acceleration = 0.0
        self._rear_axle_velocity_2d = StateVector2D(*velocity)
        self._rear_axle_acceleration_2d = StateVector2D(*acceleration)
        self._tire_steering_rate = 0.0


class EgoState:
    def __init__(self, row, time_us: int):
        params = VehicleParameters(EGO_WIDTH_M, EGO_FRONT_M, EGO_REAR_M, 1.67, 3.089, "pacifica", "gen1", 1.777)
        self._car_footprint = CarFootprint(StateSE2(*map(float, row[:3])), params)
        self._dynamic_car_state = DynamicCarState(row[3:5], row[5:7])
        self._tire_steering_angle = float(row[7]) if len(row) > 7 else 0.0
        self._is_in_auto_mode = True
        self._time_point = TimePoint(int(time_us))


class InterpolatedTrajectory:
    def __init__(self, trajectory):
        self._trajectory = trajectory

    def __reduce__(self):
        return self.__class__, (self._trajectory,)


class SceneFrameType(IntEnum):
    ORIGINAL = 0
    SYNTHETIC = 1


class SemanticMapLayer(IntEnum):
    LANE = 0
    INTERSECTION = 1
    DRIVABLE_AREA = 5
    LANE_CONNECTOR = 11
    CARPARK_AREA = 15
    ROADBLOCK = 17


class TrackedObjectType(Enum):
    VEHICLE = 0
    PEDESTRIAN = 1
    BICYCLE = 2
    TRAFFIC_CONE = 3
    BARRIER = 4
    CZONE_SIGN = 5
    GENERIC_OBJECT = 6


class OrientedBox:
    def __init__(self, center, length, width, height):
        self._center, self._length, self._width, self._height = center, length, width, height


class Agent:
    def __init__(self, kind, box, velocity):
        self._metadata = None
        self.instance_token = None
        self._tracked_object_type = kind
        self._box = box
        self._velocity = StateVector2D(*velocity)
        self._angular_velocity = 0.0
        self.predictions = []
        self.past_trajectory = None


class StaticObject:
    def __init__(self, kind, box):
        self._metadata = None
        self.instance_token = None
        self._tracked_object_type = kind
        self._box = box


class PDMOccupancyMap:
    def __init__(self, tokens, geometries, node_capacity=10):
        self._tokens, self._geometries, self._node_capacity = tokens, geometries, node_capacity

    def __reduce__(self):
        return self.__class__, (self._tokens, self._geometries, self._node_capacity)


class PDMDrivableMap(PDMOccupancyMap):
    def __init__(self, tokens, map_types, geometries, node_capacity=10):
        super().__init__(tokens, geometries, node_capacity)
        self._map_types = map_types

    def __reduce__(self):
        return self.__class__, (self._tokens, self._map_types, self._geometries, self._node_capacity)


class PDMObservation:
    def __init__(self, occupancy_maps, unique_objects, collided=()):
        self._sample_interval = 0.1
        self._observation_samples = len(occupancy_maps) - 1
        self._map_radius = 100
        self._observation_sample_res = 1
        self._global_to_local_idcs = list(range(len(occupancy_maps)))
        self._collided_track_ids = list(collided)
        self._red_light_token = "red_light"
        self._occupancy_maps = occupancy_maps
        self._unique_objects = unique_objects
        self._occupancy_maps_tl = None
        self._initialized = True


class PDMPath:
    def __init__(self, discrete_path):
        self._discrete_path = discrete_path

    def __reduce__(self):
        return self.__class__, (self._discrete_path,)


@dataclass
class TrajectorySampling:
    num_poses: int = 8
    time_horizon: float = 4.0
    interval_length: float = 0.5


@dataclass
class Trajectory:
    poses: np.ndarray
    trajectory_sampling: TrajectorySampling


@dataclass
class MapParameters:
    map_root: str
    map_version: str
    map_name: str


@dataclass
class MetricCache:
    file_path: Path
    log_name: str
    timepoint: TimePoint
    scene_type: SceneFrameType
    trajectory: InterpolatedTrajectory
    human_trajectory: Trajectory | None
    past_human_trajectory: InterpolatedTrajectory
    ego_state: EgoState
    observation: PDMObservation
    centerline: PDMPath
    route_lane_ids: list
    drivable_area_map: PDMDrivableMap
    past_detections_tracks: list
    current_tracked_objects: list
    future_tracked_objects: list
    map_parameters: MapParameters


_STATE = "nuplan.common.actor_state.state_representation"
_PDM = "navsim.planning.simulation.planner.pdm_planner"
PATHS = {TimePoint: _STATE, StateSE2: _STATE, StateVector2D: _STATE,
         VehicleParameters: "nuplan.common.actor_state.vehicle_parameters",
         CarFootprint: "nuplan.common.actor_state.car_footprint",
         DynamicCarState: "nuplan.common.actor_state.dynamic_car_state",
         EgoState: "nuplan.common.actor_state.ego_state",
         InterpolatedTrajectory: "nuplan.planning.simulation.trajectory.interpolated_trajectory",
         SceneFrameType: "navsim.common.enums", SemanticMapLayer: "nuplan.common.maps.maps_datatypes",
         TrackedObjectType: "nuplan.common.actor_state.tracked_objects_types",
         OrientedBox: "nuplan.common.actor_state.oriented_box", Agent: "nuplan.common.actor_state.agent",
         StaticObject: "nuplan.common.actor_state.static_object",
         PDMOccupancyMap: f"{_PDM}.observation.pdm_occupancy_map",
         PDMDrivableMap: f"{_PDM}.observation.pdm_occupancy_map",
         PDMObservation: f"{_PDM}.observation.pdm_observation", PDMPath: f"{_PDM}.utils.pdm_path",
         TrajectorySampling: "nuplan.planning.simulation.trajectory.trajectory_sampling",
         Trajectory: "navsim.common.dataclasses", MapParameters: "navsim.planning.metric_caching.metric_cache",
         MetricCache: "navsim.planning.metric_caching.metric_cache"}


def install() -> dict:
    """Register the classes under NAVSIM's / nuPlan's module names; returns what to restore (:func:`restore`)."""
    names = {".".join(p.split(".")[:k]) for p in PATHS.values() for k in range(1, p.count(".") + 2)}
    saved = {n: sys.modules.get(n) for n in names}
    for name in sorted(names):
        sys.modules[name] = types.ModuleType(name)
    for cls, name in PATHS.items():
        cls.__module__ = name
        setattr(sys.modules[name], cls.__qualname__, cls)
    return saved


def restore(saved: dict) -> None:
    for name, module in saved.items():
        if module is None:
            sys.modules.pop(name, None)
        else:
            sys.modules[name] = module


LAYER = {"lane": SemanticMapLayer.LANE, "intersection": SemanticMapLayer.INTERSECTION,
         "drivable_area": SemanticMapLayer.DRIVABLE_AREA, "lane_connector": SemanticMapLayer.LANE_CONNECTOR,
         "carpark_area": SemanticMapLayer.CARPARK_AREA, "roadblock": SemanticMapLayer.ROADBLOCK}


def _box_polygon(box) -> shapely.Polygon:
    # nuPlan's OrientedBox.geometry: corners front-left, rear-left, rear-right, front-right
    rr, fr, fl, rl = box_corners(*box)     # vatools' order: rear-right, front-right, front-left, rear-left
    return shapely.Polygon([fl, rl, rr, fr])


def metric_cache_of(scene: pdms.PDMScene, *, t0_us: int, log_name: str, scene_type=SceneFrameType.ORIGINAL,
                    steps: int = 51, path: str = "cache/metric_cache.pkl") -> MetricCache:
    """A NAVSIM ``MetricCache`` holding ``scene`` (its reference must be set) as NAVSIM's caching would."""
    obs = pdms.interpolate_agents(scene.agents, scene.token)
    area = pdms.AreaMap.build(scene.map_polygons, scene.token)
    polygons = {i: p for i, p, layer in zip(area.ids, area.polygons, area.layers, strict=True)
                if layer == "lane_connector"}
    red_steps = [[] for _ in range(steps)]
    for f, frame in enumerate(scene.traffic_lights or []):
        ids = [i for i, r in frame.items() if r] if isinstance(frame, dict) else list(frame)
        for k in range(5 * f, min(5 * f + 5, steps)):
            red_steps[k] = [i for i in ids if i in scene.route_lane_ids]
    maps = []
    for t in range(steps):
        here = np.flatnonzero(obs.present[t])
        tokens = [str(obs.tokens[a]) for a in here] + [f"red_light_{i}" for i in red_steps[t]]
        geoms = [_box_polygon(obs.boxes[t, a]) for a in here] + [polygons[i] for i in red_steps[t]]
        maps.append(PDMOccupancyMap(tokens, np.array(geoms, dtype=object)))
    unique = {}
    for a, token in enumerate(obs.tokens):
        first = int(np.argmax(obs.present[:, a]))
        cx, cy, yaw, length, width = obs.boxes[first, a]
        box = OrientedBox(StateSE2(cx, cy, yaw), length, width, 1.5)
        kind = TrackedObjectType[str(obs.types[a]).upper()]
        if obs.is_agent[a]:
            unique[str(token)] = Agent(kind, box, (0.0, 0.0) if obs.stopped[a] else (1.0, 0.0))
        else:
            unique[str(token)] = StaticObject(kind, box)
    ref = np.asarray(scene.reference)
    trajectory = InterpolatedTrajectory([EgoState(ref[k], t0_us + 100_000 * k) for k in range(len(ref))])
    line = np.asarray(scene.centerline, np.float64)
    heading = np.arctan2(*np.diff(line, axis=0).T[::-1])
    centerline = PDMPath([StateSE2(float(x), float(y), float(h)) for (x, y), h in
                          zip(line, np.append(heading, heading[-1]), strict=True)])
    drivable = PDMDrivableMap(list(area.ids), [LAYER[str(layer)] for layer in area.layers],
                              np.array(area.polygons, dtype=object))
    human = None if scene.human_trajectory is None else Trajectory(
        np.asarray(scene.human_trajectory, np.float32), TrajectorySampling())
    past_rows = scene.human_past if scene.human_past is not None else np.repeat(
        np.asarray(scene.initial_state)[None], 4, axis=0)
    past = InterpolatedTrajectory([EgoState(past_rows[k], t0_us - 500_000 * (3 - k)) for k in range(4)])
    return MetricCache(Path(path), log_name, TimePoint(t0_us), scene_type, trajectory, human, past,
                       EgoState(scene.initial_state, t0_us), PDMObservation(maps, unique), centerline,
                       list(scene.route_lane_ids), drivable, [], [], [], MapParameters("maps", "v1", "synthetic"))


def write_metric_cache(root, scene: pdms.PDMScene, **kwargs) -> Path:
    """``root/<log>/<type>/<token>/metric_cache.pkl`` of ``scene`` (lzma, as ``MetricCache.dump``)."""
    path = Path(root) / kwargs["log_name"] / "unknown" / scene.token / "metric_cache.pkl"
    path.parent.mkdir(parents=True, exist_ok=True)
    cache = metric_cache_of(scene, path=str(path), **kwargs)
    path.write_bytes(lzma.compress(pickle.dumps(cache, protocol=pickle.HIGHEST_PROTOCOL), preset=0))
    return path

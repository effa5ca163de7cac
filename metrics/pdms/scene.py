"""PDMS inputs: protocol constants, the scene record, the per-scene result, GT and map preprocessing.

The GT objects' 2 Hz frames become 10 Hz boxes as NAVSIM's metric cache does, and map polygons are
typed by layer.

Frames: everything global (map frame, metres, radians); ego poses are rear-axle poses. Agent frames come at
2 Hz from t = 0 to 5 s and are interpolated to 10 Hz per track as NAVSIM's metric cache does (heading
unwrapped; present only between a track's first and last observation; a track seen once is present at all
51 steps; size, type and velocity of its first observation).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field

import numpy as np
import shapely
from shapely.geometry import Polygon

from .. import protocols
from ..errors import MetricError
from .simulation import wrap

PROTOCOLS = protocols.names("pdms")
DEFAULT_PROTOCOL = protocols.default("pdms")

AGENT_FRAME_DT_S = 0.5
AGENT_FRAMES = 11                 # 0 ... 5 s at 2 Hz
OBSERVATION_STEPS = 51            # 0 ... 5 s at 10 Hz
MAP_LAYERS = ("roadblock", "lane", "lane_connector", "intersection", "carpark_area")
DRIVABLE_LAYERS = ("roadblock", "intersection", "carpark_area", "drivable_area")
LANE_LAYERS = ("lane", "lane_connector")
#: NAVSIM object types; the first three are nuPlan's AGENT_TYPES (collisions with them give NC = 0).
AGENT_TYPES = ("vehicle", "pedestrian", "bicycle")
OBJECT_TYPES = AGENT_TYPES + ("traffic_cone", "barrier", "czone_sign", "generic_object")
STOPPED_TRACK_SPEED = 5e-2
AHEAD_RAD, BEHIND_RAD = np.deg2rad(30.0), np.deg2rad(150.0)
TTC_OFFSETS = (0, 3, 6, 9)
COLLISION_TYPES = ("stopped_ego", "stopped_track", "active_rear", "active_front", "active_lateral")
#: PDMResults column order of NAVSIM's CSV (after token and valid).
RESULT_COLUMNS = ("no_at_fault_collisions", "drivable_area_compliance", "ego_progress",
                  "time_to_collision_within_bound", "comfort", "driving_direction_compliance", "score")


def load_pdms_protocol(name: str = DEFAULT_PROTOCOL) -> dict:
    """The constants of a named PDMS protocol (``metrics/protocols/pdms/<name>.json``)."""
    return protocols.load("pdms", name)


@dataclass
class AgentFrame:
    """GT objects of one 2 Hz frame (global frame): ``(A,)`` arrays; ``types`` from :data:`OBJECT_TYPES`."""

    track_ids: np.ndarray
    types: np.ndarray
    x: np.ndarray
    y: np.ndarray
    yaw: np.ndarray
    length: np.ndarray
    width: np.ndarray
    vx: np.ndarray
    vy: np.ndarray

    @classmethod
    def coerce(cls, frame, token: str, index: int) -> AgentFrame:
        """An :class:`AgentFrame` from itself or a mapping with its field names."""
        if isinstance(frame, AgentFrame):
            return frame
        if not isinstance(frame, Mapping):
            raise MetricError(f"scene {token!r}: agents[{index}] must be an AgentFrame or a mapping")
        missing = [f for f in cls.__dataclass_fields__ if f not in frame]
        if missing:
            raise MetricError(f"scene {token!r}: agents[{index}] lacks {missing}")
        return cls(**{f: frame[f] for f in cls.__dataclass_fields__})


@dataclass
class PDMScene:
    """One scene's scoring inputs (see the module docstring for frames).

    ``map_polygons`` maps a layer of :data:`MAP_LAYERS` to polygons (shapely or WKT), either a mapping
    id -> polygon or a list (ids ``"<layer>:<i>"``). ``route_lane_ids`` are the ids of on-route lane and
    lane-connector polygons. ``reference`` is the PDM-Closed trajectory as ``(41, 11)`` states (it is simulated
    like the agent's plan); None computes it with :func:`.reference.pdm_closed_reference`.
    """

    token: str
    initial_state: np.ndarray
    agents: Sequence
    map_polygons: Mapping
    route_lane_ids: Sequence[str]
    centerline: np.ndarray
    reference: np.ndarray | None = None
    speed_limit_mps: float | None = None

    @classmethod
    def coerce(cls, scene) -> PDMScene:
        """A ``PDMScene`` from itself or from a mapping with its field names.

        Mappings are what dataset loaders return: they hand over raw records and never import the scorer.
        """
        if isinstance(scene, PDMScene):
            return scene
        if not isinstance(scene, Mapping):
            raise MetricError(f"a PDMS scene must be a PDMScene or a mapping, got {type(scene).__name__}")
        names = [f for f in cls.__dataclass_fields__]
        missing = [f for f in names[:6] if f not in scene]
        unknown = sorted(set(scene) - set(names))
        if missing or unknown:
            raise MetricError(f"scene {scene.get('token', '?')!r}: PDMS record lacks {missing} / has unknown "
                              f"fields {unknown}")
        return cls(**scene)


@dataclass
class PDMSResult:
    """Per-scene PDMS with every sub-score and what decided it (steps are 10 Hz indices 0..40)."""

    token: str
    valid: bool = True
    no_at_fault_collisions: float = float("nan")
    drivable_area_compliance: float = float("nan")
    ego_progress: float = float("nan")
    time_to_collision_within_bound: float = float("nan")
    comfort: float = float("nan")
    driving_direction_compliance: float = float("nan")
    score: float = float("nan")
    gate: str | None = None
    collision_step: int | None = None
    collision_track: str | None = None
    collision_type: str | None = None
    ttc_step: int | None = None
    off_road_step: int | None = None
    comfort_failed: tuple[str, ...] = ()
    progress_m: float = float("nan")
    reference_progress_m: float = float("nan")
    error: str | None = None
    states: np.ndarray | None = field(default=None, repr=False)

    def row(self) -> dict:
        """NAVSIM's CSV row: token, valid, then :data:`RESULT_COLUMNS`."""
        return {"token": self.token, "valid": self.valid, **{c: getattr(self, c) for c in RESULT_COLUMNS}}


@dataclass
class Observation:
    """GT boxes at 10 Hz: ``boxes (51, A, 5)`` = (cx, cy, yaw, length, width), ``present (51, A)``."""

    tokens: np.ndarray
    types: np.ndarray
    is_agent: np.ndarray
    stopped: np.ndarray
    boxes: np.ndarray
    present: np.ndarray
    velocity0: np.ndarray | None = None   # (A, 2) global velocity in the t = 0 frame (NaN if absent then)


def interpolate_agents(frames: Sequence, token: str = "?") -> Observation:
    """NAVSIM's metric-cache interpolation of 2 Hz GT frames (0 ... 5 s) to 51 steps at 10 Hz."""
    frames = [AgentFrame.coerce(f, token, i) for i, f in enumerate(frames)]
    if len(frames) != AGENT_FRAMES:
        raise MetricError(f"scene {token!r}: agents must be {AGENT_FRAMES} frames at 2 Hz (0 ... 5 s), "
                         f"got {len(frames)}")
    tracks: dict[str, list] = {}
    first: dict[str, tuple] = {}
    velocity0: dict[str, tuple] = {}
    for i, f in enumerate(frames):
        n = len(f.track_ids)
        for name in AgentFrame.__dataclass_fields__:
            if len(getattr(f, name)) != n:
                raise MetricError(f"scene {token!r}: agents[{i}].{name} has {len(getattr(f, name))} entries, "
                                 f"track_ids has {n}")
        for j in range(n):
            tid = str(f.track_ids[j])
            state = (i * AGENT_FRAME_DT_S, float(f.x[j]), float(f.y[j]), float(f.yaw[j]))
            if not np.isfinite(state[1:]).all():
                raise MetricError(f"scene {token!r}: agents[{i}] track {tid!r} has a non-finite pose")
            tracks.setdefault(tid, []).append(state)
            if i == 0:
                velocity0[tid] = (float(f.vx[j]), float(f.vy[j]))
            if tid not in first:
                kind = str(f.types[j])
                if kind not in OBJECT_TYPES:
                    raise MetricError(f"scene {token!r}: agents[{i}] track {tid!r} has type {kind!r}; "
                                     f"expected one of {OBJECT_TYPES}")
                first[tid] = (kind, float(f.length[j]), float(f.width[j]), float(np.hypot(f.vx[j], f.vy[j])))
    ids = list(tracks)
    t = np.arange(OBSERVATION_STEPS) * 0.1
    boxes = np.zeros((OBSERVATION_STEPS, len(ids), 5))
    present = np.zeros((OBSERVATION_STEPS, len(ids)), bool)
    for a, tid in enumerate(ids):
        obs = np.array(sorted(tracks[tid]))
        _, length, width, _ = first[tid]
        boxes[:, a, 3], boxes[:, a, 4] = length, width
        if len(obs) == 1:
            boxes[:, a, :3] = obs[0, 1:]
            present[:, a] = True
            continue
        yaw = np.unwrap(obs[:, 3])
        boxes[:, a, 0] = np.interp(t, obs[:, 0], obs[:, 1])
        boxes[:, a, 1] = np.interp(t, obs[:, 0], obs[:, 2])
        boxes[:, a, 2] = wrap(np.interp(t, obs[:, 0], yaw))
        present[:, a] = (t >= obs[0, 0] - 1e-9) & (t <= obs[-1, 0] + 1e-9)
    types = np.array([first[i][0] for i in ids], dtype=object)
    is_agent = np.isin(types, AGENT_TYPES)
    stopped = ~is_agent | (np.array([first[i][3] for i in ids]) <= STOPPED_TRACK_SPEED)
    v0 = np.array([velocity0.get(i, (np.nan, np.nan)) for i in ids], np.float64).reshape(-1, 2)
    return Observation(np.array(ids, dtype=object), types, is_agent, stopped, boxes, present, v0)


@dataclass
class AreaMap:
    """Typed map polygons with ids; point tests are strict-interior (shapely ``contains_xy``)."""

    polygons: list
    layers: np.ndarray
    ids: np.ndarray

    @classmethod
    def build(cls, map_polygons: Mapping, token: str = "?") -> AreaMap:
        """Typed polygons from ``{layer: {id: polygon or WKT}}`` (or lists); refuses unknown layers."""
        polys, layers, ids = [], [], []
        for layer, items in (map_polygons or {}).items():
            if layer not in MAP_LAYERS + ("drivable_area",):
                raise MetricError(f"scene {token!r}: unknown map layer {layer!r}; expected one of {MAP_LAYERS}")
            pairs = items.items() if isinstance(items, Mapping) else ((f"{layer}:{i}", p) for i, p in
                                                                       enumerate(items))
            for pid, poly in pairs:
                try:
                    geom = shapely.from_wkt(poly) if isinstance(poly, str) else poly
                except shapely.errors.GEOSException as exc:
                    raise MetricError(f"scene {token!r}: map_polygons[{layer!r}] entry {pid!r} is not valid WKT "
                                      f"({exc})") from None
                if not isinstance(geom, (Polygon, shapely.MultiPolygon)) or geom.is_empty:
                    raise MetricError(f"scene {token!r}: map_polygons[{layer!r}] entry {pid!r} is not a polygon")
                shapely.prepare(geom)
                polys.append(geom)
                layers.append(layer)
                ids.append(str(pid))
        if not any(layer in DRIVABLE_LAYERS for layer in layers):
            raise MetricError(f"scene {token!r}: the map has no drivable polygons (roadblock, intersection or "
                             "carpark_area)")
        return cls(polys, np.array(layers, dtype=object), np.array(ids, dtype=object))

    def contains(self, points: np.ndarray, select: np.ndarray) -> np.ndarray:
        """``(n_selected, ...)`` whether each point ``(..., 2)`` is strictly inside each selected polygon."""
        pts = np.asarray(points, np.float64)
        out = np.zeros((int(select.sum()),) + pts.shape[:-1], bool)
        for row, i in enumerate(np.flatnonzero(select)):
            out[row] = shapely.contains_xy(self.polygons[i], pts[..., 0], pts[..., 1])
        return out



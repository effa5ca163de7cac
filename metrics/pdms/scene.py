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
#: NAVSIM v2's (main) column order: the four multipliers, the five weighted sub-scores, then the EPDMS.
V2_MULTIPLIERS = ("no_at_fault_collisions", "drivable_area_compliance", "driving_direction_compliance",
                  "traffic_light_compliance")
V2_WEIGHTED = ("ego_progress", "time_to_collision_within_bound", "lane_keeping", "history_comfort",
               "two_frame_extended_comfort")
V2_RESULT_COLUMNS = V2_MULTIPLIERS + V2_WEIGHTED + ("score",)
#: v2 scene types: ORIGINAL frames are scored in stage one (and get the human filter), SYNTHETIC in stage two
SCENE_TYPES = ("original", "synthetic")
TRAFFIC_LIGHT_FRAMES = 9          # 0 ... 4 s at 2 Hz, each held for 0.5 s at 10 Hz
HUMAN_PAST_FRAMES = 4             # -1.5, -1.0, -0.5, 0 s at 2 Hz (NavSimScenario.get_ego_past_trajectory)


def result_columns(protocol: dict) -> tuple[str, ...]:
    """The per-scene columns of ``protocol``'s NAVSIM version (:data:`RESULT_COLUMNS` or v2's)."""
    return V2_RESULT_COLUMNS if protocol.get("navsim_version", 1) == 2 else RESULT_COLUMNS


def epdms(metrics: Mapping, weights: Mapping) -> float:
    """NAVSIM v2's per-scene score from its sub-scores (``compute_final_scores``), in NAVSIM's operation order.

    ``NC * DAC * DDC * TLC * sum(w_i m_i) / sum(w_i)`` over :data:`V2_WEIGHTED`; a NaN EC (no predecessor frame
    was scored, one-stage) drops its value and its weight, so the sum is over 14 instead of 16.
    """
    used = [(float(weights[k]), float(metrics[k])) for k in V2_WEIGHTED
            if not (k == "two_frame_extended_comfort" and np.isnan(metrics[k]))]
    weighted = sum(w * m for w, m in used) / sum(w for w, _ in used)
    gate = 1.0
    for k in V2_MULTIPLIERS:
        gate *= float(metrics[k])
    return gate * weighted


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
    traffic_lights: Sequence | None = None
    human_trajectory: np.ndarray | None = None
    human_past: np.ndarray | None = None
    previous_token: str | None = None
    scene_type: str = "original"
    observation: Mapping | None = None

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
    traffic_light_compliance: float = float("nan")
    lane_keeping: float = float("nan")
    history_comfort: float = float("nan")
    two_frame_extended_comfort: float = float("nan")
    #: v2's human filter: the sub-scores set to 1 because the logged human fails them too; None = not applied
    forgiven: tuple[str, ...] | None = None
    red_light_step: int | None = None
    lane_departure_step: int | None = None
    #: v2 two-stage weights: the ego's rear axle at t = 0 and the plan's last pose, global (x, y)
    start_point: tuple[float, float] | None = None
    plan_endpoint: tuple[float, float] | None = None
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

    def row(self, columns: Sequence[str] = RESULT_COLUMNS) -> dict:
        """NAVSIM's CSV row: token, valid, then ``columns`` (v1's :data:`RESULT_COLUMNS` by default)."""
        return {"token": self.token, "valid": self.valid, **{c: getattr(self, c) for c in columns}}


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


def observation_from_boxes(record: Mapping, token: str = "?") -> Observation:
    """An :class:`Observation` from 10 Hz boxes (``PDMScene.observation``), padded to 51 steps by holding the last.

    Steps past the record (NAVSIM v2's observation spans the 41 plan steps) keep the last boxes and presence;
    v2 never reads them (TTC looks at most 0.9 s past step 31).
    """
    missing = [k for k in ("tokens", "types", "boxes", "present", "speed0") if k not in record]
    if missing:
        raise MetricError(f"scene {token!r}: observation lacks {missing}")
    boxes = np.asarray(record["boxes"], np.float64)
    present = np.asarray(record["present"], bool)
    tokens = np.array([str(t) for t in record["tokens"]], dtype=object)
    types = np.array([str(t) for t in record["types"]], dtype=object)
    a = len(tokens)
    if boxes.ndim != 3 or boxes.shape[1:] != (a, 5) or present.shape != boxes.shape[:2] or len(boxes) < 41 \
            or len(types) != a or len(record["speed0"]) != a:
        raise MetricError(f"scene {token!r}: observation needs boxes (T >= 41, {a}, 5), present (T, {a}) and "
                          f"{a} types and speeds, got boxes {boxes.shape}, present {present.shape}")
    unknown = sorted(set(types) - set(OBJECT_TYPES))
    if unknown:
        raise MetricError(f"scene {token!r}: observation has object types {unknown}; expected {OBJECT_TYPES}")
    if not np.isfinite(boxes[present]).all():
        raise MetricError(f"scene {token!r}: observation has a non-finite box")
    if len(boxes) < OBSERVATION_STEPS:
        pad = OBSERVATION_STEPS - len(boxes)
        boxes = np.concatenate([boxes, np.repeat(boxes[-1:], pad, axis=0)])
        present = np.concatenate([present, np.repeat(present[-1:], pad, axis=0)])
    is_agent = np.isin(types, AGENT_TYPES)
    stopped = ~is_agent | (np.asarray(record["speed0"], np.float64) <= STOPPED_TRACK_SPEED)
    return Observation(tokens, types, is_agent, stopped, boxes[:OBSERVATION_STEPS], present[:OBSERVATION_STEPS])


def interpolate_agents(frames: Sequence, token: str = "?") -> Observation:
    """NAVSIM's metric-cache interpolation of 2 Hz GT frames (0 ... 5 s) to 51 steps at 10 Hz.

    Vectorised over tracks: the frames become ``(11, A)`` tables (tracks in order of first appearance), and
    each 10 Hz step reads the observations either side of it, with ``np.interp``'s arithmetic (clamped
    outside a track's span, exact at an observation) so the boxes equal a per-track ``np.interp``.
    """
    frames = [AgentFrame.coerce(f, token, i) for i, f in enumerate(frames)]
    if len(frames) != AGENT_FRAMES:
        raise MetricError(f"scene {token!r}: agents must be {AGENT_FRAMES} frames at 2 Hz (0 ... 5 s), "
                         f"got {len(frames)}")
    for i, f in enumerate(frames):
        n = len(f.track_ids)
        for name in AgentFrame.__dataclass_fields__:
            if len(getattr(f, name)) != n:
                raise MetricError(f"scene {token!r}: agents[{i}].{name} has {len(getattr(f, name))} entries, "
                                 f"track_ids has {n}")

    def joined(name, dtype=np.float64):
        return np.concatenate([np.asarray(getattr(f, name), dtype).reshape(-1) for f in frames])
    ids = np.concatenate([np.asarray([str(t) for t in f.track_ids], str).reshape(-1) for f in frames])
    frame_of = np.repeat(np.arange(AGENT_FRAMES), [len(f.track_ids) for f in frames])
    pose = np.stack([joined("x"), joined("y"), joined("yaw")], -1)
    bad = ~np.isfinite(pose).all(-1)
    if bad.any():
        j = int(np.argmax(bad))
        raise MetricError(f"scene {token!r}: agents[{int(frame_of[j])}] track {str(ids[j])!r} has a non-finite "
                          "pose")
    # columns: tracks in order of first appearance
    unique, first_row, inverse = np.unique(ids, return_index=True, return_inverse=True)
    rank = np.empty(len(unique), np.int64)
    rank[np.argsort(first_row, kind="stable")] = np.arange(len(unique))
    cols = rank[inverse]
    A = len(unique)
    slot = frame_of * max(A, 1) + cols
    if len(np.unique(slot)) != len(slot):
        _, where, counts = np.unique(slot, return_index=True, return_counts=True)
        j = int(where[np.argmax(counts > 1)])
        raise MetricError(f"scene {token!r}: agents[{int(frame_of[j])}] lists track {str(ids[j])!r} twice")
    head = np.sort(first_row)                          # each track's first observation, in column order
    types = np.concatenate([np.asarray(f.types, object).reshape(-1) for f in frames])[head]
    known = np.isin(types.astype(str), OBJECT_TYPES)
    if not known.all():
        j = int(head[np.argmin(known)])
        raise MetricError(f"scene {token!r}: agents[{int(frame_of[j])}] track {str(ids[j])!r} has type "
                          f"{str(types[~known][0])!r}; expected one of {OBJECT_TYPES}")
    kind = np.array([str(t) for t in types], object)
    size = np.stack([joined("length"), joined("width")], -1)[head]
    vx, vy = joined("vx"), joined("vy")
    speed0 = np.hypot(vx, vy)[head]
    seen = np.zeros((AGENT_FRAMES, A), bool)
    seen[frame_of, cols] = True
    table = np.zeros((AGENT_FRAMES, A, 3))
    table[frame_of, cols] = pose
    v0 = np.full((A, 2), np.nan)
    now = frame_of == 0
    v0[cols[now]] = np.stack([vx[now], vy[now]], -1)
    frame_t = np.arange(AGENT_FRAMES) * AGENT_FRAME_DT_S
    t = np.arange(OBSERVATION_STEPS) * 0.1
    # the track's observations either side of each step: the last seen frame at or before it, the next after it
    index = np.where(seen, np.arange(AGENT_FRAMES)[:, None], -1)
    last_seen = np.maximum.accumulate(index, axis=0)                                 # (11, A)
    later = np.where(seen, np.arange(AGENT_FRAMES)[:, None], AGENT_FRAMES)
    next_seen = np.minimum.accumulate(later[::-1], axis=0)[::-1]                     # first seen at or after
    first = next_seen[0]
    final = last_seen[-1]
    at = np.searchsorted(frame_t, t, side="right") - 1                               # frame at or before t
    left = last_seen[at]                                                             # (51, A), -1: none yet
    right = np.concatenate([next_seen[1:], np.full((1, A), AGENT_FRAMES)])[at]       # first seen after `at`
    # heading unwrapped along each track's observations: repeated (filled) values leave np.unwrap's steps alone
    filled = table[np.maximum(last_seen, first[None, :].clip(max=AGENT_FRAMES - 1)), np.arange(A)]
    filled[..., 2] = np.unwrap(filled[..., 2], axis=0)
    before = left < 0
    after = right >= AGENT_FRAMES
    li = np.where(before, first, left).clip(0, AGENT_FRAMES - 1)
    ri = np.where(after, final, right).clip(0, AGENT_FRAMES - 1)
    cols = np.arange(A)[None, :]
    y_left, y_right = filled[li, cols], filled[ri, cols]
    x_left, x_right = frame_t[li], frame_t[ri]
    with np.errstate(invalid="ignore", divide="ignore"):
        slope = (y_right - y_left) / (x_right - x_left)[..., None]
        value = slope * (t[:, None] - x_left)[..., None] + y_left
    exact = before | after | (t[:, None] == x_left)      # clamped, or on an observation: np.interp's fp value
    boxes = np.zeros((OBSERVATION_STEPS, A, 5))
    boxes[..., :3] = np.where(exact[..., None], y_left, value)
    once = seen.sum(0) == 1
    boxes[:, ~once, 2] = wrap(boxes[:, ~once, 2])    # a track seen once keeps its pose as given
    boxes[..., 3:] = size[None]
    present = (t[:, None] >= frame_t[first.clip(max=AGENT_FRAMES - 1)] - 1e-9) & \
              (t[:, None] <= frame_t[final.clip(min=0)] + 1e-9)
    present[:, once] = True
    ids = np.array([str(t) for t in unique[np.argsort(rank)]], dtype=object)
    types = kind
    is_agent = np.isin(types, AGENT_TYPES)
    stopped = ~is_agent | (speed0 <= STOPPED_TRACK_SPEED)
    return Observation(ids, types, is_agent, stopped, boxes, present, v0)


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



"""NAVSIM PDM Score v1 (PDMS) from plain arrays and polygons: no nuplan-devkit, no metric cache.

Per scene, the submitted plan (8 ego-frame poses at 0.5 s) and the PDM-Closed reference are interpolated to
10 Hz, tracked by the LQR + bicycle model (:mod:`vatools.metrics.pdms_simulation`) and scored together
(index 0 = reference, 1 = agent; only the agent is reported, the reference normalises ego progress):

    PDMS = NC * DAC * (5 EP + 5 TTC + 2 C) / 12

* NC  no at-fault collision {0, 0.5, 1}: ego box vs GT boxes at every step 0..40 (touching counts); the
  collision type (stopped ego / stopped track / rear / front / lateral) decides fault; 0.5 for static objects.
* DAC drivable-area compliance {0, 1}: all 4 corners inside some roadblock / intersection / carpark polygon
  at every step (strict interior).
* TTC {0, 1}: the ego box pushed 0, 0.3, 0.6, 0.9 s ahead at its speed vs GT boxes at those times.
* C   comfort {0, 1}: :func:`~vatools.metrics.pdms_comfort.comfort_checks`.
* EP  ego progress [0, 1]: box-centre progress along the route centerline, masked by NC * DAC, divided by the
  best of (reference, agent) when that exceeds the protocol threshold (5 m in v1.1, 0.1 m in v1.0).
* DDC driving-direction compliance (reported, weight 0 in v1).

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
from shapely.geometry import LineString, Polygon

from .geometry import box_corners, boxes_overlap
from .pdms_comfort import COMFORT_CHECKS, comfort_checks
from .pdms_simulation import (EGO_LENGTH_M, EGO_WIDTH_M, HEADING, NUM_STATES, REAR_AXLE_TO_CENTER_M, VX, VY, X,
                              Y, check_initial_state, check_plan, ego_corners, interpolate_trajectory, simulate,
                              wrap)
from .protocol_files import load_protocol

PROTOCOLS = ("navsim_v1.1", "navsim_v1.0")
DEFAULT_PROTOCOL = "navsim_v1.1"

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
    return load_protocol(name, PROTOCOLS, "PDMS", subdir="pdms")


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
    def coerce(cls, frame, token: str, index: int) -> "AgentFrame":
        if isinstance(frame, AgentFrame):
            return frame
        if not isinstance(frame, Mapping):
            raise ValueError(f"scene {token!r}: agents[{index}] must be an AgentFrame or a mapping")
        missing = [f for f in cls.__dataclass_fields__ if f not in frame]
        if missing:
            raise ValueError(f"scene {token!r}: agents[{index}] lacks {missing}")
        return cls(**{f: frame[f] for f in cls.__dataclass_fields__})


@dataclass
class PDMScene:
    """One scene's scoring inputs (see the module docstring for frames).

    ``map_polygons`` maps a layer of :data:`MAP_LAYERS` to polygons (shapely or WKT), either a mapping
    id -> polygon or a list (ids ``"<layer>:<i>"``). ``route_lane_ids`` are the ids of on-route lane and
    lane-connector polygons. ``reference`` is the PDM-Closed trajectory as ``(41, 11)`` states (it is simulated
    like the agent's plan); None computes it with :func:`vatools.metrics.pdms_reference.pdm_closed_reference`.
    """

    token: str
    initial_state: np.ndarray
    agents: Sequence
    map_polygons: Mapping
    route_lane_ids: Sequence[str]
    centerline: np.ndarray
    reference: np.ndarray | None = None
    speed_limit_mps: float | None = None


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


# ----------------------------------------------------------------------------------------------- inputs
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
        raise ValueError(f"scene {token!r}: agents must be {AGENT_FRAMES} frames at 2 Hz (0 ... 5 s), "
                         f"got {len(frames)}")
    tracks: dict[str, list] = {}
    first: dict[str, tuple] = {}
    velocity0: dict[str, tuple] = {}
    for i, f in enumerate(frames):
        n = len(f.track_ids)
        for name in AgentFrame.__dataclass_fields__:
            if len(getattr(f, name)) != n:
                raise ValueError(f"scene {token!r}: agents[{i}].{name} has {len(getattr(f, name))} entries, "
                                 f"track_ids has {n}")
        for j in range(n):
            tid = str(f.track_ids[j])
            state = (i * AGENT_FRAME_DT_S, float(f.x[j]), float(f.y[j]), float(f.yaw[j]))
            if not np.isfinite(state[1:]).all():
                raise ValueError(f"scene {token!r}: agents[{i}] track {tid!r} has a non-finite pose")
            tracks.setdefault(tid, []).append(state)
            if i == 0:
                velocity0[tid] = (float(f.vx[j]), float(f.vy[j]))
            if tid not in first:
                kind = str(f.types[j])
                if kind not in OBJECT_TYPES:
                    raise ValueError(f"scene {token!r}: agents[{i}] track {tid!r} has type {kind!r}; "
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
    def build(cls, map_polygons: Mapping, token: str = "?") -> "AreaMap":
        polys, layers, ids = [], [], []
        for layer, items in (map_polygons or {}).items():
            if layer not in MAP_LAYERS + ("drivable_area",):
                raise ValueError(f"scene {token!r}: unknown map layer {layer!r}; expected one of {MAP_LAYERS}")
            pairs = items.items() if isinstance(items, Mapping) else ((f"{layer}:{i}", p) for i, p in
                                                                       enumerate(items))
            for pid, poly in pairs:
                geom = shapely.from_wkt(poly) if isinstance(poly, str) else poly
                if not isinstance(geom, (Polygon, shapely.MultiPolygon)) or geom.is_empty:
                    raise ValueError(f"scene {token!r}: map_polygons[{layer!r}] entry {pid!r} is not a polygon")
                shapely.prepare(geom)
                polys.append(geom)
                layers.append(layer)
                ids.append(str(pid))
        if not any(layer in DRIVABLE_LAYERS for layer in layers):
            raise ValueError(f"scene {token!r}: the map has no drivable polygons (roadblock, intersection or "
                             "carpark_area)")
        return cls(polys, np.array(layers, dtype=object), np.array(ids, dtype=object))

    def contains(self, points: np.ndarray, select: np.ndarray) -> np.ndarray:
        """``(n_selected, ...)`` whether each point ``(..., 2)`` is strictly inside each selected polygon."""
        pts = np.asarray(points, np.float64)
        out = np.zeros((int(select.sum()),) + pts.shape[:-1], bool)
        for row, i in enumerate(np.flatnonzero(select)):
            out[row] = shapely.contains_xy(self.polygons[i], pts[..., 0], pts[..., 1])
        return out


def _angle_to(ego_xyh, target_xy) -> np.ndarray:
    """|angle| between the ego heading and the vector ego rear axle -> target."""
    d = np.asarray(target_xy) - ego_xyh[..., :2]
    return np.abs(wrap(ego_xyh[..., 2] - np.arctan2(d[..., 1], d[..., 0])))


# ---------------------------------------------------------------------------------------------- scoring
def _ego_boxes(states) -> np.ndarray:
    h = states[..., HEADING]
    cx = states[..., X] + REAR_AXLE_TO_CENTER_M * np.cos(h)
    cy = states[..., Y] + REAR_AXLE_TO_CENTER_M * np.sin(h)
    return np.stack([cx, cy, h, np.full_like(h, EGO_LENGTH_M), np.full_like(h, EGO_WIDTH_M)], -1)


def collision_type(ego_state, ego_corner_points, obj_polygon, obj_stopped: bool) -> str:
    """NAVSIM's classification of an ego/object contact (``pdm_scorer_utils.get_collision_type``).

    ``ego_state`` is one 11-column state, ``ego_corner_points (>= 4, 2)`` front-left, rear-left, rear-right,
    front-right; ``obj_polygon`` the object's box at that step; ``obj_stopped`` nuPlan's ``is_track_stopped``
    of its first observation (static objects are always stopped).
    """
    if np.hypot(ego_state[VX], ego_state[VY]) <= STOPPED_TRACK_SPEED:
        return "stopped_ego"
    if obj_stopped:
        return "stopped_track"
    centroid = np.array(obj_polygon.centroid.coords[0])
    if _angle_to(np.asarray(ego_state[:3]), centroid) > BEHIND_RAD:
        return "active_rear"
    if LineString([ego_corner_points[0], ego_corner_points[3]]).intersects(obj_polygon):
        return "active_front"
    return "active_lateral"


def _box_polygon(box) -> Polygon:
    return Polygon(box_corners(*box))


def _ego_areas(corners, area: AreaMap, route_ids) -> dict:
    """Per (proposal, step): non-drivable, multiple lanes, oncoming (centre off the route lanes)."""
    drivable = np.isin(area.layers, DRIVABLE_LAYERS)
    lanes = np.isin(area.layers, LANE_LAYERS)
    on_route = lanes & np.isin(area.ids, list(route_ids))
    in_drivable = area.contains(corners[..., :4, :], drivable)          # (Nd, P, T, 4)
    non_drivable = in_drivable.any(0).sum(-1) < 4
    in_lanes = area.contains(corners[..., :4, :], lanes)                # (Nl, P, T, 4)
    touched = in_lanes.any(-1).sum(0) > 1
    no_single = ~(in_lanes.all(-1).any(0)) if lanes.any() else np.ones(touched.shape, bool)
    oncoming = ~area.contains(corners[..., 4, :], on_route).any(0)
    return {"non_drivable": non_drivable, "multiple_lanes": touched & no_single, "oncoming": oncoming}


def _no_at_fault_collisions(states, corners, areas, obs: Observation):
    n_prop = states.shape[0]
    ego = _ego_boxes(states)                                               # (P, 41, 5)
    steps = states.shape[1]
    hits = boxes_overlap(ego[:, :, None, :], obs.boxes[None, :steps], touching=True) & obs.present[None, :steps]
    scores = np.ones(n_prop)
    first = [(None, None, None)] * n_prop
    ignored = [set() for _ in range(n_prop)]
    for t, p, a in zip(*np.nonzero(hits.transpose(1, 0, 2))):
        token = obs.tokens[a]
        if token in ignored[p]:
            continue
        poly = _box_polygon(obs.boxes[t, a])
        kind = collision_type(states[p, t], corners[p, t], poly, bool(obs.stopped[a]))
        lateral_fault = kind == "active_lateral" and (areas["multiple_lanes"][p, t] or areas["non_drivable"][p, t])
        if kind in ("active_front", "stopped_track") or lateral_fault:
            value = 0.0 if obs.is_agent[a] else 0.5
            if value < scores[p]:   # keep the contact that sets the score
                scores[p] = value
                first[p] = (int(t), str(token), kind)
        else:
            ignored[p].add(token)
    return scores, first


def _time_to_collision(states, areas, in_intersection, obs: Observation, stopped_speed: float, last_step: int):
    n_prop, steps = states.shape[:2]
    ego = _ego_boxes(states)
    speed = np.hypot(states[..., VX], states[..., VY])
    offsets = np.asarray(TTC_OFFSETS)
    shifted = np.repeat(ego[:, :, None, :], len(offsets), axis=2)           # (P, T, K, 5)
    shift = speed[..., None] * offsets * 0.1
    shifted[..., 0] += shift * np.cos(ego[..., None, 2])
    shifted[..., 1] += shift * np.sin(ego[..., None, 2])
    t_idx = np.arange(steps)[:, None] + offsets[None, :]                   # (T, K)
    t_obs = np.minimum(t_idx, obs.boxes.shape[0] - 1)
    hits = boxes_overlap(shifted[..., None, :], obs.boxes[t_obs][None], touching=True) & obs.present[t_obs][None]
    hits &= (np.arange(steps) <= last_step)[None, :, None, None]
    hits &= (speed >= stopped_speed)[..., None, None]
    scores = np.ones(n_prop)
    first: list = [None] * n_prop
    ignored = [set() for _ in range(n_prop)]
    for t, k, p, a in zip(*np.nonzero(hits.transpose(1, 2, 0, 3))):
        token = obs.tokens[a]
        if token in ignored[p]:
            continue
        centroid = obs.boxes[t_obs[t, k], a, :2]
        angle = _angle_to(states[p, t, :3], centroid)
        widened = areas["multiple_lanes"][p, t] or areas["non_drivable"][p, t] or in_intersection[p, t]
        if angle < AHEAD_RAD or (widened and angle <= BEHIND_RAD):
            scores[p] = 0.0
            if first[p] is None:
                first[p] = int(t)
        else:
            ignored[p].add(token)
    return scores, first


def _driving_direction(corners, oncoming, horizon: int, compliance, partial):
    centre = corners[..., 4, :]
    step = np.zeros(centre.shape[:-1])
    step[:, 1:] = np.linalg.norm(np.diff(centre, axis=1), axis=-1)
    step = step * oncoming
    csum = np.concatenate([np.zeros((step.shape[0], 1)), np.cumsum(step, axis=1)], axis=1)
    idx = np.arange(step.shape[1])
    window = csum[:, idx + 1] - csum[:, np.maximum(idx - horizon, 0)]
    worst = window.max(axis=1)
    return np.where(worst < compliance, 1.0, np.where(worst < partial, 0.5, 0.0))


def score_proposals(states: np.ndarray, obs: Observation, area: AreaMap, route_lane_ids, centerline,
                    protocol: dict, checks: np.ndarray | None = None) -> dict:
    """Sub-scores of ``(P, 41, 11)`` simulated proposals against one scene (before EP normalisation).

    ``checks`` are the proposals' comfort checks when already computed (batched over scenes)."""
    corners = ego_corners(states)                                          # (P, T, 5, 2)
    areas = _ego_areas(corners, area, route_lane_ids)
    intersection = area.layers == "intersection"
    in_intersection = area.contains(states[..., :2], intersection).any(0)
    nc, nc_first = _no_at_fault_collisions(states, corners, areas, obs)
    dac = (~areas["non_drivable"].any(1)).astype(float)
    ttc_last = protocol["ttc_last_step"] if protocol["ttc_last_step"] is not None else states.shape[1] - 1
    ttc, ttc_first = _time_to_collision(states, areas, in_intersection, obs, protocol["ttc_stopped_speed_mps"],
                                        ttc_last)
    if checks is None:
        checks = comfort_checks(states, protocol["dt_s"])
    comfort = checks.all(-1).astype(float)
    line = LineString(np.asarray(centerline, np.float64))
    centre = corners[:, [0, -1], 4, :]
    along = shapely.line_locate_point(line, shapely.points(centre))
    progress = np.maximum(along[:, 1] - along[:, 0], 0.0)
    ddc = _driving_direction(corners, areas["oncoming"], int(round(protocol["ddc_horizon_s"] / protocol["dt_s"])),
                             protocol["ddc_compliance_m"], protocol["ddc_partial_m"])
    off_road = [int(np.argmax(r)) if r.any() else None for r in areas["non_drivable"]]
    return dict(nc=nc, nc_first=nc_first, dac=dac, off_road=off_road, ttc=ttc, ttc_first=ttc_first,
                comfort=comfort, checks=checks, progress=progress, ddc=ddc)


def aggregate_proposals(sub: dict, protocol: dict) -> dict:
    """NAVSIM's ``_aggregate_scores``: multipliers x weighted mean, EP normalised over the proposals."""
    multiplier = sub["nc"] * sub["dac"]
    raw = sub["progress"] * multiplier
    best = raw.max()
    if best > protocol["progress_distance_threshold_m"]:
        ep = raw / best
    else:
        ep = np.where(multiplier == 0.0, 0.0, 1.0)
    w = protocol["weights"]
    weighted = (w["ego_progress"] * ep + w["time_to_collision_within_bound"] * sub["ttc"]
                + w["comfort"] * sub["comfort"] + w["driving_direction_compliance"] * sub["ddc"])
    score = multiplier * weighted / sum(w.values())
    return {"ep": ep, "score": score}


def prepare_scene(scene: PDMScene):
    """Validated scoring inputs of ``scene``: (initial state, observation, area map, centerline)."""
    token = scene.token
    init = check_initial_state(scene.initial_state, token)
    obs = interpolate_agents(scene.agents, token)
    area = AreaMap.build(scene.map_polygons, token)
    line = np.asarray(scene.centerline, np.float64)
    if line.ndim != 2 or line.shape[1] != 2 or len(line) < 2 or not np.isfinite(line).all():
        raise ValueError(f"scene {token!r}: centerline must be (P >= 2, 2) finite points, got {line.shape}")
    return init, obs, area, line


def score_scenes(scenes: Sequence[PDMScene], plans: Sequence, *, protocol: str | dict = DEFAULT_PROTOCOL,
                 on_error: str = "raise", keep_states: bool = False) -> list[PDMSResult]:
    """PDMS of ``plans[i]`` (8 ego-frame poses) in ``scenes[i]``; simulation is batched over all scenes.

    ``on_error="raise"`` raises on bad input naming the scene token; ``"skip"`` returns an invalid result with
    the error message instead (NAVSIM's ``valid=False`` row). A scene without a reference gets the PDM-Closed
    reference computed and stored on it (``scene.reference``), as NAVSIM caches it.
    """
    if on_error not in ("raise", "skip"):
        raise ValueError(f"on_error must be 'raise' or 'skip', got {on_error!r}")
    if len(scenes) != len(plans):
        raise ValueError(f"{len(scenes)} scenes but {len(plans)} plans")
    proto = load_pdms_protocol(protocol) if isinstance(protocol, str) else protocol
    results: list[PDMSResult | None] = [None] * len(scenes)
    prepared, refs, inits, agent_plans, where = [], [], [], [], []
    for i, (scene, plan) in enumerate(zip(scenes, plans)):
        try:
            init, obs, area, line = prepare_scene(scene)
            poses = check_plan(plan, scene.token)
            ref = scene.reference
            if ref is None:
                from .pdms_reference import pdm_closed_reference
                ref = pdm_closed_reference(scene, protocol=proto, prepared=(init, obs, area, line))
                scene.reference = ref   # computed once per scene, as NAVSIM caches it
            ref = np.asarray(ref, np.float64)
            if ref.shape != (NUM_STATES, 11) or not np.isfinite(ref[:, :3]).all():
                raise ValueError(f"scene {scene.token!r}: reference must be finite (41, 11) states, "
                                 f"got {ref.shape}")
        except ValueError as exc:
            if on_error == "raise":
                raise
            results[i] = PDMSResult(token=scene.token, valid=False, error=str(exc))
            continue
        prepared.append((init, obs, area, line))
        refs.append(ref)
        inits.append(init)
        agent_plans.append(poses)
        where.append(i)
    if where:
        inits_a = np.stack(inits)
        agent_ref = interpolate_trajectory(inits_a, np.stack(agent_plans))
        sims = simulate(np.stack([np.stack(refs), agent_ref], 1), inits_a[:, None, :])   # (N, 2, 41, 11)
        checks = comfort_checks(sims, proto["dt_s"])                                        # (N, 2, 6)
        for j, i in enumerate(where):
            results[i] = _score_one(scenes[i], sims[j], checks[j], prepared[j], proto, keep_states)
    return results


def _score_one(scene: PDMScene, states, checks, prepared, proto, keep_states: bool) -> PDMSResult:
    _, obs, area, line = prepared
    sub = score_proposals(states, obs, area, scene.route_lane_ids, line, proto, checks)
    agg = aggregate_proposals(sub, proto)
    a = 1
    nc, dac = float(sub["nc"][a]), float(sub["dac"][a])
    gate = "no_at_fault_collisions" if nc == 0 else ("drivable_area_compliance" if dac == 0 else None)
    step, track, kind = sub["nc_first"][a]
    return PDMSResult(
        token=scene.token, no_at_fault_collisions=nc, drivable_area_compliance=dac,
        ego_progress=float(agg["ep"][a]), time_to_collision_within_bound=float(sub["ttc"][a]),
        comfort=float(sub["comfort"][a]), driving_direction_compliance=float(sub["ddc"][a]),
        score=float(agg["score"][a]), gate=gate, collision_step=step, collision_track=track, collision_type=kind,
        ttc_step=sub["ttc_first"][a], off_road_step=sub["off_road"][a],
        comfort_failed=tuple(n for n, ok in zip(COMFORT_CHECKS, sub["checks"][a]) if not ok),
        progress_m=float(sub["progress"][a]), reference_progress_m=float(sub["progress"][0]),
        states=states[a] if keep_states else None)


def score_scene(scene: PDMScene, poses, *, protocol: str | dict = DEFAULT_PROTOCOL) -> PDMSResult:
    """PDMS of one 8-pose plan in one scene (raises on bad input, naming the token)."""
    return score_scenes([scene], [poses], protocol=protocol)[0]


def aggregate(results: Sequence[PDMSResult], *, allow_missing: bool = False, expected=None) -> dict:
    """NAVSIM's dataset average: the mean of each per-scene column over valid scenes.

    Failed scenes (``valid=False``) and ``expected`` tokens without a result are an error unless
    ``allow_missing``, in which case they are excluded from the means (as NAVSIM does) and listed.
    """
    by_token = {r.token: r for r in results}
    failed = sorted(r.token for r in results if not r.valid)
    missing = sorted(set(expected) - set(by_token)) if expected is not None else []
    if (failed or missing) and not allow_missing:
        detail = "; ".join(f"{r.token}: {r.error}" for r in results if not r.valid)[:500]
        raise ValueError(f"PDMS: {len(failed)} failed and {len(missing)} missing scenes "
                         f"(pass allow_missing to exclude them as NAVSIM does). {detail}")
    valid = [r for r in results if r.valid]
    means = {c: float(np.mean([getattr(r, c) for r in valid])) if valid else float("nan") for c in RESULT_COLUMNS}
    return {"metrics": means, "n_scored": len(valid), "n_failed": len(failed), "n_missing": len(missing),
            "failed_tokens": failed, "missing_tokens": missing, "all_valid": not failed and not missing}

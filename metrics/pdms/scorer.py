"""The PDMS scorer of simulated proposals against one scene: NC, DAC, TTC, C, EP, DDC and their aggregation.

Index 0 of the proposals is the PDM-Closed reference, index 1 the agent; only the agent is reported, the
reference normalises ego progress (NAVSIM's ``PDMScorer``). Frames: global, rear-axle states ``(P, 41, 11)``
in :mod:`.simulation`'s column order.
"""

from __future__ import annotations

import numpy as np
import shapely
from shapely.geometry import LineString, Polygon

from ..errors import MetricError
from ..geometry import box_corners, boxes_overlap
from .comfort import COMFORT_CHECKS, comfort_checks
from .scene import (
    AHEAD_RAD,
    BEHIND_RAD,
    DRIVABLE_LAYERS,
    LANE_LAYERS,
    STOPPED_TRACK_SPEED,
    TTC_OFFSETS,
    AreaMap,
    Observation,
    PDMScene,
    PDMSResult,
    interpolate_agents,
)
from .simulation import (
    EGO_LENGTH_M,
    EGO_WIDTH_M,
    HEADING,
    REAR_AXLE_TO_CENTER_M,
    VX,
    VY,
    X,
    Y,
    check_initial_state,
    ego_corners,
    wrap,
)


def _angle_to(ego_xyh, target_xy) -> np.ndarray:
    """|angle| between the ego heading and the vector ego rear axle -> target."""
    d = np.asarray(target_xy) - ego_xyh[..., :2]
    return np.abs(wrap(ego_xyh[..., 2] - np.arctan2(d[..., 1], d[..., 0])))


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


def _near_ego(obs: Observation, states, reach_m: float) -> Observation:
    """``obs`` without the objects that can never touch an ego box of ``states`` (exact pruning).

    Every ego box centre lies in the bounding rectangle of the states' centres widened by ``reach_m`` (the
    TTC look-ahead); an object whose bounding circle stays farther from that rectangle than the ego's own
    bounding radius at all 51 steps overlaps no ego box, shifted or not. Column order is kept, so the
    hits' order (and the first contact reported) is unchanged.
    """
    if obs.boxes.shape[1] == 0:
        return obs
    centres = _ego_boxes(states)[..., :2].reshape(-1, 2)
    lo, hi = centres.min(0) - reach_m, centres.max(0) + reach_m
    c = obs.boxes[..., :2]
    gap = np.maximum(np.maximum(lo - c, c - hi), 0.0)                      # (51, A, 2) outside the rectangle
    radius = 0.5 * np.hypot(obs.boxes[..., 3], obs.boxes[..., 4]) + 0.5 * np.hypot(EGO_LENGTH_M, EGO_WIDTH_M)
    keep = ((gap ** 2).sum(-1) <= (radius + 1e-6) ** 2).any(0)
    if keep.all():
        return obs
    return Observation(obs.tokens[keep], obs.types[keep], obs.is_agent[keep], obs.stopped[keep],
                       obs.boxes[:, keep], obs.present[:, keep],
                       None if obs.velocity0 is None else obs.velocity0[keep])


def _first_per_object(p, a, n_objects):
    """Indices of the first hit of each (proposal, object) pair, in hit order.

    Later hits of an object never change a score: the first decides whether it counts or is ignored for good.
    """
    _, first = np.unique(p * n_objects + a, return_index=True)
    return np.sort(first)


def _no_at_fault_collisions(states, corners, areas, obs: Observation):
    n_prop = states.shape[0]
    ego = _ego_boxes(states)                                               # (P, 41, 5)
    steps = states.shape[1]
    hits = boxes_overlap(ego[:, :, None, :], obs.boxes[None, :steps], touching=True) & obs.present[None, :steps]
    scores = np.ones(n_prop)
    first: list[tuple[int | None, str | None, str | None]] = [(None, None, None)] * n_prop
    t_hit, p_hit, a_hit = np.nonzero(hits.transpose(1, 0, 2))
    # an object's later contacts give the same value (0 or 0.5 by its type) or mark it ignored: only its
    # first contact can lower the score
    for h in _first_per_object(p_hit, a_hit, hits.shape[-1]):
        t, p, a = int(t_hit[h]), int(p_hit[h]), int(a_hit[h])
        poly = _box_polygon(obs.boxes[t, a])
        kind = collision_type(states[p, t], corners[p, t], poly, bool(obs.stopped[a]))
        lateral_fault = kind == "active_lateral" and (areas["multiple_lanes"][p, t] or areas["non_drivable"][p, t])
        if kind in ("active_front", "stopped_track") or lateral_fault:
            value = 0.0 if obs.is_agent[a] else 0.5
            if value < scores[p]:   # keep the contact that sets the score
                scores[p] = value
                first[p] = (t, str(obs.tokens[a]), kind)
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
    t, k, p, a = np.nonzero(hits.transpose(1, 2, 0, 3))
    # the first contact of each object decides: it counts (TTC = 0) or the object is ignored for good
    h = _first_per_object(p, a, hits.shape[-1])
    t, k, p, a = t[h], k[h], p[h], a[h]
    angle = _angle_to(states[p, t, :3], obs.boxes[t_obs[t, k], a, :2])
    widened = areas["multiple_lanes"][p, t] | areas["non_drivable"][p, t] | in_intersection[p, t]
    counts = (angle < AHEAD_RAD) | (widened & (angle <= BEHIND_RAD))
    for i in np.flatnonzero(counts):         # in hit order: the first counting contact gives the step
        if first[p[i]] is None:
            scores[p[i]] = 0.0
            first[p[i]] = int(t[i])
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

    ``checks`` are the proposals' comfort checks when already computed (batched over scenes).
    """
    corners = ego_corners(states)                                          # (P, T, 5, 2)
    areas = _ego_areas(corners, area, route_lane_ids)
    intersection = area.layers == "intersection"
    in_intersection = area.contains(states[..., :2], intersection).any(0)
    near = _near_ego(obs, states, reach_m=float(np.hypot(states[..., VX], states[..., VY]).max()) * 0.1
                     * max(TTC_OFFSETS))
    nc, nc_first = _no_at_fault_collisions(states, corners, areas, near)
    dac = (~areas["non_drivable"].any(1)).astype(float)
    ttc_last = protocol["ttc_last_step"] if protocol["ttc_last_step"] is not None else states.shape[1] - 1
    ttc, ttc_first = _time_to_collision(states, areas, in_intersection, near, protocol["ttc_stopped_speed_mps"],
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
        raise MetricError(f"scene {token!r}: centerline must be (P >= 2, 2) finite points, got {line.shape}")
    return init, obs, area, line


def score_one(scene: PDMScene, states, checks, prepared, proto, keep_states: bool) -> PDMSResult:
    """The :class:`PDMSResult` of one scene from its simulated (reference, agent) states."""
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
        comfort_failed=tuple(n for n, ok in zip(COMFORT_CHECKS, sub["checks"][a], strict=True) if not ok),
        progress_m=float(sub["progress"][a]), reference_progress_m=float(sub["progress"][0]),
        states=states[a] if keep_states else None)

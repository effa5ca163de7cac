"""The PDMS scorer of simulated proposals against one scene: NC, DAC, TTC, C, EP, DDC and their aggregation.

Index 0 of the proposals is the PDM-Closed reference, index 1 the agent; only the agent is reported, the
reference normalises ego progress (NAVSIM's ``PDMScorer``). Frames: global, rear-axle states ``(P, 41, 11)``
in :mod:`.simulation`'s column order.

NAVSIM v2 (protocols with ``navsim_version: 2``, NAVSIM main's ``PDMScorer``) adds, on the same arrays:

* DDC becomes a multiplier, and steps whose box centre lies in an intersection add no oncoming progress.
* TLC {0, 1}: 0 when the ego box touches the polygon of an on-route lane connector while its light is red
  (2 Hz light states held for 0.5 s; steps 0 ... 40).
* LK {0, 1}: 0 when the box centre stays more than 0.5 m from the route centerline for 20 consecutive
  steps (``ceil(2.0 s / 0.1 s)``); steps in an intersection neither count nor reset the run.
* HC {0, 1}: v2 comfort (:mod:`.comfort`) of the logged past resampled at 10 Hz followed by the 41 states.
* TTC is checked on steps 0 ... 31 only; EP = clip(raw / max(raw * multipliers), 0, 1) (the proposal's own
  EP is not masked), or 1 for every proposal when that maximum is at most 5 m.
"""

from __future__ import annotations

import math
from collections.abc import Mapping

import numpy as np
import shapely
from shapely.geometry import LineString, Polygon

from ..errors import MetricError
from ..geometry import box_corners, boxes_overlap
from .comfort import COMFORT_CHECKS, comfort_checks
from .scene import (
    AGENT_FRAME_DT_S,
    AHEAD_RAD,
    BEHIND_RAD,
    DRIVABLE_LAYERS,
    HUMAN_PAST_FRAMES,
    LANE_LAYERS,
    STOPPED_TRACK_SPEED,
    TRAFFIC_LIGHT_FRAMES,
    TTC_OFFSETS,
    V2_MULTIPLIERS,
    AreaMap,
    Observation,
    PDMScene,
    PDMSResult,
    epdms,
    interpolate_agents,
    observation_from_boxes,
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
    initial_state_row,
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
    """DDC from the per-step oncoming mask (v2 passes it with the intersection steps already cleared)."""
    centre = corners[..., 4, :]
    step = np.zeros(centre.shape[:-1])
    step[:, 1:] = np.linalg.norm(np.diff(centre, axis=1), axis=-1)
    step = step * oncoming
    csum = np.concatenate([np.zeros((step.shape[0], 1)), np.cumsum(step, axis=1)], axis=1)
    idx = np.arange(step.shape[1])
    window = csum[:, idx + 1] - csum[:, np.maximum(idx - horizon, 0)]
    worst = window.max(axis=1)
    return np.where(worst < compliance, 1.0, np.where(worst < partial, 0.5, 0.0))


def red_light_polygons(traffic_lights, area: AreaMap, route_lane_ids, token: str = "?") -> list:
    """``[(polygon, red (41,) bool)]`` of the on-route lane connectors whose light is red at some step.

    ``traffic_lights`` are :data:`~.scene.TRAFFIC_LIGHT_FRAMES` 2 Hz frames of red lane-connector ids (or
    mappings id -> is_red); 10 Hz step ``k`` reads frame ``k // 5`` (NAVSIM's metric cache holds each state
    for 0.5 s). Connectors off the route are ignored, as NAVSIM does.
    """
    if traffic_lights is None:
        return []
    if len(traffic_lights) != TRAFFIC_LIGHT_FRAMES:
        raise MetricError(f"scene {token!r}: traffic_lights must be {TRAFFIC_LIGHT_FRAMES} frames at 2 Hz "
                          f"(0 ... 4 s), got {len(traffic_lights)}")
    route = set(map(str, route_lane_ids))
    connectors = {i: k for k, i in enumerate(area.ids) if area.layers[k] == "lane_connector"}
    red: dict[str, np.ndarray] = {}
    for f, frame in enumerate(traffic_lights):
        ids = [i for i, is_red in frame.items() if is_red] if isinstance(frame, Mapping) else list(frame)
        for lid in map(str, ids):
            if lid not in route:
                continue
            if lid not in connectors:
                raise MetricError(f"scene {token!r}: traffic_lights[{f}] names lane connector {lid!r}, which is on "
                                  "the route but not in map_polygons['lane_connector']")
            red.setdefault(lid, np.zeros(TRAFFIC_LIGHT_FRAMES, bool))[f] = True
    steps = np.arange(41) // int(round(AGENT_FRAME_DT_S / 0.1))
    return [(area.polygons[connectors[lid]], frames[steps]) for lid, frames in red.items()]


def _traffic_light_compliance(corners, red_lights):
    """TLC per proposal and the first step at which the ego box touches a red connector (None if never)."""
    n_prop, steps = corners.shape[:2]
    touched = np.zeros((n_prop, steps), bool)
    if red_lights:
        boxes = shapely.polygons(corners[..., :4, :])
        for polygon, red in red_lights:
            touched[:, red[:steps]] |= shapely.intersects(boxes[:, red[:steps]], polygon)
    first = [int(np.argmax(r)) if r.any() else None for r in touched]
    return (~touched.any(1)).astype(float), first


def _lane_keeping(centre, in_intersection, line, limit_m: float, run_steps: int):
    """LK per proposal: 0 once the centre is beyond ``limit_m`` for ``run_steps`` consecutive counted steps.

    NAVSIM's loop, vectorised: a run is the number of far steps since the last near step, intersection steps
    skipped (they neither count nor reset).
    """
    shapely.prepare(line)
    far = ~shapely.dwithin(line, shapely.points(centre), limit_m)       # (P, T): distance > limit
    counted = ~in_intersection
    far_count = np.cumsum(counted & far, axis=1)
    steps = np.arange(far.shape[1])
    last_near = np.maximum.accumulate(np.where(counted & ~far, steps, -1), axis=1)
    before = np.where(last_near >= 0, np.take_along_axis(far_count, np.maximum(last_near, 0), axis=1), 0)
    fails = np.asarray((far_count - before) >= run_steps)
    first: list[int | None] = [int(np.argmax(row)) if row.any() else None for row in fails]
    return np.array([1.0 if f is None else 0.0 for f in first]), first


def history_states(human_past, token: str = "?") -> np.ndarray:
    """The logged past at 10 Hz as NAVSIM's history comfort pads it: ``(14, 11)`` states at -1.5 ... -0.2 s.

    ``human_past`` is ``(4, 7)``: the ego at -1.5, -1.0, -0.5, 0 s (rows like ``initial_state``). NAVSIM
    samples ``arange(start, end, 0.1 s)`` and drops the last sample, so -0.1 s is missing and the history's
    last state (-0.2 s) is followed by the simulated state at 0 s as if 0.1 s apart (kept, as NAVSIM does).
    Columns are interpolated linearly, the heading unwrapped; steering and angular terms are 0.
    """
    past = np.asarray(human_past, np.float64)
    if past.shape != (HUMAN_PAST_FRAMES, 7) or not np.isfinite(past).all():
        raise MetricError(f"scene {token!r}: human_past must be ({HUMAN_PAST_FRAMES}, 7) finite rows (ego at "
                          f"-1.5, -1.0, -0.5, 0 s), got {past.shape}")
    rows = initial_state_row(past)
    rows[:, HEADING] = np.unwrap(rows[:, HEADING])
    knots_us = np.arange(-(HUMAN_PAST_FRAMES - 1), 1) * int(AGENT_FRAME_DT_S * 1e6)
    at_us = np.arange(knots_us[0], knots_us[-1], int(0.1 * 1e6))[:-1]
    out = np.stack([np.interp(at_us, knots_us, rows[:, c]) for c in range(11)], -1)
    out[:, HEADING] = wrap(out[:, HEADING])
    return out


def score_proposals(states: np.ndarray, obs: Observation, area: AreaMap, route_lane_ids, centerline,
                    protocol: dict, checks: np.ndarray | None = None, red_lights=(),
                    history_checks: np.ndarray | None = None) -> dict:
    """Sub-scores of ``(P, 41, 11)`` simulated proposals against one scene (before EP normalisation).

    ``checks`` are the proposals' comfort checks when already computed (batched over scenes). v2 protocols
    also take ``red_lights`` (:func:`red_light_polygons`) and ``history_checks``, the ``(P, 6)`` v2 comfort
    checks of the history-padded states (None: no logged past, HC = 1 as in NAVSIM).
    """
    v2 = protocol.get("navsim_version", 1) == 2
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
    line = LineString(np.asarray(centerline, np.float64))
    centre = corners[:, [0, -1], 4, :]
    along = shapely.line_locate_point(line, shapely.points(centre))
    progress = np.maximum(along[:, 1] - along[:, 0], 0.0)
    oncoming = areas["oncoming"]
    if v2:
        centre_in_intersection = area.contains(corners[..., 4, :], intersection).any(0)
        oncoming = oncoming & ~centre_in_intersection
    ddc = _driving_direction(corners, oncoming, int(round(protocol["ddc_horizon_s"] / protocol["dt_s"])),
                             protocol["ddc_compliance_m"], protocol["ddc_partial_m"])
    off_road = [int(np.argmax(r)) if r.any() else None for r in areas["non_drivable"]]
    out = dict(nc=nc, nc_first=nc_first, dac=dac, off_road=off_road, ttc=ttc, ttc_first=ttc_first,
               progress=progress, ddc=ddc)
    if not v2:
        if checks is None:
            checks = comfort_checks(states, protocol["dt_s"])
        return {**out, "comfort": checks.all(-1).astype(float), "checks": checks}
    tlc, red_first = _traffic_light_compliance(corners, red_lights)
    lk, lk_first = _lane_keeping(corners[..., 4, :], centre_in_intersection, line,
                                 protocol["lane_keeping_deviation_m"],
                                 math.ceil(protocol["lane_keeping_window_s"] / protocol["dt_s"]))
    hc = np.ones(len(states)) if history_checks is None else history_checks.all(-1).astype(float)
    return {**out, "tlc": tlc, "red_first": red_first, "lk": lk, "lk_first": lk_first, "hc": hc,
            "checks": history_checks}


def aggregate_proposals(sub: dict, protocol: dict) -> dict:
    """NAVSIM's ``_aggregate_scores``: multipliers x weighted mean, EP normalised over the proposals.

    v2 (``_aggregate_pdm_scores``): the weighted mean leaves EC out; it is injected once every frame is scored.
    """
    w = protocol["weights"]
    if protocol.get("navsim_version", 1) == 2:
        multiplier = sub["nc"] * sub["dac"] * sub["ddc"] * sub["tlc"]
        best = (sub["progress"] * multiplier).max()
        if best > protocol["progress_distance_threshold_m"]:
            ep = np.clip(sub["progress"] / best, 0.0, 1.0)
        else:
            ep = np.ones(len(multiplier))
        parts = {"ego_progress": ep, "time_to_collision_within_bound": sub["ttc"], "lane_keeping": sub["lk"],
                 "history_comfort": sub["hc"]}
        weighted = sum(w[k] * v for k, v in parts.items()) / sum(w[k] for k in parts)
        return {"ep": ep, "multiplier": multiplier, "score": multiplier * weighted}
    multiplier = sub["nc"] * sub["dac"]
    raw = sub["progress"] * multiplier
    best = raw.max()
    if best > protocol["progress_distance_threshold_m"]:
        ep = raw / best
    else:
        ep = np.where(multiplier == 0.0, 0.0, 1.0)
    weighted = (w["ego_progress"] * ep + w["time_to_collision_within_bound"] * sub["ttc"]
                + w["comfort"] * sub["comfort"] + w["driving_direction_compliance"] * sub["ddc"])
    score = multiplier * weighted / sum(w.values())
    return {"ep": ep, "score": score}


def prepare_scene(scene: PDMScene):
    """Validated scoring inputs of ``scene``: (initial state, observation, area map, centerline, red lights)."""
    token = scene.token
    init = check_initial_state(scene.initial_state, token)
    obs = (observation_from_boxes(scene.observation, token) if scene.observation is not None
           else interpolate_agents(scene.agents, token))
    area = AreaMap.build(scene.map_polygons, token)
    line = np.asarray(scene.centerline, np.float64)
    if line.ndim != 2 or line.shape[1] != 2 or len(line) < 2 or not np.isfinite(line).all():
        raise MetricError(f"scene {token!r}: centerline must be (P >= 2, 2) finite points, got {line.shape}")
    return init, obs, area, line, red_light_polygons(scene.traffic_lights, area, scene.route_lane_ids, token)


#: v2 sub-scores the human filter may forgive, keyed by the scorer's names (NAVSIM's PDMResults columns)
FILTERED = {"nc": "no_at_fault_collisions", "dac": "drivable_area_compliance", "ddc": "driving_direction_compliance",
            "tlc": "traffic_light_compliance", "ep": "ego_progress", "ttc": "time_to_collision_within_bound",
            "lk": "lane_keeping", "hc": "history_comfort"}


def _first_steps(sub: dict, a: int) -> dict:
    step, track, kind = sub["nc_first"][a]
    return dict(collision_step=step, collision_track=track, collision_type=kind, ttc_step=sub["ttc_first"][a],
                off_road_step=sub["off_road"][a])


def score_one(scene: PDMScene, states, checks, prepared, proto, keep_states: bool,
              human_states=None) -> PDMSResult:
    """The :class:`PDMSResult` of one scene from its simulated (reference, agent) states.

    v2: ``checks`` are the history-padded comfort checks (or None) and ``human_states`` the simulated logged
    plan for the human filter (None: not applied). The v2 score leaves EC out; :func:`.batch.score_scenes`
    injects it once every frame is scored.
    """
    _, obs, area, line, red = prepared
    a = 1
    if proto.get("navsim_version", 1) == 2:
        return _score_one_v2(scene, states, checks, (obs, area, line, red), proto, keep_states, human_states)
    sub = score_proposals(states, obs, area, scene.route_lane_ids, line, proto, checks)
    agg = aggregate_proposals(sub, proto)
    nc, dac = float(sub["nc"][a]), float(sub["dac"][a])
    gate = "no_at_fault_collisions" if nc == 0 else ("drivable_area_compliance" if dac == 0 else None)
    return PDMSResult(
        token=scene.token, no_at_fault_collisions=nc, drivable_area_compliance=dac,
        ego_progress=float(agg["ep"][a]), time_to_collision_within_bound=float(sub["ttc"][a]),
        comfort=float(sub["comfort"][a]), driving_direction_compliance=float(sub["ddc"][a]),
        score=float(agg["score"][a]), gate=gate, **_first_steps(sub, a),
        comfort_failed=tuple(n for n, ok in zip(COMFORT_CHECKS, sub["checks"][a], strict=True) if not ok),
        progress_m=float(sub["progress"][a]), reference_progress_m=float(sub["progress"][0]),
        states=states[a] if keep_states else None)


def _take(sub: dict, rows) -> dict:
    """The sub-scores of the proposals ``rows`` (a list of indices)."""
    return {k: (v[rows] if isinstance(v, np.ndarray) else [v[i] for i in rows]) for k, v in sub.items()
            if v is not None}


def _score_one_v2(scene, states, checks, inputs, proto, keep_states: bool, human_states) -> PDMSResult:
    obs, area, line, red = inputs
    a = 1
    if human_states is not None:
        # the logged plan is scored with the others (NC, TTC, ... are per proposal) but normalised alone
        states = np.concatenate([states, human_states[None]])
        if checks is not None:
            checks = np.concatenate([checks, np.ones((1, checks.shape[1]), bool)])
    sub = score_proposals(states, obs, area, scene.route_lane_ids, line, proto, red_lights=red,
                          history_checks=checks)
    pair = _take(sub, [0, 1])
    agg = aggregate_proposals(pair, proto)
    values = {name: float((agg if key == "ep" else pair)[key][a]) for key, name in FILTERED.items()}
    forgiven = None
    if human_states is not None:
        # NAVSIM's human filter: the logged plan scored alone, without history (its padded checks pass: HC = 1);
        # a sub-score it fails exactly (0, not 0.5) is set to 1 for the agent
        human = _take(sub, [2])
        human_ep = aggregate_proposals(human, proto)["ep"]
        forgiven = tuple(name for key, name in FILTERED.items()
                         if float((human_ep if key == "ep" else human[key])[0]) == 0.0)
        values.update({name: 1.0 for name in forgiven})
    gate = next((k for k in V2_MULTIPLIERS if values[k] == 0), None)
    result = PDMSResult(
        token=scene.token, gate=gate, forgiven=forgiven, **_first_steps(pair, a),
        red_light_step=pair["red_first"][a], lane_departure_step=pair["lk_first"][a],
        comfort_failed=() if checks is None else tuple(n for n, ok in zip(COMFORT_CHECKS, checks[a], strict=True)
                                                       if not ok),
        progress_m=float(pair["progress"][a]), reference_progress_m=float(pair["progress"][0]),
        states=states[a] if keep_states else None)
    for name, value in values.items():
        setattr(result, name, value)
    result.score = epdms(result.__dict__, proto["weights"])
    return result

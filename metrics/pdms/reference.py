"""A PDM-Closed reference planner for scenes without a NAVSIM metric cache.

NAVSIM normalises ego progress by the progress of PDM-Closed (Dauner et al. 2023), run once on the current
frame. This re-implementation follows the metric cache's configuration: IDM proposals along the route
centerline at 0.2 ... 1.0 x the speed limit (15 m/s when the scene gives none) and lateral offsets
-1, 0, +1 m, against constant-velocity forecasts of the objects seen at t = 0 (it never sees the GT future);
each proposal is tracked by the same LQR + bicycle model and scored with the PDMS scorer against those
forecasts; the best-scoring proposal (first on ties) is the reference. Global frame, rear-axle poses.
"""

from __future__ import annotations

import numpy as np
import shapely
from shapely.geometry import LineString

from .scene import Observation
from .scorer import aggregate_proposals, prepare_scene, score_proposals
from .simulation import DT_S, EGO_FRONT_M, EGO_WIDTH_M, NUM_STATES, simulate


def _path_frame(centerline: np.ndarray):
    d = np.diff(centerline, axis=0)
    seg = np.hypot(d[:, 0], d[:, 1])
    keep = np.concatenate([[True], seg > 1e-9])
    pts = centerline[keep]
    d = np.diff(pts, axis=0)
    s = np.concatenate([[0.0], np.cumsum(np.hypot(d[:, 0], d[:, 1]))])
    heading = np.unwrap(np.arctan2(d[:, 1], d[:, 0]))
    heading = np.concatenate([heading, heading[-1:]])
    return pts, s, heading


def _pose_at(pts, s, heading, s_query, lateral: float) -> np.ndarray:
    """Poses ``(N, 3)`` along the centerline, ``lateral`` metres to its left.

    At arc lengths ``s_query``; extrapolated straight beyond the end.
    """
    sq = np.asarray(s_query, np.float64)
    h = np.interp(sq, s, heading)
    x = np.interp(sq, s, pts[:, 0]) + np.maximum(sq - s[-1], 0) * np.cos(heading[-1])
    y = np.interp(sq, s, pts[:, 1]) + np.maximum(sq - s[-1], 0) * np.sin(heading[-1])
    return np.stack([x - lateral * np.sin(h), y + lateral * np.cos(h), h], -1)


def forecast_observation(obs):
    """Constant-velocity forecasts of the objects present at t = 0 (PDM-Closed's view of the scene)."""
    now = obs.present[0]
    v = np.nan_to_num(obs.velocity0[now]) if obs.velocity0 is not None else np.zeros((int(now.sum()), 2))
    t = np.arange(obs.boxes.shape[0]) * DT_S
    boxes = np.repeat(obs.boxes[:1, now], len(t), axis=0)
    boxes[..., 0] += t[:, None] * v[:, 0]
    boxes[..., 1] += t[:, None] * v[:, 1]
    return Observation(obs.tokens[now], obs.types[now], obs.is_agent[now], obs.stopped[now], boxes,
                       np.ones(boxes.shape[:2], bool), obs.velocity0[now] if obs.velocity0 is not None else None)


def _idm_rollout(s0, v0, v_target, leads_s, leads_v, cfg, steps: int) -> np.ndarray:
    """Arc length of the ego rear axle at ``steps + 1`` times under IDM behind the nearest forecast lead."""
    s, v = float(s0), float(v0)
    out = np.zeros(steps + 1)
    out[0] = s
    for k in range(steps):
        t = k * DT_S
        ahead = leads_s + leads_v * t - (s + EGO_FRONT_M)
        free = 1.0 - (v / max(v_target, 1e-3)) ** 4
        accel = cfg["accel_max"] * free
        valid = ahead > -EGO_FRONT_M
        if valid.any():
            i = int(np.argmin(np.where(valid, ahead, np.inf)))
            gap = max(ahead[i], 1e-3)
            dv = v - leads_v[i]
            s_star = (cfg["min_gap_m"] + v * cfg["headway_s"]
                      + v * dv / (2 * np.sqrt(cfg["accel_max"] * cfg["decel_max"])))
            accel -= cfg["accel_max"] * (max(s_star, 0.0) / gap) ** 2
        accel = max(accel, -cfg["decel_max"])
        v = max(0.0, v + accel * DT_S)
        s += v * DT_S
        out[k + 1] = s
    return out


def pdm_closed_proposals(initial_state, centerline, forecast, cfg, speed_limit_mps=None) -> np.ndarray:
    """``(len(offsets) * len(fractions), 41, 3)`` IDM proposal poses along the offset centerline."""
    pts, s, heading = _path_frame(np.asarray(centerline, np.float64))
    line = LineString(pts)
    x, y, yaw = initial_state[:3]
    s_ego = float(shapely.line_locate_point(line, shapely.Point(x, y)))
    v_ego = float(np.hypot(initial_state[3], initial_state[4]))
    limit = float(speed_limit_mps or cfg["fallback_speed_limit_mps"])
    # forecast objects that sit on the route corridor: their arc length and speed along it
    centres = forecast.boxes[0, :, :2]
    lead_s, lead_v = [], []
    for a in range(len(centres)):
        sa = float(shapely.line_locate_point(line, shapely.Point(*centres[a])))
        ref = _pose_at(pts, s, heading, [sa], 0.0)[0]
        lat = -np.sin(ref[2]) * (centres[a, 0] - ref[0]) + np.cos(ref[2]) * (centres[a, 1] - ref[1])
        if abs(lat) < (EGO_WIDTH_M + forecast.boxes[0, a, 4]) / 2 + 1.0 and sa > s_ego:
            vel = np.nan_to_num(forecast.velocity0[a]) if forecast.velocity0 is not None else np.zeros(2)
            lead_s.append(sa - forecast.boxes[0, a, 3] / 2)
            lead_v.append(float(vel @ np.array([np.cos(ref[2]), np.sin(ref[2])])))
    lead_s_m, lead_v_mps = np.array(lead_s), np.array(lead_v)
    out = []
    for lateral in cfg["lateral_offsets_m"]:
        for fraction in cfg["speed_fractions"]:
            arc = _idm_rollout(s_ego, v_ego, fraction * limit, lead_s_m, lead_v_mps, cfg, NUM_STATES - 1)
            out.append(_pose_at(pts, s, heading, arc, lateral))
    return np.stack(out)


def pdm_closed_reference(scene, *, protocol: dict, prepared=None) -> np.ndarray:
    """The best PDM-Closed proposal for ``scene`` as ``(41, 11)`` simulated states."""
    init, obs, area, line, red = prepared if prepared is not None else prepare_scene(scene)
    cfg = protocol["pdm_closed"]
    forecast = forecast_observation(obs)
    poses = pdm_closed_proposals(init, line, forecast, cfg, scene.speed_limit_mps)
    ref = np.zeros(poses.shape[:2] + (11,))
    ref[..., :3] = poses
    # the IDM path starts at the route, not at the ego: the tracker closes the gap from the real start state
    states = simulate(ref, init[None, :])
    # PDM-Closed ranks its proposals with the scorer of the protocol's NAVSIM version (v2: red lights, no history)
    sub = score_proposals(states, forecast, area, scene.route_lane_ids, line, protocol, red_lights=red)
    best = int(np.argmax(aggregate_proposals(sub, protocol)["score"]))
    return states[best]


"""Open-loop planning on real GT timestamps: the UNIVERSE release's nuScenes metric (``infer_nuscenes.py``).

Conventions (``time_base="timestamps"`` in :class:`~vatools.metrics.planning.PlanningConventions`):

* GT step k lies at its real time ``gt_times_s[:, k]`` (seconds after the anchor, e.g. 0.4999, 1.0003 …);
  predictions lie at the nominal times ``dt_s * k``. A trajectory is read at time t by ``np.interp`` over its
  points (float32 values, float64 times), and only when ``t`` lies within its first and last time ± 1e-6.
  GT is read over its leading valid steps, ``gt_lookahead_steps`` past the last horizon included.
* Per GT step: the prediction read at the step's time; its L2 to the GT point; the ego box (``ego_length_m``
  x ``ego_width_m``, centre ``ego_offset_m`` ahead) yawed from the step vector to the previous readable
  point (the origin first; 0 below ``min_step_m``); a collision when PIL's fill of that box at float vertices
  shares a 0.1 m pixel with the fill of any active agent box of that step (:func:`bev_raster.float_pil_overlaps`).
  GT-collision masking sets a step to no collision where the GT ego box collides.
* Horizon h: the window is the valid GT steps with time <= h + 1e-6 (so a 1.0003 s sample is outside 1 s);
  a sample counts at h only when both trajectories can be read at h. ``l2_at`` = |pred(h) - gt(h)| in
  float32 (nuScenes' ``final_distances``), ``l2_avg_to`` = mean of the window's step L2 (the release's
  "VAD-style" value), ``collision_avg_to`` = mean of the window's step collisions, ``collision_at`` the
  last one, ``collision_any_to`` whether any. A step the prediction cannot be read at is skipped.

Frames and units: ego frame of the anchor (x forward, y left), metres, seconds, radians.
"""

from __future__ import annotations

import math

import numpy as np

from . import bev_raster
from .geometry import boxes_overlap

#: the release's tolerance on times (``1e-6`` s)
TIME_EPS = 1e-6
#: boxes farther apart than this cannot share a 0.1 m pixel (four pixels: a wide safety margin)
PRUNE_M = 4 * bev_raster.FLOAT_PIL_DX
#: boxes overlapping by more than this on every side surely share a pixel (three pixels)
SURE_M = 3 * bev_raster.FLOAT_PIL_DX
#: decide pairs by their truncated vertices (:func:`bev_raster.float_pil_decided`) before drawing them
DECIDE_BY_VERTICES = True


def interp_rows(xp: np.ndarray, fp: np.ndarray, have: np.ndarray, x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Row-wise ``np.interp`` of ``fp (N, M, 2)`` over times ``xp (N, M)`` (leading ``have`` points) at ``x (N, Q)``.

    Returns the values ``(N, Q, 2)`` (float64, exactly ``np.interp``'s) and whether each ``x`` lies within the
    row's first and last time ± :data:`TIME_EPS` (False for rows without points).
    """
    m = have.sum(1)
    t = np.where(have, xp, np.inf)
    j = (t[:, None, :] <= x[..., None]).sum(-1) - 1                      # xp[j] <= x < xp[j + 1]
    rows = np.arange(len(xp))[:, None]
    last = np.maximum(m - 1, 0)[:, None]
    j0 = np.clip(j, 0, last)
    j1 = np.minimum(j0 + 1, last)
    x0, x1 = t[rows, j0], t[rows, j1]
    f0, f1 = fp[rows, j0], fp[rows, j1]
    inner = (j >= 0) & (j < last) & (x != x0)
    with np.errstate(invalid="ignore", divide="ignore"):
        slope = (f1 - f0) / (x1 - x0)[..., None]
        value = np.where(inner[..., None], slope * (x - x0)[..., None] + f0, f0)
    first = t[:, :1]
    end = np.take_along_axis(t, last, 1)
    ok = (m[:, None] > 0) & (x >= first - TIME_EPS) & (x <= end + TIME_EPS)
    return value, ok


def release_headings(xy: np.ndarray, min_step_m: float) -> np.ndarray:
    """Heading ``(N, T)`` of each readable point from the step vector to the previous readable one.

    The first step starts at the origin; a non-finite point is skipped and does not move the start of the
    next step; steps shorter than ``min_step_m`` get heading 0.
    """
    N, T = xy.shape[:2]
    prev = np.zeros((N, 2))
    out = np.zeros((N, T))
    for k in range(T):
        ok = np.isfinite(xy[:, k]).all(-1)
        d = np.where(ok[:, None], xy[:, k] - prev, 0.0)
        out[:, k] = np.where(np.hypot(d[:, 0], d[:, 1]) < min_step_m, 0.0, np.arctan2(d[:, 1], d[:, 0]))
        prev = np.where(ok[:, None], xy[:, k], prev)
    return out


def _corners(cx, cy, yaw, length, width) -> np.ndarray:
    """``(..., 4, 2)`` corners in the release's order: front-left, front-right, rear-right, rear-left."""
    hl, hw = np.asarray(length) * 0.5, np.asarray(width) * 0.5
    local = np.stack([np.stack([hl, hw], -1), np.stack([hl, -hw], -1), np.stack([-hl, -hw], -1),
                      np.stack([-hl, hw], -1)], -2)
    c, s = np.cos(yaw)[..., None], np.sin(yaw)[..., None]
    x = local[..., 0] * c - local[..., 1] * s + np.asarray(cx)[..., None]
    y = local[..., 0] * s + local[..., 1] * c + np.asarray(cy)[..., None]
    return np.stack([x, y], -1)


def step_collisions(conv, xy: np.ndarray, scored: np.ndarray, agent_boxes: np.ndarray,
                    active: np.ndarray) -> np.ndarray:
    """``(N, T)``: whether the ego box at each scored step's point collides (rules in the module docstring).

    ``agent_boxes (N, A, T+1, 5)`` with index 0 = now; step k is checked against index k + 1. Only pairs
    whose outcome geometry cannot decide are drawn: PIL fills no pixel farther than a pixel from its polygon,
    so boxes more than :data:`PRUNE_M` apart share no pixel; and boxes that still overlap with
    :data:`SURE_M` cut from every side share a point whose whole pixel lies inside both polygons, which both
    fills hold (when the ego box lies wholly inside the image, so nothing is clipped); then
    :func:`bev_raster.float_pil_decided` settles most of the rest from the vertices PIL actually draws.
    """
    N, T = scored.shape
    heading = release_headings(np.where(scored[..., None], xy, np.nan), conv.min_step_m)
    c, s = np.cos(heading), np.sin(heading)
    centre = np.stack([xy[..., 0] + conv.ego_offset_m * c, xy[..., 1] + conv.ego_offset_m * s], -1)
    steps, act = agent_boxes[:, :, 1:T + 1], active[:, :, 1:T + 1] & scored[:, None, :]
    # an agent's size is the same at every step: its reach is (N, A)
    reach = (0.5 * np.hypot(agent_boxes[:, :, 0, 3], agent_boxes[:, :, 0, 4])
             + 0.5 * np.hypot(conv.ego_length_m, conv.ego_width_m) + PRUNE_M)
    d2 = (steps[..., 0] - centre[:, None, :, 0]) ** 2 + (steps[..., 1] - centre[:, None, :, 1]) ** 2
    n, a, t = np.nonzero(act & (d2 < (reach * reach)[..., None]))
    out = np.zeros((N, T), bool)

    def ego_box(margin):                         # (K, 5) ego boxes of the pairs, grown by ``margin`` per side
        k = len(n)
        return np.stack([centre[n, t, 0], centre[n, t, 1], heading[n, t],
                         np.full(k, conv.ego_length_m + 2 * margin), np.full(k, conv.ego_width_m + 2 * margin)], -1)

    near = boxes_overlap(ego_box(PRUNE_M), steps[n, a, t])
    n, a, t = n[near], a[near], t[near]
    inner = steps[n, a, t].copy()
    inner[:, 3:5] -= 2 * SURE_M
    half = bev_raster.FLOAT_PIL_SIZE * bev_raster.FLOAT_PIL_DX / 2 - math.hypot(conv.ego_length_m,
                                                                               conv.ego_width_m) / 2 - SURE_M
    inside = (np.abs(centre[n, t, 0]) < half) & (np.abs(centre[n, t, 1]) < half)
    sure = inside & (inner[:, 3] > 0) & (inner[:, 4] > 0) & boxes_overlap(ego_box(-SURE_M), inner)
    out[n[sure], t[sure]] = True
    rest = ~out[n, t]
    n, a, t = n[rest], a[rest], t[rest]
    if n.size == 0:
        return out
    box = steps[n, a, t]
    ego_px = bev_raster.to_float_pixels(_corners(centre[n, t, 0], centre[n, t, 1], heading[n, t],
                                                 conv.ego_length_m, conv.ego_width_m))
    agent_px = bev_raster.to_float_pixels(_corners(box[:, 0], box[:, 1], box[:, 2], box[:, 3], box[:, 4]))
    if DECIDE_BY_VERTICES:
        hit, apart = bev_raster.float_pil_decided(ego_px, agent_px)
    else:
        hit = apart = np.zeros(len(n), bool)
    out[n[hit], t[hit]] = True
    rest = ~out[n, t] & ~apart
    n, t, ego_px, agent_px = n[rest], t[rest], ego_px[rest], agent_px[rest]
    if n.size == 0:
        return out
    queries, first, pair_q = np.unique(n * T + t, return_index=True, return_inverse=True)
    qn, qt = queries // T, queries % T
    hits = bev_raster.float_pil_overlaps(ego_px[first], agent_px, pair_q, np.arange(len(n)))
    out[qn[hits], qt[hits]] = True
    return out


def _masked_mean32(values: np.ndarray, mask: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Per-row float32 mean of ``values`` where ``mask`` (the release's ``np.mean`` of a float32 list)."""
    count = mask.sum(1)
    total = np.where(mask, values, np.float32(0)).astype(np.float32).sum(1, dtype=np.float32)
    with np.errstate(invalid="ignore", divide="ignore"):
        return total / count.astype(np.float32), count > 0


def per_sample(conv, x, active: np.ndarray) -> dict:
    """The per-sample arrays and per-horizon values of ``conv`` (``time_base="timestamps"``) on checked inputs."""
    T = conv.num_steps
    S = min(x.gt_ext.shape[1], T + conv.gt_lookahead_steps)
    N = x.pred.shape[0]
    times = (x.gt_times[:, :S] if x.gt_times is not None
             else np.broadcast_to(conv.dt_s * np.arange(1, S + 1), (N, S)))
    have = np.cumprod(x.valid_ext[:, :S], axis=1).astype(bool)       # the GT frames that exist, in order
    gt32 = x.gt_ext[:, :S].astype(np.float32).astype(np.float64)
    pred32 = x.pred.astype(np.float32).astype(np.float64)
    pred_t = np.broadcast_to(conv.dt_s * np.arange(1, T + 1), (N, T))
    pred_have = np.ones((N, T), bool)
    valid = have[:, :T]                                               # S >= T: inputs are checked for T
    step_times = np.where(valid, times[:, :T], np.nan)
    at_steps, readable = interp_rows(pred_t, pred32, pred_have, np.nan_to_num(step_times, nan=-np.inf))
    readable &= valid
    pred_at = np.where(readable[..., None], at_steps.astype(np.float32).astype(np.float64), np.nan)
    gt_steps = np.where(valid[..., None], gt32[:, :T], np.nan)
    l2 = np.where(readable, np.linalg.norm(pred_at - gt_steps, axis=-1), np.nan).astype(np.float32)
    box = step_collisions(conv, pred_at, readable, x.agent_boxes, active)
    gt_box = step_collisions(conv, gt_steps, valid, x.agent_boxes, active)
    if conv.gt_masking:
        box &= ~gt_box
    horizons: dict[str, dict] = {}
    for h in conv.horizons_s:
        hx = np.full((N, 1), h)
        p_h, p_ok = interp_rows(pred_t, pred32, pred_have, hx)
        g_h, g_ok = interp_rows(times, gt32, have, hx)
        at = (p_ok & g_ok)[:, 0]
        window = valid & (step_times <= h + TIME_EPS)
        scored = window & readable
        d = p_h[:, 0].astype(np.float32) - g_h[:, 0].astype(np.float32)
        l2_avg, any_l2 = _masked_mean32(l2, scored)
        col_avg, any_col = _masked_mean32(box.astype(np.float32), scored)
        last = np.where(scored.any(1), T - 1 - np.argmax(scored[:, ::-1], axis=1), 0)
        used = at & any_col
        horizons[f"{h:g}s"] = {
            "l2_at": (np.linalg.norm(d, axis=-1), at),
            "l2_avg_to": (l2_avg, at & any_l2),
            "collision_at": (box[np.arange(N), last].astype(np.float64), used),
            "collision_avg_to": (col_avg, used),
            "collision_any_to": ((box & scored).any(1).astype(np.float64), used),
        }
    return {"l2": l2, "box_collision": box & readable, "point_collision": np.zeros((N, T), bool),
            "gt_box_collision": gt_box & valid, "valid": valid, "yaw_source": "waypoint_deltas",
            "horizon_values": horizons}

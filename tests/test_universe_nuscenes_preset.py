"""The UNIVERSE release's nuScenes planning metric (``universe_nuscenes_legacy``), rule by rule.

``reference`` restates ``infer_nuscenes.py``'s per-token loop (interpolation with ``np.interp``, one full
1000 x 1000 PIL image per step for the agents and one for the ego box) in plain Python; the preset's
vectorised, tiled implementation must give the same per-token values.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from PIL import Image, ImageDraw

from vatools.metrics import planning_timed
from vatools.metrics.planning import PlanningConventions, open_loop_metrics

PRESET = "universe_nuscenes_legacy"
CONV = PlanningConventions.preset(PRESET)
T, S = 6, 8   # scored steps (3 s) and the GT steps the release loads (4 s)


def _interp(traj, times, h):
    """The release's reading of a trajectory at time h: None outside its times ± 1e-6."""
    traj = np.asarray(traj, np.float32)
    if len(times) == 0 or h < times[0] - 1e-6 or h > times[-1] + 1e-6:
        return None
    return np.array([np.interp(h, times, traj[:, 0]), np.interp(h, times, traj[:, 1])], np.float32)


def _poly_px(cx, cy, yaw, length, width):
    hl, hw = length / 2, width / 2
    c, s = math.cos(yaw), math.sin(yaw)
    return [((cx + x * c - y * s + 50) / 0.1, (cy + x * s + y * c + 50) / 0.1)
            for x, y in ((hl, hw), (hl, -hw), (-hl, -hw), (-hl, hw))]


def _fill(polys):
    image = Image.new("1", (1000, 1000), 0)
    draw = ImageDraw.Draw(image)
    for p in polys:
        draw.polygon(p, fill=1, outline=1)
    return np.asarray(image, np.uint8) > 0


def _flags(xy, occupancy):
    """Per-step collision flags (NaN where the point is unreadable), the release's loop."""
    flags = np.full(len(xy), np.nan)
    prev = np.zeros(2)
    for k, curr in enumerate(xy):
        if not np.isfinite(curr).all():
            continue
        d = curr - prev
        yaw = 0.0 if np.linalg.norm(d) < 1.0 else math.atan2(d[1], d[0])
        cx, cy = curr[0] + (0.5 + 0.985793) * math.cos(yaw), curr[1] + (0.5 + 0.985793) * math.sin(yaw)
        flags[k] = float((_fill([_poly_px(cx, cy, yaw, 4.084, 1.85)]) & occupancy[k]).any())
        prev = curr
    return flags


def reference(pred, gt, times, n_gt, boxes):
    """One token: ``pred (T, 2)`` at 0.5 k s, ``gt (S, 2)`` at ``times`` (first ``n_gt`` exist), ``boxes[k]`` =
    list of (x, y, yaw, length, width) at GT step k. Returns {horizon: (l2, l2_vad, collision fraction)}."""
    pred_t = 0.5 * np.arange(1, len(pred) + 1)
    gt, times = np.asarray(gt[:n_gt], np.float32), times[:n_gt]
    pred_steps = np.full((n_gt, 2), np.nan, np.float32)
    for k, t in enumerate(times):
        p = _interp(pred, pred_t, t)
        if p is not None:
            pred_steps[k] = p
    occupancy = [_fill([_poly_px(*b) for b in boxes[k]]) for k in range(min(n_gt, T))]
    pred_flags = _flags(pred_steps[:len(occupancy)], occupancy)
    gt_flags = _flags(gt[:len(occupancy)], occupancy)
    out = {}
    for h in (1.0, 2.0, 3.0):
        p_h, g_h = _interp(pred, pred_t, h), _interp(gt, times, h)
        if p_h is None or g_h is None:
            out[h] = (np.nan, np.nan, np.nan)
            continue
        window = [k for k in np.where(times <= h + 1e-6)[0] if k < len(occupancy)]
        l2s = [float(np.linalg.norm(pred_steps[k].astype(np.float64) - gt[k])) for k in window
               if np.isfinite(pred_steps[k]).all()]
        cols = [0.0 if gt_flags[k] > 0.5 else pred_flags[k] for k in window if np.isfinite(pred_flags[k])]
        out[h] = (float(np.linalg.norm(p_h - g_h)),
                  float(np.mean(np.asarray(l2s, np.float32))) if l2s else np.nan,
                  float(np.mean(np.asarray(cols, np.float32))) if cols else np.nan)
    return out


def random_scenes(seed, n=24, agents=8):
    rng = np.random.default_rng(seed)
    speed = rng.uniform(0.0, 18.0, n)
    steps = 0.5 * np.arange(1, S + 1)
    gt = np.stack([speed[:, None] * steps, rng.normal(0, 0.3, (n, 1)) * steps ** 2], -1)
    times = steps + rng.normal(0, 0.004, (n, S))
    times[:3, 0] = [0.4999, 0.5, 0.50003]                              # around the prediction's first time
    times[3, 1] = 1.0003                                                # the 1 s GT sample just late
    # predictions 3.5 m to one side of GT, agents around the predictions: collisions GT masking does not hide
    pred = gt[:, :T] + rng.normal(0, 0.6, (n, T, 2)) + np.where(rng.random((n, 1, 1)) < 0.5, 3.5, -3.5) * [0, 1]
    pred[4] = 0.3 * np.arange(1, T + 1)[:, None] * [1.0, 0.0]          # slow: steps under 1 m, yaw 0
    valid = np.ones((n, S), bool)
    valid[5, 5:] = False                                                # the scene ends after 2.5 s
    valid[6, 3:] = False
    A = agents
    xy = pred[:, None].repeat(A, 1) + [1.5, 0.0]
    xy = np.concatenate([np.zeros((n, A, 1, 2)), xy], 2) + rng.normal(0, 2.0, (n, A, T + 1, 2))
    xy[:, :2] = rng.uniform(-60, 60, (n, 2, T + 1, 2))                  # some across the ±50 m border
    xy[7, 0] = [[49.0, 0.0]] * (T + 1)                                  # a box across the front border
    gt[7, :, 0] = np.linspace(8.0, 47.0, S)
    pred[7, :, 0] = gt[7, :T, 0]
    yaw = rng.uniform(-np.pi, np.pi, (n, A, T + 1))
    size = np.stack([rng.uniform(0.5, 12.0, (n, A)), rng.uniform(0.5, 3.0, (n, A))], -1)
    a_valid = rng.random((n, A, T + 1)) < 0.8
    cats = np.array(["vehicle.car", "human.pedestrian.adult", "movable_object.debris",
                     "static_object.bicycle_rack", "animal"], object)
    category = cats[rng.integers(0, len(cats), (n, A))]
    agents_ = {"xy": xy, "yaw": yaw, "size": size, "category": category, "valid": a_valid}
    return pred, gt, valid, times, agents_


def boxes_of(agents_, i):
    out = []
    for k in range(T):
        out.append([(*agents_["xy"][i, a, k + 1], agents_["yaw"][i, a, k + 1], *agents_["size"][i, a])
                    for a in range(agents_["xy"].shape[1]) if agents_["valid"][i, a, k + 1]])
    return out


@pytest.mark.parametrize("seed", [0, 1])
def test_matches_the_release_loop_token_by_token(seed):
    pred, gt, valid, times, agents_ = random_scenes(seed)
    r = open_loop_metrics(pred, gt, valid, agents_, conventions=PRESET, gt_times_s=times)
    per = planning_timed.per_sample(CONV, _checked(pred, gt, valid, times, agents_),
                                    _active(agents_))["horizon_values"]
    hits = 0
    for i in range(len(pred)):
        n_gt = int(np.cumprod(valid[i]).sum())
        want = reference(pred[i], gt[i], times[i], n_gt, boxes_of(agents_, i))
        for h, (l2, l2_vad, col) in want.items():
            got = per[f"{h:g}s"]
            for family, expect in (("l2_at", l2), ("l2_avg_to", l2_vad), ("collision_avg_to", col)):
                value, used = got[family][0][i], got[family][1][i]
                assert used == np.isfinite(expect), (i, h, family)
                if used:
                    assert value == pytest.approx(expect, rel=0, abs=1e-6), (i, h, family)
                    hits += family == "collision_avg_to" and expect > 0
    assert hits > 5   # collisions happen, so the raster is exercised
    # the summary is the mean over the samples that count at each horizon
    l2_1s = [reference(pred[i], gt[i], times[i], int(np.cumprod(valid[i]).sum()), boxes_of(agents_, i))[1.0][0]
             for i in range(len(pred))]
    assert r.summary["reported"]["L2@1s"] == pytest.approx(np.nanmean(l2_1s), abs=1e-7)
    assert "L2@avg" not in r.summary["reported"] and "Col@avg" not in r.summary["reported"]


def _checked(pred, gt, valid, times, agents_):
    from vatools.metrics.planning import _Checked
    return _Checked.of(pred, gt, valid, agents_, None, None, T, times)


def _active(agents_):
    from vatools.metrics.planning import CATEGORY_CODES, _agent_active
    codes = np.vectorize(CATEGORY_CODES.index)(np.asarray(agents_["category"], object))
    return _agent_active(CONV, codes, agents_["valid"])


def test_interp_rows_is_np_interp():
    rng = np.random.default_rng(3)
    xp = np.cumsum(rng.uniform(0.3, 0.7, (40, 8)), 1)
    fp = rng.normal(0, 5, (40, 8, 2))
    have = np.arange(8)[None] < rng.integers(0, 9, 40)[:, None]
    x = np.concatenate([rng.uniform(-0.5, 6.0, (40, 5)), xp[:, :3]], 1)   # includes exact sample times
    value, ok = planning_timed.interp_rows(xp, fp, have, x)
    for i in range(40):
        m = int(have[i].sum())
        for q in range(x.shape[1]):
            inside = m > 0 and xp[i, 0] - 1e-6 <= x[i, q] <= xp[i, m - 1] + 1e-6
            assert ok[i, q] == inside
            if m:
                assert value[i, q, 0] == np.interp(x[i, q], xp[i, :m], fp[i, :m, 0])
                assert value[i, q, 1] == np.interp(x[i, q], xp[i, :m], fp[i, :m, 1])


def _one(pred, gt, times, agents_=None, valid=None):
    if agents_ is None:
        agents_ = {"xy": np.zeros((1, 0, T + 1, 2)), "yaw": np.zeros((1, 0, T + 1)), "size": np.zeros((1, 0, 2)),
                   "category": np.zeros((1, 0), object), "valid": np.zeros((1, 0, T + 1), bool)}
    return open_loop_metrics(np.asarray(pred)[None], np.asarray(gt)[None], valid, agents_, conventions=PRESET,
                             gt_times_s=np.asarray(times)[None]).summary


def test_late_one_second_sample_falls_outside_the_horizon():
    # GT at 2 m/s with its second keyframe at 1.0003 s: the 1 s window holds only the 0.5 s step, whose error
    # is 0.1 m; the second step (error 0.4 m) is outside. l2_avg_to_1s = 0.1, and L2@1s reads both at 1.0 s:
    # GT(1.0) = 1 + (2.0006 - 1) * (0.5 / 0.5003) ~ 1.99994, prediction 2.4 -> 0.40006.
    times = 0.5 * np.arange(1, S + 1)
    times[1] = 1.0003
    gt = np.stack([2.0 * times, np.zeros(S)], -1)
    pred = np.stack([[1.1, 2.4, 3.0, 4.0, 5.0, 6.0], np.zeros(T)], -1)
    s = _one(pred, gt, times)
    assert s["l2_avg_to_1s"] == pytest.approx(0.1, abs=1e-6)
    g1 = 1.0 + (2.0006 - 1.0) * (0.5 / 0.5003)
    assert s["l2_at_1s"] == pytest.approx(2.4 - g1, abs=1e-6)


def test_first_keyframe_before_half_a_second_is_unreadable():
    # GT's first keyframe at 0.4999 s lies before the prediction's first point (0.5 s, tolerance 1e-6): that
    # step is skipped, and with the 1.0003 s keyframe outside 1 s the 1 s window has no step -> no L2/collision
    # average at 1 s for this token, while L2@1s (both read at 1.0 s) still counts.
    times = 0.5 * np.arange(1, S + 1)
    times[0], times[1] = 0.4999, 1.0003
    gt = np.stack([2.0 * times, np.zeros(S)], -1)
    s = _one(gt[:T] * [1.0, 0.0], gt, times)
    assert s["n"]["l2_avg_to_1s"] == 0 and s["n"]["collision_avg_to_1s"] == 0 and s["n"]["l2_at_1s"] == 1


def test_gt_that_does_not_reach_the_horizon_leaves_the_token_out():
    # the scene ends after 2.5 s (5 keyframes): GT cannot be read at 3 s, so the token counts at 1 and 2 s only
    times = 0.5 * np.arange(1, S + 1)
    gt = np.stack([2.0 * times, np.zeros(S)], -1)
    valid = (np.arange(S) < 5)[None]
    s = _one(gt[:T], gt, times, valid=valid)
    assert s["n"]["l2_at_2s"] == 1 and s["n"]["l2_at_3s"] == 0 and s["n"]["collision_avg_to_3s"] == 0


def test_lookahead_reads_gt_at_three_seconds():
    # the 6th keyframe at 2.9990 s is before 3 s: the release reads GT at 3 s between it and the 7th (3.4990 s)
    times = 0.5 * np.arange(1, S + 1) - 0.001
    gt = np.stack([2.0 * (times + 0.001), np.zeros(S)], -1)        # GT(t) = 2 (t + 0.001): GT(3.0) = 6.002
    pred = np.stack([2.0 * 0.5 * np.arange(1, T + 1), np.zeros(T)], -1)
    s = _one(pred, gt, times)
    assert s["n"]["l2_at_3s"] == 1 and s["l2_at_3s"] == pytest.approx(0.002, abs=1e-5)
    short = PlanningConventions.preset(PRESET, gt_lookahead_steps=0)
    agents_ = {"xy": np.zeros((1, 0, T + 1, 2)), "yaw": np.zeros((1, 0, T + 1)), "size": np.zeros((1, 0, 2)),
               "category": np.zeros((1, 0), object), "valid": np.zeros((1, 0, T + 1), bool)}
    r = open_loop_metrics(pred[None], gt[None], None, agents_, conventions=short, gt_times_s=times[None])
    assert r.summary["n"]["l2_at_3s"] == 0


def _car_at(x, y, category="vehicle.car", steps=range(1, T + 1), size=(4.0, 1.8)):
    xy = np.zeros((1, 1, T + 1, 2))
    xy[0, 0, :] = [x, y]
    valid = np.zeros((1, 1, T + 1), bool)
    valid[0, 0, list(steps)] = True
    return {"xy": xy, "yaw": np.zeros((1, 1, T + 1)), "size": np.array([[size]], float),
            "category": np.array([[category]], object), "valid": valid}


def test_every_category_and_newcomers_collide():
    # a 1 m static bicycle rack annotated only at step 3 (1.5 s). The prediction moves 3 m per step (yaw 0):
    # at step 3 the rear axle is at x = 9, the box centre 1.486 m ahead, x in [8.44, 12.53], y in ±0.925. The
    # rack at (11, 3.5) spans y in [3, 4]: no overlap; at (11, 0.5) it overlaps.
    times = 0.5 * np.arange(1, S + 1)
    gt = np.stack([6.0 * times, np.full(S, -20.0)], -1)              # GT far right: no GT collision
    pred = np.stack([6.0 * 0.5 * np.arange(1, T + 1), np.zeros(T)], -1)
    for y, hit in ((3.5, False), (0.5, True)):
        s = _one(pred, gt, times, _car_at(11.0, y, "static_object.bicycle_rack", steps=[3], size=(1.0, 1.0)))
        # the 2 s window has steps 1..4; a hit at step 3 -> 1/4
        assert s["collision_avg_to_2s"] == pytest.approx(0.25 if hit else 0.0), y


def test_ego_yaw_resets_below_one_metre_steps():
    # the prediction creeps 0.8 m per step to the left (y), under 1 m: the release keeps yaw 0 (box pointing
    # forward, x in [1.486 - 2.042, 1.486 + 2.042] = [-0.56, 3.53]) instead of turning it to the left. A 1 m
    # box at (3.8, 0.8) at step 1 (x in [3.3, 4.3]) overlaps the forward box but not one yawed by 90 degrees
    # (x in ±0.925). The 1 s window has steps 1 and 2 -> 1/2; the same creep with the yaw kept would miss.
    times = 0.5 * np.arange(1, S + 1)
    gt = np.stack([np.zeros(S), np.full(S, -30.0)], -1)
    pred = np.stack([np.zeros(T), 0.8 * np.arange(1, T + 1)], -1)
    s = _one(pred, gt, times, _car_at(3.8, 0.8, steps=[1], size=(1.0, 1.0)))
    assert s["collision_avg_to_1s"] == pytest.approx(0.5)
    assert s["collision_at_1s"] == 0.0                   # the window's last step (1 s) is clear
    turned = PlanningConventions.preset(PRESET, min_step_m=0.5)   # 0.8 m steps now define a 90 degree yaw
    agents_ = _car_at(3.8, 0.8, steps=[1], size=(1.0, 1.0))
    r = open_loop_metrics(pred[None], gt[None], None, agents_, conventions=turned, gt_times_s=times[None])
    assert r.summary["collision_avg_to_1s"] == 0.0


def test_aggregation_is_the_mean_over_the_tokens_that_count():
    # the release averages per-token percentages with pandas (NaN skipped). Three tokens, 2 s window = steps
    # 1..4: token 0 hits a 1 m box at step 3 (1/4), token 1 nothing (0), token 2's GT ends after 1.5 s so it
    # cannot be read at 2 s and is left out: Col@2s = mean(25 %, 0 %) = 12.5 %, stored as the fraction 0.125
    times = np.tile(0.5 * np.arange(1, S + 1), (3, 1))
    gt = np.stack([6.0 * times, np.full((3, S), -20.0)], -1)
    pred = np.stack([np.tile(3.0 * np.arange(1, T + 1), (3, 1)), np.zeros((3, T))], -1)
    valid = np.ones((3, S), bool)
    valid[2, 3:] = False
    car = _car_at(11.0, 0.5, "vehicle.car", steps=[3], size=(1.0, 1.0))
    agents_ = {k: np.concatenate([v, np.zeros_like(v), v], 0) for k, v in car.items()}
    agents_["valid"][1] = False
    agents_["category"] = np.array([["vehicle.car"]] * 3, object)
    s = open_loop_metrics(pred, gt, valid, agents_, conventions=PRESET, gt_times_s=times).summary
    assert s["n"]["collision_avg_to_2s"] == 2 and s["reported"]["Col@2s"] == pytest.approx(0.125)
    assert s["n"]["collision_avg_to_1s"] == 3


def test_geometric_prune_and_shortcut_change_nothing(monkeypatch):
    # road-like scenes (cars in three lanes, many GT collisions): with the prune (boxes > 0.4 m apart) and the
    # shortcuts (boxes overlapping by > 0.3 m, the truncated vertices' rules) switched off every candidate pair
    # is drawn by PIL; same results
    rng = np.random.default_rng(5)
    n, A = 150, 20
    speed = rng.uniform(0, 12, (n, 1))
    gt = np.stack([speed * 0.5 * np.arange(1, S + 1), np.zeros((n, S))], -1)
    pred = gt[:, :T] + rng.normal(0, 0.4, (n, T, 2)).cumsum(1)
    lane = rng.choice([-3.5, 0.0, 3.5], (n, A))
    x0, v = rng.uniform(-20, 50, (n, A)), rng.uniform(0, 14, (n, A))
    xy = np.stack([x0[..., None] + v[..., None] * 0.5 * np.arange(T + 1), np.repeat(lane[..., None], T + 1, -1)], -1)
    agents_ = {"xy": xy, "yaw": rng.normal(0, 0.1, (n, A, T + 1)), "valid": np.ones((n, A, T + 1), bool),
               "size": np.stack([rng.uniform(0.4, 5.0, (n, A)), rng.uniform(0.4, 2.1, (n, A))], -1),
               "category": np.full((n, A), "vehicle.car", object)}
    times = np.tile(0.5 * np.arange(1, S + 1), (n, 1))
    fast = planning_timed.per_sample(CONV, _checked(pred, gt, None, times, agents_), _active(agents_))
    monkeypatch.setattr(planning_timed, "PRUNE_M", 1e3)          # every pair overlaps the grown ego box
    monkeypatch.setattr(planning_timed, "SURE_M", 1e3)           # no shrunk box has a positive size
    monkeypatch.setattr(planning_timed, "DECIDE_BY_VERTICES", False)   # no decision from the drawn vertices
    slow = planning_timed.per_sample(CONV, _checked(pred, gt, None, times, agents_), _active(agents_))
    assert fast["box_collision"].sum() > 25 and fast["gt_box_collision"].sum() > 50
    np.testing.assert_array_equal(fast["box_collision"], slow["box_collision"])
    np.testing.assert_array_equal(fast["gt_box_collision"], slow["gt_box_collision"])


def _random_boxes_px(rng, k, lo, hi):
    """``(k, 4, 2)`` float corners (pixels) of boxes 0.2-24 x 0.2-12 px at any angle, centres in [lo, hi)."""
    return np.stack([planning_timed._corners(*rng.uniform(lo, hi, 2), rng.uniform(-np.pi, np.pi),
                                             rng.uniform(0.2, 24), rng.uniform(0.2, 12)) for _ in range(k)])


def test_pil_draws_float_vertices_truncated_toward_zero():
    # the premise of bev_raster.float_pil_decided: the same pixels as the vertices cast to int, also across
    # the border (negative coordinates truncate upwards)
    from vatools.metrics import bev_raster

    rng = np.random.default_rng(8)
    for corners in _random_boxes_px(rng, 300, -6, 70):
        np.testing.assert_array_equal(bev_raster._float_fill((64, 64), corners[None], [(0, 0)]),
                                      bev_raster._float_fill((64, 64), np.trunc(corners)[None], [(0, 0)]))


def test_pil_outline_fill_rules_of_integer_polygons():
    # what float_pil_decided relies on, for fill=1, outline=1 on integer vertices: every vertex and every
    # lattice point in or on a strictly convex polygon is set, and nothing is set farther than
    # PIL_OUTLINE_REACH (less its 0.25 px margin) from the polygon
    from shapely import Point, Polygon

    from vatools.metrics import bev_raster

    rng = np.random.default_rng(4)
    reach = 0.0
    rows, cols = np.mgrid[0:64, 0:64]
    lattice = np.stack([cols.ravel(), rows.ravel()], -1)[None]
    for corners in _random_boxes_px(rng, 300, 20, 44):
        v = np.trunc(corners)
        fill = bev_raster._float_fill((64, 64), v[None], [(0, 0)])
        assert fill[v[:, 1].astype(int), v[:, 0].astype(int)].all()
        closed = bev_raster.closed_contains(v[None], lattice)[0].reshape(64, 64)
        assert fill[closed].all()
        hull = Polygon(v).convex_hull
        r, c = np.nonzero(fill)
        reach = max(reach, max(hull.distance(Point(x, y)) for x, y in zip(c, r, strict=True)))
    assert 0.3 < reach <= bev_raster.PIL_OUTLINE_REACH - 0.25


def test_vertex_decisions_agree_with_drawing():
    # float_pil_decided's sure overlaps share a drawn pixel and its sure separations share none; pairs of
    # boxes placed a few pixels apart, so that many are near the boundary
    from vatools.metrics import bev_raster

    rng = np.random.default_rng(6)
    ego = _random_boxes_px(rng, 400, 30, 34) + 470
    agents = ego.mean(1, keepdims=True) + _random_boxes_px(rng, 400, -14, 14)
    hit, apart = bev_raster.float_pil_decided(ego, agents)
    truth = np.array([(bev_raster._float_fill((1000, 1000), e[None], [(0, 0)])
                       & bev_raster._float_fill((1000, 1000), a[None], [(0, 0)])).any()
                      for e, a in zip(ego, agents, strict=True)])
    assert truth[hit].all() and not truth[apart].any()
    assert hit.any() and apart.any() and (hit | apart).mean() > 0.7


def test_float_fill_in_mode_l_sets_the_pixels_of_mode_1():
    # bev_raster._float_fill draws into mode "L" (fast to read); the release draws into mode "1"
    from vatools.metrics import bev_raster

    rng = np.random.default_rng(9)
    for _ in range(300):
        corners = planning_timed._corners(*rng.uniform(-6, 70, 2), rng.uniform(-np.pi, np.pi),
                                          rng.uniform(0.2, 30), rng.uniform(0.2, 12))   # some across the border
        image = Image.new("1", (64, 64), 0)
        ImageDraw.Draw(image).polygon([tuple(p) for p in corners.tolist()], fill=1, outline=1)
        np.testing.assert_array_equal(bev_raster._float_fill((64, 64), corners[None], [(0, 0)]),
                                      np.asarray(image, np.uint8) > 0)

"""Open-loop planning metrics: each preset's behaviour on hand-made cases derived from the anchor definitions.

Geometry shared by the cases (ego frame, x forward, y left): the legacy ego box is 4.084 m x 1.85 m with
its centre 0.5 m ahead of the waypoint, so at waypoint (x, 0) it spans x in [x - 1.542, x + 2.542] and
y in [-0.925, 0.925] and never turns. Every case keeps at least 0.5 m between a box edge and the nearest
decision boundary, so the legacy rasters' sub-cell quirks (labels rounded, probes truncated) cannot change
the outcome; those quirks are tested separately against a naive full-grid implementation.
"""

import numpy as np
import pytest

from vatools.metrics import bev_raster
from vatools.metrics.planning import (
    PRESETS,
    OpenLoopAccumulator,
    PlanningConventions,
    open_loop_metrics,
    per_sample_metrics,
)

T = 6


def straight(step_m, n=1, lateral=0.0):
    k = np.arange(1, T + 1)
    return np.tile(np.stack([step_m * k, np.full(T, lateral)], -1), (n, 1, 1))


def agents_of(boxes, n=1):
    """boxes: list of dicts with xy (T+1, 2) or (2,), yaw, size (l, w), category, valid (T+1,) (default all)."""
    A = len(boxes)
    out = {"xy": np.zeros((n, A, T + 1, 2)), "yaw": np.zeros((n, A, T + 1)), "size": np.ones((n, A, 2)),
           "category": np.full((n, A), "", dtype=object), "valid": np.zeros((n, A, T + 1), bool)}
    for a, b in enumerate(boxes):
        out["xy"][:, a] = np.broadcast_to(np.asarray(b["xy"], float), (T + 1, 2))
        out["yaw"][:, a] = b.get("yaw", 0.0)
        out["size"][:, a] = b["size"]
        out["category"][:, a] = b["category"]
        out["valid"][:, a] = b.get("valid", True)
    return out


def run(preset, pred, gt, agents, valid=None, **kw):
    return open_loop_metrics(pred, gt, valid, agents, conventions=preset, **kw).summary


def reported_col(summary):
    return [summary["reported"][f"Col@{t}s"] for t in (1, 2, 3)]


NO_AGENTS = agents_of([])


def test_l2_linear_error_both_protocols():
    # per-step error 0.1 k m (k = 1..6): per-step L2 at 1/2/3 s = e2, e4, e6 = 0.2/0.4/0.6;
    # averaged up to t = mean(e1..e2), mean(e1..e4), mean(e1..e6) = 0.15/0.25/0.35
    gt = straight(2.0)
    pred = gt + np.stack([np.zeros(T), 0.1 * np.arange(1, T + 1)], -1)
    for preset in PRESETS:
        s = run(preset, pred, gt, NO_AGENTS, pred_yaw=np.zeros((1, T)))
        assert [s[f"l2_at_{t}s"] for t in (1, 2, 3)] == pytest.approx([0.2, 0.4, 0.6])
        assert [s[f"l2_avg_to_{t}s"] for t in (1, 2, 3)] == pytest.approx([0.15, 0.25, 0.35])
        per_step = ("uniad_legacy", "vatools", "universe_nuscenes_legacy")
        expect = [0.2, 0.4, 0.6] if preset in per_step else [0.15, 0.25, 0.35]
        assert [s["reported"][f"L2@{t}s"] for t in (1, 2, 3)] == pytest.approx(expect), preset
        # the UNIVERSE nuScenes metric reports no mean over the horizons
        assert s["reported"].get("L2@avg") == (None if preset == "universe_nuscenes_legacy"
                                               else pytest.approx(np.mean(expect)))


def test_truncated_future():
    # two samples with error 0.1 k; the second has only 4 valid steps (its steps 5-6 are past the scene end)
    gt = straight(2.0, n=2)
    pred = gt + np.stack([np.zeros(T), 0.1 * np.arange(1, T + 1)], -1)
    valid = np.ones((2, T), bool)
    valid[1, 4:] = False
    agents = agents_of([], n=2)
    yaw = np.zeros((2, T))
    # drop (ST-P3, VAD, BEV-Planner): only the full sample -> 0.15/0.25/0.35, one sample used
    for preset in ("stp3_legacy", "vad_legacy", "bevplanner_legacy"):
        s = run(preset, pred, gt, agents, valid)
        assert [s["reported"][f"L2@{t}s"] for t in (1, 2, 3)] == pytest.approx([0.15, 0.25, 0.35])
        assert s["num_used"] == 1 and s["num_samples"] == 2
    # UniAD: the missing steps count as zero error over both samples: at 3 s (0.6 + 0) / 2 = 0.3
    s = run("uniad_legacy", pred, gt, agents, valid)
    assert [s["reported"][f"L2@{t}s"] for t in (1, 2, 3)] == pytest.approx([0.2, 0.4, 0.3])
    assert s["num_used"] == 2
    # vatools: each horizon over the samples that reach it: 1 s and 2 s over 2 samples, 3 s over 1
    s = run("vatools", pred, gt, agents, valid, pred_yaw=yaw)
    assert [s[f"l2_at_{t}s"] for t in (1, 2, 3)] == pytest.approx([0.2, 0.4, 0.6])
    assert (s["n"]["l2_at_1s"], s["n"]["l2_at_2s"], s["n"]["l2_at_3s"]) == (2, 2, 1)


def parked_car_case():
    # prediction at 4 m per step: x = 4, 8, ..., 24; GT barely moves (0.5 m per step) and never reaches the car.
    # A car at x = 14 (length 4.5: x in [11.75, 16.25]). Ego box hits it at steps 3 (x = 12: [10.46, 14.54])
    # and 4 (x = 16: [14.46, 18.54]); step 2 ends at 10.54 and step 5 starts at 18.46. Per-step [0,0,1,1,0,0].
    car = {"xy": [14.0, 0.0], "size": [4.5, 1.9], "category": "vehicle.car"}
    return straight(4.0), straight(0.5), agents_of([car])


@pytest.mark.parametrize("preset, expected", [
    ("stp3_legacy", [0.0, 0.5, 1 / 3]),     # mean of per-step up to 2/4/6 steps
    ("vad_legacy", [0.0, 0.5, 1 / 3]),
    ("uniad_legacy", [0.0, 1.0, 0.0]),      # value at steps 2/4/6: the ego is past the car at 3 s
    ("bevplanner_legacy", [0.0, 1.0, 1.0]),  # any collision up to t
    ("vatools", [0.0, 1.0, 1.0]),
])
def test_pred_hits_parked_car(preset, expected):
    pred, gt, agents = parked_car_case()
    s = run(preset, pred, gt, agents, pred_yaw=np.zeros((1, T)), gt_yaw=np.zeros((1, T)))
    assert reported_col(s) == pytest.approx(expected)
    assert s["collision_at_2s"] == 1.0 and s["num_gt_collisions"] == 0


def lateral_case():
    # the prediction moves sideways, 5 m left per step: waypoints (0, 5k). Cars turned 90° (yaw pi/2, 3 m long,
    # so y in [c - 1.5, c + 1.5], x in [1.65, 3.55]) at y = 10 and y = 20, i.e. beside steps 2 and 4.
    # Axis-aligned ego box (x in [-1.542, 2.542]) overlaps them at steps 2 and 4: per-step [0,1,0,1,0,0].
    # The yawed box (heading pi/2: x in [-0.925, 0.925]) misses them by 0.7 m: no collision.
    cars = [{"xy": [2.6, y], "yaw": np.pi / 2, "size": [3.0, 1.9], "category": "vehicle.car"} for y in (10.0, 20.0)]
    pred = np.stack([np.zeros(T), 5.0 * np.arange(1, T + 1)], -1)[None]
    return pred, straight(0.5), agents_of(cars)


@pytest.mark.parametrize("preset, expected", [
    ("stp3_legacy", [0.5, 0.5, 1 / 3]),
    ("vad_legacy", [0.5, 0.5, 1 / 3]),
    ("uniad_legacy", [1.0, 1.0, 0.0]),
    ("bevplanner_legacy", [0.0, 0.0, 0.0]),  # heading from the 5 m waypoint steps: pi/2
    ("vatools", [0.0, 0.0, 0.0]),            # heading given: pi/2
])
def test_yaw_matters_for_lateral_motion(preset, expected):
    pred, gt, agents = lateral_case()
    s = run(preset, pred, gt, agents, pred_yaw=np.full((1, T), np.pi / 2), gt_yaw=np.zeros((1, T)))
    assert reported_col(s) == pytest.approx(expected)


def single_step_case(category="vehicle.car"):
    # prediction at 3 m per step; a crossing object (yaw pi/2) at x = 6.5 moves 8 m left per step and is on the
    # path only at step 2 (y_k = 8 (k - 2)): the ego box at step 2 spans x in [4.46, 8.54]. GT creeps (0.2 m/step).
    k = np.arange(T + 1)
    xy = np.stack([np.full(T + 1, 6.5), 8.0 * (k - 2)], -1)
    size = [4.5, 1.9] if category.startswith("vehicle") else [0.6, 0.6]
    return straight(3.0), straight(0.2), agents_of([{"xy": xy, "yaw": np.pi / 2, "size": size,
                                                     "category": category}])


@pytest.mark.parametrize("preset, expected", [
    ("stp3_legacy", [0.5, 0.25, 1 / 6]),
    ("vad_legacy", [0.5, 0.25, 1 / 6]),
    ("uniad_legacy", [1.0, 0.0, 0.0]),
    ("bevplanner_legacy", [1.0, 1.0, 1.0]),
    ("vatools", [1.0, 1.0, 1.0]),
])
def test_single_step_collision(preset, expected):
    s = run(preset, *single_step_case(), pred_yaw=np.zeros((1, T)))
    assert reported_col(s) == pytest.approx(expected)


@pytest.mark.parametrize("category, counted_by", [
    # ST-P3, VAD and UNIVERSE (B2D) draw vehicle.* and human.*; UniAD and BEV-Planner vehicles only; vatools adds
    # barriers/cones; UNIVERSE's nuScenes metric draws every annotated category
    ("human.pedestrian.adult", {"stp3_legacy", "vad_legacy", "universe_b2d_legacy", "vatools",
                                "universe_nuscenes_legacy"}),
    ("movable_object.barrier", {"vatools", "universe_nuscenes_legacy"}),
    ("vehicle.bicycle", set(PRESETS)),
    ("static_object.bicycle_rack", {"universe_nuscenes_legacy"}),
])
def test_occupancy_classes(category, counted_by):
    pred, gt, agents = single_step_case(category)
    for preset in PRESETS:
        s = run(preset, pred, gt, agents, pred_yaw=np.zeros((1, T)))
        assert (s["collision_at_1s"] == 1.0) == (preset in counted_by), (preset, category)


def test_gt_collision_masked_by_legacy_presets_only():
    # GT and prediction are the same and both run into the parked car of parked_car_case
    pred, _, agents = parked_car_case()
    for preset in PRESETS:
        s = run(preset, pred, pred, agents, pred_yaw=np.zeros((1, T)), gt_yaw=np.zeros((1, T)))
        assert s["num_gt_collisions"] == 1
        masked = preset != "vatools"
        assert (s["collision_any_to_3s"] == 0.0) == masked, preset


def test_agents_that_appear_later():
    # the car of parked_car_case is annotated only from step 2 on: VAD follows agents annotated now and ST-P3
    # and UNIVERSE's B2D metric keep agents seen now, so none draws it; UniAD, BEV-Planner and vatools use each
    # step's boxes
    pred, gt, agents = parked_car_case()
    agents["valid"][0, 0, :2] = False
    for preset in PRESETS:
        s = run(preset, pred, gt, agents, pred_yaw=np.zeros((1, T)))
        assert (s["collision_at_2s"] == 1.0) == (preset not in ("stp3_legacy", "vad_legacy",
                                                                  "universe_b2d_legacy")), preset


def test_vad_tracks_stop_at_the_first_gap():
    # annotated now, missing at step 2, back at steps 3-4: VAD's chain stops at the gap; UniAD draws steps 3-4
    pred, gt, agents = parked_car_case()
    agents["valid"][0, 0, 2] = False
    assert run("vad_legacy", pred, gt, agents)["collision_avg_to_3s"] == 0.0
    assert run("uniad_legacy", pred, gt, agents)["collision_at_2s"] == 1.0


def test_vad_point_probe_bug_only_behind_the_flag():
    # prediction at 2 m per step; a truck (8 m x 2.5 m) at (30, 25), far from the path. VAD's buggy probe reads
    # about (x + 25.1, y + 25.1): x' = 27.1, 29.1, 31.1, 33.1 fall inside [26, 34] at steps 1-4, 35.1 at step 5
    # does not: point collision [1,1,1,1,0,0] -> averaged up to 1/2/3 s: 1, 1, 4/6. No box collision.
    truck = {"xy": [30.0, 25.0], "size": [8.0, 2.5], "category": "vehicle.truck"}
    pred, gt, agents = straight(2.0), straight(2.0), agents_of([truck])
    buggy = PlanningConventions.preset("vad_legacy", vad_point_probe_bug=True)
    s = run(buggy, pred, gt, agents)
    assert [s[f"point_collision_avg_to_{t}s"] for t in (1, 2, 3)] == pytest.approx([1.0, 1.0, 4 / 6])
    assert s["collision_avg_to_3s"] == 0.0
    for preset in PRESETS:   # (UNIVERSE's nuScenes metric has no point probe)
        assert run(preset, pred, gt, agents, pred_yaw=np.zeros((1, T))).get("point_collision_avg_to_3s", 0.0) == 0.0


def test_point_probe_off_by_one_cell_quirk():
    # The 0.5 m legacy grids round labels ((p + 50) / 0.5) but truncate probes ((p + 49.75) / 0.5), so a probe
    # reads the cell one index below the label cell of the same point. A car whose right edge is 0.2 m left of
    # the waypoints (y in [0.2, 2.1]): UniAD's columns are x_l = -y, the car covers x_l in [-2.1, -0.2], label
    # columns round((x_l + 50) / 0.5) = 96 ... 100; the probe at x_l = 0 reads trunc(49.75 / 0.5) = 99 -> a point
    # collision although the waypoint is outside the car. ST-P3's columns are +y: labels 100 ... 104, probe 99,
    # no point collision. (The GT is moved 5 m right so that GT masking does not hide the probe.)
    car = {"xy": [10.0, 1.15], "size": [30.0, 1.9], "category": "vehicle.car"}
    pred = gt = straight(1.0)
    agents = agents_of([car])
    assert run("uniad_legacy", pred, gt, agents, valid=None)["point_collision_at_1s"] == 0.0  # GT box masks it
    per, _ = per_sample_metrics(pred, gt + [0.0, -5.0], None, agents, conventions="uniad_legacy")
    assert per["point_collision"][0].all()
    per, _ = per_sample_metrics(pred, gt + [0.0, -5.0], None, agents, conventions="stp3_legacy")
    assert not per["point_collision"][0].any()
    # the exact geometry agrees with the truth: the waypoint is outside the car
    per, _ = per_sample_metrics(pred, gt + [0.0, -5.0], None, agents, conventions="vatools",
                                pred_yaw=np.zeros((1, T)))
    assert not per["point_collision"][0].any()


def naive_raster_hits(style, conv, xy, heading, agents_xy, agents_yaw, agents_size, active):
    """Reference: one full grid per (sample, step), one fill per agent (cv2.fillPoly, PIL for the universe
    style), as the anchors do; the footprint's cells and the point probe read from it. Returns (box, point)."""
    import cv2

    from vatools.metrics.geometry import box_corners

    g = bev_raster.grid_of(style)
    rc = bev_raster.footprint_cells(style, conv.ego_length_m, conv.ego_width_m, conv.ego_offset_m)
    probe, inside = bev_raster.probe_cells(style, xy, vad_point_probe_bug=conv.vad_point_probe_bug)
    N, A = agents_xy.shape[:2]
    box, point = np.zeros((N, T), bool), np.zeros((N, T), bool)
    for n in range(N):
        for k in range(T):
            grid = np.zeros((g.size, g.size), np.uint8)
            for a in range(A):
                if not active[n, a, k + 1]:
                    continue
                c = box_corners(agents_xy[n, a, k + 1, 0], agents_xy[n, a, k + 1, 1], agents_yaw[n, a, k + 1],
                                agents_size[n, a, 0], agents_size[n, a, 1])
                vertices = bev_raster.label_vertices(style, c).astype(np.int32)
                if style in bev_raster.PIL_STYLES:
                    bev_raster._pil_fill(grid, [vertices])
                else:
                    cv2.fillPoly(grid, [vertices], 1)
            h = None if heading is None else heading[n, k:k + 1]
            cells = bev_raster.ego_cells(style, xy[n, k:k + 1], h, rc)[0]
            box[n, k] = grid[cells[:, 0], cells[:, 1]].any()
            point[n, k] = inside[n, k] and grid[probe[n, k, 0, 0], probe[n, k, 0, 1]] > 0
    return box, point


@pytest.mark.parametrize("preset", ["stp3_legacy", "uniad_legacy", "vad_legacy", "bevplanner_legacy",
                                    "universe_b2d_legacy", "vad_point_probe_bug"])
def test_tiled_raster_equals_full_grid_reference(preset):
    from vatools.metrics.planning import CATEGORY_CODES, _agent_active, _neighbours, _raster_collisions

    rng = np.random.default_rng(1)
    N, A = 12, 10
    conv = (PlanningConventions.preset("vad_legacy", vad_point_probe_bug=True) if preset == "vad_point_probe_bug"
            else PlanningConventions.preset(preset))
    xy = np.cumsum(rng.normal([2.5, 0], [1.5, 1.2], (N, T, 2)), 1)
    xy[0] += 48.0  # runs off the grid: footprint cells clipped to the border
    heading = rng.uniform(-np.pi, np.pi, (N, T))
    a_xy = xy[:, None, :1] + rng.uniform(-12, 25, (N, A, 1, 2)) + rng.normal(0, 1.5, (N, A, T + 1, 2))
    if conv.vad_point_probe_bug:   # VAD's probe reads ~25 m forward and left of the waypoint: agents there too
        a_xy[:, :4] = xy[:, None, :1] + [25.0, 25.0] + rng.normal(0, 3.0, (N, 4, T + 1, 2))
    a_yaw = rng.uniform(-np.pi, np.pi, (N, A, T + 1))
    size = np.stack([rng.uniform(0.5, 12, (N, A)), rng.uniform(0.5, 3, (N, A))], -1)
    cats = np.array(["vehicle.car", "human.pedestrian.adult", "vehicle.truck"],
                    dtype=object)[rng.integers(3, size=(N, A))]
    valid = rng.random((N, A, T + 1)) < 0.85
    active = _agent_active(conv, np.vectorize(CATEGORY_CODES.index)(cats), valid)
    boxes = np.concatenate([a_xy, a_yaw[..., None], np.broadcast_to(size[:, :, None], (N, A, T + 1, 2))], -1)
    h = heading if conv.raster_style == "bevplanner" else None
    box, point = _raster_collisions(conv, xy, h, boxes, active, _neighbours(xy, boxes, valid))
    want_box, want_point = naive_raster_hits(conv.raster_style, conv, xy, h, a_xy, a_yaw, size, active)
    assert box.any() and not box.all() and point.any()
    assert np.array_equal(box, want_box)
    assert np.array_equal(point, want_point)


@pytest.mark.parametrize("style", ["stp3", "uniad", "vad", "universe", "bevplanner"])
def test_geometric_decisions_agree_with_the_drawn_raster(style):
    """Every pair bev_raster.decided_pairs calls a sure hit (miss) is a hit (miss) of the real fill.

    Boxes of 0.2-6 m at any yaw are put within a few metres of the ego footprint (and of a point probe), so
    many pairs are near the boundary; each truth is one full grid with the one polygon filled as the
    anchor fills it (cv2.fillPoly, or PIL for the universe style), read at the query's cells.
    """
    import cv2

    from vatools.metrics.geometry import box_corners

    rng = np.random.default_rng(11)
    g = bev_raster.grid_of(style)
    K = 150 if style == "bevplanner" else 500
    xy = rng.uniform(-6, 6, (K, 1, 2))
    xy[:10] += [44.0, 44.0]                                  # footprints clipped at the grid's border
    heading = rng.uniform(-np.pi, np.pi, (K, 1)) if style == "bevplanner" else None
    rc = bev_raster.footprint_cells(style, 4.084, 1.85, 1.0)
    n, t = np.arange(K), np.zeros(K, int)
    boxes = np.stack([xy[:, 0, 0] + rng.uniform(-4, 4, K), xy[:, 0, 1] + rng.uniform(-3, 3, K),
                      rng.uniform(-np.pi, np.pi, K), rng.uniform(0.2, 6, K), rng.uniform(0.2, 2.5, K)], -1)
    polys = bev_raster.label_vertices(style, box_corners(*boxes.T))
    probe, _ = bev_raster.probe_cells(style, xy)
    for queries in (bev_raster.FootprintQueries(style, xy, heading, rc), bev_raster.ProbeQueries(probe)):
        hit, miss = bev_raster.decided_pairs(style, queries, n, t, queries.corners(n, t), polys)
        truth = np.zeros(K, bool)
        for k in range(K):
            grid = np.zeros((g.size, g.size), np.uint8)
            if style in bev_raster.PIL_STYLES:
                bev_raster._pil_fill(grid, [polys[k]])
            else:
                cv2.fillPoly(grid, [polys[k].astype(np.int32)], 1)
            cells = queries.cells(n[k:k + 1], t[k:k + 1])[0]
            truth[k] = grid[cells[:, 0], cells[:, 1]].any()
        assert not (hit & miss).any()
        assert truth[hit].all() and not truth[miss].any()
        # the decisions matter: most pairs are decided (77-91 % here), on both sides
        assert hit.any() and miss.any() and (hit | miss).mean() > 0.7


def test_footprint_queries_need_a_full_rectangle():
    # the geometric decisions read a footprint's cells as the rectangle of its corners
    from vatools.metrics.errors import MetricError

    rc = bev_raster.footprint_cells("vad", 4.084, 1.85, 0.5)
    bev_raster.FootprintQueries("vad", np.zeros((1, 1, 2)), None, rc)
    with pytest.raises(MetricError, match="not a full rectangle"):
        bev_raster.FootprintQueries("vad", np.zeros((1, 1, 2)), None, rc[1:])


def test_fill_reach_margins():
    """The fill rules bev_raster relies on: fills reach at most FILL_REACH (cv2) / PIL_FILL_REACH (PIL) cells
    beyond an integer-vertex polygon, and fill its vertices and every cell inside or on the boundary of a
    strictly convex one."""
    import cv2
    from shapely import Point, Polygon

    rng = np.random.default_rng(3)
    reach = {"cv2": 0.0, "pil": 0.0}
    for _ in range(300):
        L, W, yaw = rng.uniform(0.3, 20), rng.uniform(0.3, 8), rng.uniform(-np.pi, np.pi)
        c, s = np.cos(yaw), np.sin(yaw)
        local = np.array([[-L, -W], [L, -W], [L, W], [-L, W]]) / 2
        v = np.rint(rng.uniform(15, 35, 2) + local @ [[c, s], [-s, c]]).astype(np.int32)   # (col, row)
        fills = {"cv2": cv2.fillPoly(np.zeros((50, 50), np.uint8), [v], 1), "pil": np.zeros((50, 50), np.uint8)}
        bev_raster._pil_fill(fills["pil"], [v])
        hull = Polygon(v).convex_hull
        e = np.roll(v, -1, 0) - v
        turn = e[:, 0] * np.roll(e, -1, 0)[:, 1] - e[:, 1] * np.roll(e, -1, 0)[:, 0]
        rows, cols = np.mgrid[0:50, 0:50]
        # on the inner side of every edge (unnormalised crosses: only their sign is used)
        depth = np.min([np.sign(turn[0]) * (e[i, 0] * (rows - v[i, 1]) - e[i, 1] * (cols - v[i, 0]))
                        for i in range(4)], 0)
        for name, fill in fills.items():
            r, c_ = np.nonzero(fill)
            reach[name] = max(reach[name], max(hull.distance(Point(x, y)) for x, y in zip(c_, r, strict=True)))
            assert fill[v[:, 1], v[:, 0]].all()
            if (turn * np.sign(turn[0]) > 0).all():
                assert fill[depth >= 0].all()
    assert reach["cv2"] <= bev_raster.FILL_REACH - 0.4 and reach["pil"] <= bev_raster.PIL_FILL_REACH - 0.5


def test_legacy_footprint_cells():
    # the research note's figure: 32 cells, rows 97-104 (forward) x columns 98-101 (lateral)
    rc = bev_raster.footprint_cells("uniad", 4.084, 1.85, 0.5)
    assert len(rc) == 32 and set(rc[:, 0]) == set(range(97, 105)) and set(rc[:, 1]) == set(range(98, 102))


def random_batch(seed, N=40, A=9):
    rng = np.random.default_rng(seed)
    gt = np.cumsum(rng.normal([3, 0], [1, 0.5], (N, T, 2)), 1)
    pred = gt + rng.normal(0, 1.0, gt.shape)
    valid = np.ones((N, T), bool)
    valid[rng.random(N) < 0.3, 3:] = False
    xy = gt[:, None, :1] + rng.uniform(-8, 20, (N, A, 1, 2)) + np.zeros((N, A, T + 1, 2))
    agents = {"xy": xy, "yaw": rng.uniform(-3, 3, (N, A, T + 1)),
              "size": np.stack([rng.uniform(1, 6, (N, A)), rng.uniform(0.5, 2.5, (N, A))], -1),
              "category": np.array(["vehicle.car", "human.pedestrian.adult"],
                                   dtype=object)[rng.integers(2, size=(N, A))],
              "valid": rng.random((N, A, T + 1)) < 0.9}
    return pred, gt, valid, agents, rng.uniform(-0.3, 0.3, (N, T))


@pytest.mark.parametrize("preset", PRESETS)
def test_streaming_and_merging_equal_one_shot(preset):
    pred, gt, valid, agents, yaw = random_batch(3)
    one = open_loop_metrics(pred, gt, valid, agents, conventions=preset, pred_yaw=yaw).summary
    shards = []
    for lo, hi in ((0, 7), (7, 8), (8, 40)):  # uneven batches, one of size 1
        acc = OpenLoopAccumulator(preset)
        acc.update(pred[lo:hi], gt[lo:hi], valid[lo:hi], {k: v[lo:hi] for k, v in agents.items()},
                   pred_yaw=yaw[lo:hi])
        shards.append(acc)
    merged = shards[0].merge(shards[1]).merge(shards[2])
    restored = OpenLoopAccumulator(preset)
    restored.load_state_dict(merged.state_dict())
    for summary in (merged.compute(), restored.compute()):
        for key, value in one.items():
            if isinstance(value, float):
                assert summary[key] == pytest.approx(value, rel=1e-12, abs=1e-15, nan_ok=True), key
            elif key == "reported":
                assert summary[key] == pytest.approx(value, rel=1e-12, abs=1e-15, nan_ok=True)
            else:
                assert summary[key] == value, key


def test_inputs_are_not_mutated():
    pred, gt, valid, agents, yaw = random_batch(4)
    copies = [a.copy() for a in (pred, gt, valid, yaw)] + [{k: v.copy() for k, v in agents.items()}]
    for arr in (pred, gt, valid, yaw, *agents.values()):
        arr.setflags(write=False)  # a write would raise
    for preset in PRESETS:
        open_loop_metrics(pred, gt, valid, agents, conventions=preset, pred_yaw=yaw)
    for a, b in zip((pred, gt, valid, yaw), copies[:4], strict=True):
        assert np.array_equal(a, b)
    for k, v in agents.items():
        assert np.array_equal(v, copies[4][k])


@pytest.mark.parametrize("mutate, match", [
    (lambda a: a.update(pred_xy=np.zeros((3, T, 2))), r"pred_xy: expected shape \(2, \*, 2\), got \(3, 6, 2\)"),
    (lambda a: a["pred_xy"].__setitem__((1, 2, 0), np.nan), "pred_xy: non-finite value at sample 1, step 2"),
    (lambda a: a["agents"]["category"].__setitem__((0, 1), "vehicle.spaceship"),
     "unknown category 'vehicle.spaceship'"),
    (lambda a: a.update(agents={}), "agents: empty"),
    (lambda a: a["agents"].pop("yaw"), r"agents: missing keys \['yaw'\]"),
    (lambda a: a["agents"]["xy"].__setitem__((0, 0, 3, 1), np.inf),
     "agents: non-finite box at sample 0, agent 0, step 3"),
    (lambda a: a.update(gt_valid=np.ones((2, 5), bool)), r"gt_valid: expected shape \(2, 6\)"),
])
def test_bad_input_errors(mutate, match):
    pred, gt, valid, agents, yaw = random_batch(5, N=2, A=3)
    args = {"pred_xy": pred.copy(), "gt_xy": gt, "gt_valid": valid, "agents": {k: v.copy() for k, v in agents.items()}}
    mutate(args)
    with pytest.raises(ValueError, match=match):
        open_loop_metrics(**args)


def test_conventions_round_trip_and_validation():
    for preset in PRESETS:
        c = PlanningConventions.preset(preset)
        assert PlanningConventions.from_dict(c.to_dict()) == c and c.name == preset
    with pytest.raises(ValueError, match="collision_counting"):
        PlanningConventions(collision_counting="sometimes")
    with pytest.raises(ValueError, match="unknown planning protocol"):
        PlanningConventions.preset("uniad")
    with pytest.raises(ValueError, match="multiple of dt_s"):
        PlanningConventions(horizons_s=(1.2,))


def test_any_batch_size_and_empty_agent_arrays():
    pred, gt, _, agents, yaw = random_batch(6, N=1, A=0)
    s = open_loop_metrics(pred, gt, np.ones((1, T), bool), agents, pred_yaw=yaw).summary
    assert s["collision_any_to_3s"] == 0.0 and s["num_samples"] == 1


def test_presets_scored_together_equal_each_alone_and_chunks_do_not_matter(monkeypatch):
    # the shared path (one input check, cached agent activity / headings / GT collisions, chunked batches)
    # must give every preset exactly what a call of its own gives
    import pathlib
    import sys

    import vatools.metrics.planning as planning

    sys.path.insert(0, str(pathlib.Path(__file__).parents[1] / "benchmarks"))
    from planning_bench import make_inputs

    pred, gt, valid, agents, pred_yaw = make_inputs(300, 12, seed=4)
    together = planning.open_loop_metrics_by_preset(pred, gt, valid, agents, pred_yaw=pred_yaw)
    monkeypatch.setattr(planning, "CHUNK", 37)          # many uneven chunks
    chunked = planning.open_loop_metrics_by_preset(pred, gt, valid, agents, pred_yaw=pred_yaw)
    assert set(together) == set(planning.PRESETS)
    for name in planning.PRESETS:
        alone = planning.open_loop_metrics(pred, gt, valid, agents, conventions=name, pred_yaw=pred_yaw)
        for r in (together[name], chunked[name]):
            assert r.summary == alone.summary
            for k in ("l2", "box_collision", "point_collision", "gt_box_collision", "used"):
                assert np.array_equal(r.per_sample[k], alone.per_sample[k], equal_nan=k == "l2")

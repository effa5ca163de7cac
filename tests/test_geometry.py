"""Exact box geometry against shapely on random boxes."""

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st
from shapely.geometry import Point, Polygon

from vatools.metrics.geometry import box_corners, boxes_overlap, headings_from_waypoints, point_in_box


def shapely_box(b):
    return Polygon(box_corners(*b))


def test_sat_agrees_with_shapely_on_random_pairs():
    rng = np.random.default_rng(0)
    n = 5000
    a = np.c_[rng.uniform(-3, 3, (n, 2)), rng.uniform(-np.pi, np.pi, n), rng.uniform(0.3, 6, (n, 2))]
    b = np.c_[rng.uniform(-3, 3, (n, 2)), rng.uniform(-np.pi, np.pi, n), rng.uniform(0.3, 6, (n, 2))]
    fast = boxes_overlap(a, b)
    checked = 0
    for i in range(n):
        pa, pb = shapely_box(a[i]), shapely_box(b[i])
        area, gap = pa.intersection(pb).area, pa.distance(pb)
        if area < 1e-9 and gap < 1e-9:
            continue  # touching within rounding: defined as no overlap, but shapely cannot tell reliably
        assert fast[i] == (area > 0), (a[i], b[i], area)
        checked += 1
    assert checked > 4900 and 0.2 < fast.mean() < 0.8  # both outcomes are well represented


def test_touching_boxes_do_not_overlap():
    a = np.array([0.0, 0.0, 0.0, 2.0, 2.0])
    b = np.array([2.0, 0.0, 0.0, 2.0, 2.0])  # shares the edge x = 1
    assert not boxes_overlap(a, b)
    assert boxes_overlap(a, b - [1e-9, 0, 0, 0, 0])
    assert not point_in_box(1.0, 0.0, a) and point_in_box(0.999, 0.0, a)


@settings(max_examples=300, deadline=None)
@given(st.floats(-5, 5), st.floats(-5, 5), st.floats(-4, 4), st.floats(0.2, 5), st.floats(0.2, 5),
       st.floats(-6, 6), st.floats(-6, 6))
def test_point_in_box_matches_shapely(cx, cy, yaw, length, width, px, py):
    box = np.array([cx, cy, yaw, length, width])
    poly = shapely_box(box)
    d = poly.exterior.distance(Point(px, py))
    if d > 1e-7:
        assert point_in_box(px, py, box) == poly.contains(Point(px, py))


def test_sat_broadcasts():
    rng = np.random.default_rng(1)
    ego = np.c_[rng.normal(size=(4, 3, 2)).reshape(-1, 2), np.zeros(12), np.full(12, 4.0),
                np.full(12, 2.0)].reshape(4, 3, 5)
    agents = np.c_[rng.normal(size=(4 * 7, 2)) * 3, rng.uniform(-3, 3, 28), np.full(28, 4.0),
                   np.full(28, 2.0)].reshape(4, 7, 5)
    grid = boxes_overlap(ego[:, :, None], agents[:, None])
    loop = np.array([[[boxes_overlap(ego[n, t], agents[n, a]) for a in range(7)] for t in range(3)] for n in range(4)])
    assert grid.shape == (4, 3, 7) and np.array_equal(grid, loop)


def test_headings_from_waypoints():
    xy = np.array([[[2.0, 0.0], [2.0, 0.5], [2.0, 3.0]]])  # steps: (2, 0), (0, 0.5) short, (0, 2.5)
    assert np.allclose(headings_from_waypoints(xy, short_step="hold"), [[0.0, 0.0, np.pi / 2]])
    assert np.allclose(headings_from_waypoints(xy, short_step="zero"), [[0.0, 0.0, np.pi / 2]])
    xy = np.array([[[0.0, 2.0], [0.0, 2.5]]])  # first step points left, second is short
    assert np.allclose(headings_from_waypoints(xy, short_step="hold"), [[np.pi / 2, np.pi / 2]])
    assert np.allclose(headings_from_waypoints(xy, short_step="zero"), [[np.pi / 2, 0.0]])

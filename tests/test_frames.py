import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from vatools import frames

coord = st.floats(-1e3, 1e3, allow_nan=False)
angle = st.floats(-20.0, 20.0, allow_nan=False)
pose = st.tuples(coord, coord, angle).map(np.array)


def close_pose(a, b, tol=1e-7):
    return np.allclose(a[:2], b[:2], atol=tol) and abs(frames.wrap_angle(a[2] - b[2])) < tol


def test_wrap_angle_range_and_endpoints():
    a = np.linspace(-50, 50, 10001)
    w = frames.wrap_angle(a)
    assert (w > -np.pi).all() and (w <= np.pi).all()
    assert np.allclose(np.sin(w), np.sin(a)) and np.allclose(np.cos(w), np.cos(a))
    assert frames.wrap_angle(np.pi) == np.pi
    assert frames.wrap_angle(-np.pi) == np.pi


@settings(max_examples=300, deadline=None)
@given(pose, pose)
def test_inverse_round_trip(a, b):
    assert close_pose(frames.compose(frames.inverse(a), frames.compose(a, b)), b, 1e-6)
    assert close_pose(frames.compose(a, frames.inverse(a)), np.zeros(3), 1e-9)


@settings(max_examples=300, deadline=None)
@given(pose, pose, pose)
def test_composition_is_associative(a, b, c):
    left = frames.compose(frames.compose(a, b), c)
    right = frames.compose(a, frames.compose(b, c))
    assert close_pose(left, right, 1e-6)


@settings(max_examples=200, deadline=None)
@given(pose, st.tuples(coord, coord).map(np.array))
def test_points_round_trip(ego, p):
    local = frames.global_to_ego_points(p, ego)
    assert np.allclose(frames.ego_to_global_points(local, ego), p, atol=1e-7)
    # the distance to the ego origin is preserved
    assert np.isclose(np.hypot(*local), np.hypot(*(p - ego[:2])), atol=1e-7)


def test_global_to_ego_by_hand():
    # ego at (10, 5) facing north (yaw pi/2): a point 3 m north is 3 m ahead (x), one 2 m west is 2 m left (y)
    ego = np.array([10.0, 5.0, np.pi / 2])
    pts = np.array([[10.0, 8.0], [8.0, 5.0]])
    assert np.allclose(frames.global_to_ego_points(pts, ego), [[3.0, 0.0], [0.0, 2.0]])
    # a box heading east is at yaw -pi/2 in the ego frame
    assert np.isclose(frames.global_to_ego_poses(np.array([12.0, 5.0, 0.0]), ego)[2], -np.pi / 2)


def test_relative_batched_equals_loop():
    rng = np.random.default_rng(0)
    a = rng.normal(size=(7, 3))
    b = rng.normal(size=(7, 5, 3))
    batched = frames.relative(a[:, None], b)
    loop = np.stack([[frames.relative(a[i], b[i, j]) for j in range(5)] for i in range(7)])
    assert np.allclose(batched, loop)


def test_yaw_from_quaternion():
    for yaw in np.linspace(-3, 3, 13):
        q = np.array([np.cos(yaw / 2), 0, 0, np.sin(yaw / 2)])
        assert np.isclose(frames.yaw_from_quaternion(q), yaw)

"""The renderer draws what the documented camera model projects (pixel error <= 1 px)."""

import numpy as np
import pytest

from vatools.synthetic import default_camera
from vatools.synthetic.render import FrameRenderer, world_to_pixels
from vatools.synthetic.road import Route
from vatools.synthetic.world import NUM_TICKS, AgentTrack, LaneLine, Scene


def project_documented(points_ego, camera):
    """Pinhole projection written out from the documented K and cam_to_ego (ego frame on the ground)."""
    ego_to_cam = np.linalg.inv(camera.cam_to_ego)
    p = points_ego @ ego_to_cam[:3, :3].T + ego_to_cam[:3, 3]
    uv = p @ camera.K.T
    return uv[:, :2] / uv[:, 2:3]


def flat_scene(agents=(), lines=()):
    route = Route.from_curvature((0.0, 0.0), 0.0, [(200.0, 0.0)])
    ego = np.zeros((NUM_TICKS, 3))  # parked at the origin facing +x: world frame = ego frame
    road = [np.array([[-50.0, -80.0], [250.0, -80.0], [250.0, 80.0], [-50.0, 80.0]])]
    return Scene(name="flat", index=0, seed=0, scenario="straight", split="test", route=route, ego_poses=ego,
                 ego_speed=np.zeros(NUM_TICKS), agents=list(agents), drivable_area=road, lane_lines=list(lines))


@pytest.fixture(scope="module")
def camera():
    return default_camera()


def test_lane_marking_lands_on_its_projection(camera):
    line_y = 2.0
    scene = flat_scene(lines=[LaneLine(np.array([[3.0, line_y], [120.0, line_y]]), "edge")])
    img = FrameRenderer(scene, camera).render(0)
    xs = np.linspace(6.0, 30.0, 200)
    uv = project_documented(np.stack([xs, np.full_like(xs, line_y), np.zeros_like(xs)], -1), camera)
    checked = 0
    for row in range(int(np.ceil(uv[:, 1].min())), int(np.floor(uv[:, 1].max())) + 1):
        u_expected = np.interp(row, uv[::-1, 1], uv[::-1, 0])  # v decreases with distance
        bright = np.flatnonzero(img[row, :, 0] > 180)
        bright = bright[np.abs(bright - u_expected) < 15]
        assert bright.size, f"no marking drawn on row {row}"
        assert abs(bright.mean() - u_expected) <= 1.0, (row, bright.mean(), u_expected)
        checked += 1
    assert checked > 20


def test_box_corners_land_on_their_projection(camera):
    poses = np.tile([15.0, -1.0, 0.4], (NUM_TICKS, 1))
    box = AgentTrack("a", "vehicle.car", 4.5, 1.9, 1.6, poses, color=(255, 0, 0))
    img = FrameRenderer(flat_scene(agents=[box]), camera).render(0)
    red = (img[..., 0] > 100) & (img[..., 1] < 40) & (img[..., 2] < 40)
    rows, cols = np.nonzero(red)
    c, s = np.cos(0.4), np.sin(0.4)
    dx = np.array([-1, 1, 1, -1]) * 2.25
    dy = np.array([-1, -1, 1, 1]) * 0.95
    base = np.stack([15 + c * dx - s * dy, -1 + s * dx + c * dy], -1)
    corners = np.concatenate([np.c_[base, np.zeros(4)], np.c_[base, np.full(4, 1.6)]])
    uv = project_documented(corners, camera)
    # the filled silhouette spans exactly the projected corners' extent
    assert abs(cols.min() - uv[:, 0].min()) <= 1.0 and abs(cols.max() - uv[:, 0].max()) <= 1.0
    assert abs(rows.min() - uv[:, 1].min()) <= 1.0 and abs(rows.max() - uv[:, 1].max()) <= 1.0
    # and the renderer's own projection helper agrees with the documented formula
    uv_helper, depth = world_to_pixels(corners, np.zeros(3), camera)
    assert np.allclose(uv_helper, uv) and (depth > 0).all()


def test_box_behind_the_near_plane_is_clipped_not_crashing(camera):
    # a long truck beside the ego whose rear is behind the camera: its side face crosses the near plane
    poses = np.tile([3.0, -2.6, 0.0], (NUM_TICKS, 1))
    truck = AgentTrack("t", "vehicle.truck", 12.0, 2.4, 3.0, poses, color=(255, 0, 0))
    img = FrameRenderer(flat_scene(agents=[truck]), camera).render(0)
    red = (img[..., 0] > 100) & (img[..., 1] < 40) & (img[..., 2] < 40)
    assert red.mean() > 0.05
    assert red[:, -1].any()  # the clipped face reaches the right image border (the truck is on the right)


def test_frames_follow_the_ego_motion():
    # frames at different ticks of a moving ego differ; the same tick renders identically
    from vatools.synthetic import make_scene

    scene = make_scene(0, 2)
    r = FrameRenderer(scene, default_camera(224, 128))
    a, b = r.render(10), r.render(20)
    assert a.shape == (128, 224, 3) and a.dtype == np.uint8
    assert np.abs(a.astype(int) - b).mean() > 5
    assert np.array_equal(a, FrameRenderer(scene, default_camera(224, 128)).render(10))

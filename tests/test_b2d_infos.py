"""Bench2DriveZoo's ``b2d_infos_<split>.pkl`` read into Samples with the GT its VAD dataset computes.

``b2d_frame`` writes one frame as ``prepare_B2D.py`` does, from a right-handed world pose: ``world2lidar`` and
``lidar2ego`` 4x4 (the LiDAR turned -90 degrees: x right, y forward, mounted 1.5 m ahead of the ego origin),
boxes with their LiDAR-frame centre, size (w, l, h) and SECOND yaw (``-yaw - pi/2``), ``npc2world`` matrices.
"""

from __future__ import annotations

import math
import pickle

import numpy as np
import pytest

from vatools.errors import DatasetError
from vatools.loaders.b2d_infos import B2DInfoLoader, b2d_category

MOUNT = np.array([1.5, 0.0])
PHI = -math.pi / 2           # LiDAR yaw in the ego frame


def se2(x, y, yaw):
    m = np.eye(4)
    m[:2, :2] = [[math.cos(yaw), -math.sin(yaw)], [math.sin(yaw), math.cos(yaw)]]
    m[:2, 3] = [x, y]
    return m


LIDAR2EGO = se2(*MOUNT, PHI)


def b2d_frame(folder, frame, ego, npcs):
    """``ego`` = (x, y, yaw) in the world; ``npcs`` = [(id, type_id, (x, y, yaw), (l, w), num_points)]."""
    world2lidar = np.linalg.inv(se2(*ego) @ LIDAR2EGO)
    boxes, n2w = [], []
    for _, _, pose, (length, width), _ in npcs:
        m = se2(*pose)
        rel = world2lidar @ m
        yaw_lidar = math.atan2(rel[1, 0], rel[0, 0])
        boxes.append([rel[0, 3], rel[1, 3], 0.0, width, length, 1.5, -yaw_lidar - math.pi / 2, 0.0, 0.0])
        n2w.append(m)
    return {"folder": folder, "frame_idx": frame, "town_name": "Town12", "command_near": 4,
            "ego_vel": np.array([4.0, 0.0, 0.0]), "ego_accel": np.array([0.1, 0.0, 0.0]),
            "sensors": {"LIDAR_TOP": {"world2lidar": world2lidar, "lidar2ego": LIDAR2EGO},
                        "CAM_FRONT": {"data_path": f"{folder}/camera/rgb_front/{frame:05d}.jpg"}},
            "gt_ids": np.array([n[0] for n in npcs]), "gt_boxes": np.array(boxes).reshape(-1, 9),
            "gt_names": np.array([n[1] for n in npcs]), "num_points": np.array([n[4] for n in npcs]),
            "npc2world": np.array(n2w).reshape(-1, 4, 4)}


def clip(folder="v1/Turn_Town12_Route1", frames=60, turn=0.0, car_gap=()):
    """The ego at 0.4 m per frame along heading 0.3 (yaw ``0.3 + turn * f``); a car 10 m ahead on the same line
    moving 0.2 m per frame (absent in ``car_gap`` frames), a stop sign, and a van the converter saw no points of."""
    out = []
    for f in range(frames):
        yaw = 0.3 + turn * f
        ego = (0.4 * f * math.cos(0.3), 0.4 * f * math.sin(0.3), yaw)
        car = ((10.0 + 0.2 * f) * math.cos(0.3), (10.0 + 0.2 * f) * math.sin(0.3))
        npcs = [] if f in car_gap else [(7, "vehicle.tesla.model3", (*car, 0.3), (4.5, 1.9), 120)]
        npcs += [(9, "traffic.stop", (5.0, 5.0, 0.0), (0.5, 0.5), 3), (11, "vehicle.ford.ambulance",
                                                                      (0.0, -8.0, 0.0), (6.0, 2.2), 0)]
        out.append(b2d_frame(folder, f, ego, npcs))
    return out


def write(tmp_path, frames, split="val"):
    path = tmp_path / f"b2d_infos_{split}.pkl"
    path.write_bytes(pickle.dumps(frames, protocol=4))
    return path


def test_gt_is_the_lidar_origins_path_in_ego_axes(tmp_path):
    frames = clip(turn=0.01)
    loader = B2DInfoLoader(write(tmp_path, frames), data_root=tmp_path)
    s = loader.get("Turn_Town12_Route1/00010")
    # independent: the LiDAR origin of frame f is ego_f + R(yaw_f) MOUNT; step k (frame 10 + 5k) seen from
    # frame 10's LiDAR origin, in frame 10's ego axes: R(-yaw_10) (o_k - o_10); heading = yaw_k - yaw_10
    def origin(f):
        yaw = 0.3 + 0.01 * f
        ego = np.array([0.4 * f * math.cos(0.3), 0.4 * f * math.sin(0.3)])
        return ego + [math.cos(yaw) * MOUNT[0] - math.sin(yaw) * MOUNT[1],
                      math.sin(yaw) * MOUNT[0] + math.cos(yaw) * MOUNT[1]]
    y0 = 0.3 + 0.01 * 10
    c, s_ = math.cos(-y0), math.sin(-y0)
    for k in range(1, 7):
        d = origin(10 + 5 * k) - origin(10)
        np.testing.assert_allclose(s.trajectory[k - 1, :2], [c * d[0] - s_ * d[1], s_ * d[0] + c * d[1]], atol=1e-9)
        assert s.trajectory[k - 1, 2] == pytest.approx(0.05 * k, abs=1e-12)
    assert s.trajectory_valid.all() and s.trajectory_dt_s == 0.5 and s.command == "straight"
    assert s.command_privileged is False and s.meta["frame_gap"] is False
    # history: CAM_FRONT of frames 0, 5 (padded: -5 does not exist), ..., the anchor
    assert [p.rsplit("/", 1)[1] for p in s.history_frames] == ["00000.jpg", "00000.jpg", "00005.jpg", "00010.jpg"]
    assert s.history_valid.tolist() == [False, True, True, True]


def test_agents_follow_their_ids_and_signs_are_left_out(tmp_path):
    loader = B2DInfoLoader(write(tmp_path, clip(car_gap={20})), tracks="ids")
    s = loader.get("Turn_Town12_Route1/00010")
    a = s.agents
    # the van has num_points 0 (get_ann_info drops it), the stop sign is not an obstacle: only the car
    assert list(a.category) == ["vehicle.car"] and list(a.track_id) == ["7"] and s.meta["signs_left_out"] == 1
    # on the ego's line, at frame 10 the car is 10 + 0.2 * 10 - 0.4 * 10 = 8 m ahead of the ego, 6.5 m ahead of
    # the LiDAR origin; future boxes stay in the anchor's frame (as the ego's GT): +1 m per step (5 frames)
    np.testing.assert_allclose(a.size[0, 0], [4.5, 1.9])
    np.testing.assert_allclose(a.centers[0, 0], [6.5, 0.0], atol=1e-9)
    for k in (1, 3):
        np.testing.assert_allclose(a.centers[k, 0], [6.5 + 1.0 * k, 0.0], atol=1e-9)
    assert a.valid[:, 0].tolist() == [True, True, False, True, True, True, True]   # frame 20 = step 2 missing
    np.testing.assert_allclose(a.yaw[:, 0][a.valid[:, 0]], 0.0, atol=1e-9)        # the car drives as the ego
    assert s.meta["phantom_steps"] == 0


def test_attr_label_tracks_reproduce_the_phantom_after_a_gap(tmp_path):
    # the repository's attr_labels: track (0, 0) at the missing step 2 and its offset zeroed, so step 3's offset
    # is the track's absolute position 9.5 m (6.5 + 3): the box reappears at 6.5 + 1 + 0 + 9.5 = 17 m, and step 4
    # adds the true 1 m offset: 18 m. Steps before the gap are right (7.5 m at step 1).
    s = B2DInfoLoader(write(tmp_path, clip(car_gap={20}))).get("Turn_Town12_Route1/00010")
    x = s.agents.centers[:, 0, 0]
    assert x[1] == pytest.approx(7.5) and x[3] == pytest.approx(17.0) and x[4] == pytest.approx(18.0)
    assert s.meta["phantom_steps"] == 4                  # steps 3..6 come after the gap
    whole = B2DInfoLoader(write(tmp_path, clip(), "whole")).get("Turn_Town12_Route1/00010")
    np.testing.assert_allclose(whole.agents.centers[1:, 0, 0], 6.5 + np.arange(1, 7), atol=1e-9)


def test_steps_follow_the_list_as_the_repository_does(tmp_path):
    # the converter drops a frame without boxes: step 1 of frame 10 becomes frame 16 (list index 15)
    frames = [f for f in clip() if f["frame_idx"] != 12]
    s = B2DInfoLoader(write(tmp_path, frames)).get("Turn_Town12_Route1/00010")
    assert s.meta["frame_gap"] is True
    assert s.trajectory[0, 0] == pytest.approx(0.4 * 6, abs=1e-9)                 # 6 frames on, not 5
    # the clip ends: frame 40 of a 50-frame clip has steps at 45 only
    short = B2DInfoLoader(write(tmp_path, clip(frames=50))).get("Turn_Town12_Route1/00040")
    assert short.trajectory_valid.tolist() == [True, False, False, False, False, False]


def test_two_clips_are_kept_apart_and_bad_files_are_named(tmp_path):
    frames = clip("v1/A_Town01_Route1", frames=12) + clip("v1/B_Town01_Route2", frames=12)
    write(tmp_path, frames)
    loader = B2DInfoLoader(tmp_path, split="val", anchor_stride=5)
    assert loader.tokens() == ["A_Town01_Route1/00000", "A_Town01_Route1/00005", "A_Town01_Route1/00010",
                               "B_Town01_Route2/00000", "B_Town01_Route2/00005", "B_Town01_Route2/00010"]
    assert loader.get("A_Town01_Route1/00010").trajectory_valid.tolist() == [False] * 6
    bad = clip(frames=3)
    del bad[1]["npc2world"]
    with pytest.raises(DatasetError, match="lacks 'npc2world'"):
        B2DInfoLoader(write(tmp_path, bad, "bad"))
    bad = clip(frames=3)
    bad[0]["sensors"]["LIDAR_TOP"]["world2lidar"] = np.eye(3)
    with pytest.raises(DatasetError, match="world2lidar is not a finite 4x4") as e:
        B2DInfoLoader(write(tmp_path, bad, "bad")).get("Turn_Town12_Route1/00000")
    assert "Turn_Town12_Route1/00000" in str(e.value)

    class Boom:
        def __reduce__(self):
            return (print, ("ran",))
    (tmp_path / "b2d_infos_evil.pkl").write_bytes(pickle.dumps([{"x": Boom()}]))
    with pytest.raises(DatasetError, match="print"):
        B2DInfoLoader(tmp_path / "b2d_infos_evil.pkl")


def test_categories():
    assert b2d_category("walker.pedestrian.0012") == "human.pedestrian.adult"
    assert b2d_category("vehicle.gazelle.omafiets") == "vehicle.bicycle"
    assert b2d_category("vehicle.carlamotors.firetruck") == "vehicle.truck"
    assert b2d_category("vehicle.lincoln.mkz_2020") == "vehicle.car"
    assert b2d_category("static.prop.constructioncone") == "movable_object.trafficcone"
    assert b2d_category("traffic.traffic_light") is None


def test_gt_scores_zero_under_the_universe_b2d_preset(tmp_path):
    from vatools import score
    from vatools.schema import Prediction

    path = write(tmp_path, clip(turn=0.01))
    loader = B2DInfoLoader(path, anchor_stride=5)
    preds = {t: Prediction(t, loader.get(t).trajectory, dt_s=0.5) for t in loader.tokens()}
    r = score(preds, "b2d_infos", root=path, planning=["universe_b2d_legacy"], pdms=None, video_quality=False,
              consistency=False, allow_missing=False, dataset_options={"anchor_stride": 5})
    assert r.value("L2@3s") == pytest.approx(0.0, abs=1e-6)
    assert r.summary["dataset"]["num_samples"] == len(loader.tokens())

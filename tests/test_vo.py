"""Visual odometry backends, ground-plane tracks and trajectory files."""

import glob

import numpy as np
import pytest

from conftest import SHARED_REAL
from vatools.dpvo_bridge.backends import VOUnavailable, get_backend
from vatools.dpvo_bridge.backends.dpvo import DPVOBackend, calibration_line, cuda_available, write_clip
from vatools.dpvo_bridge.consistency import consistency_error
from vatools.dpvo_bridge.ground_plane import camera_track_on_ground, reference_camera_track
from vatools.dpvo_bridge.trajectory_io import read_kitti, read_tum, write_kitti, write_tum
from vatools.schema import load_frame

KITTI = SHARED_REAL / "kitti" / "kitti_seq1"
# KITTI camera axes are OpenCV's; as a front camera on an ego frame (x forward, y left, z up)
KITTI_CAM_TO_EGO = np.array([[0, 0, 1, 0], [-1, 0, 0, 0], [0, -1, 0, 0], [0, 0, 0, 1.0]])


def exact_camera_poses(sample):
    """Camera-to-world poses of the current and future frames from the sample's GT (world = current ego)."""
    poses = np.vstack([[0.0, 0.0, 0.0], sample.trajectory])
    out = []
    for x, y, yaw in poses:
        c, s = np.cos(yaw), np.sin(yaw)
        ego = np.array([[c, -s, 0, x], [s, c, 0, y], [0, 0, 1, 0], [0, 0, 0, 1.0]])
        out.append(ego @ sample.camera.cam_to_ego)
    return np.array(out)


def test_ground_plane_of_exact_poses_equals_reference_track(synthetic_samples):
    # with exact camera poses (pitched camera, lever arm 1.6 m) the VO-side and reference-side tracks agree
    s = next(s for s in synthetic_samples if s.trajectory_valid.all() and abs(s.trajectory[-1, 2]) > 0.2)
    track = camera_track_on_ground(exact_camera_poses(s), s.camera.cam_to_ego)
    assert np.allclose(track, reference_camera_track(s.trajectory, s.camera.cam_to_ego), atol=1e-9)
    # in another world frame and VO scale the Sim(2) error stays zero
    world = np.eye(4)
    world[:3, :3] = np.linalg.qr(np.random.default_rng(0).normal(size=(3, 3)))[0] * [1, 1, 1]
    if np.linalg.det(world[:3, :3]) < 0:
        world[:3, 0] *= -1
    T = world @ exact_camera_poses(s)
    T[:, :3, 3] *= 0.37
    assert consistency_error(camera_track_on_ground(T, s.camera.cam_to_ego),
                             reference_camera_track(s.trajectory, s.camera.cam_to_ego)).per_sample[0] < 1e-9


def clip_of(sample):
    return [load_frame(sample.history_frames[-1])] + [load_frame(f) for f in sample.future_frames]


def test_opencv_vo_on_rendered_clips(synthetic_samples):
    vo = get_backend("opencv")
    moving = [s for s in synthetic_samples if s.trajectory_valid.all() and s.meta["scenario"] in
              ("straight", "lane_change", "curve", "oncoming") and s.ego_velocity[0] > 5][::3][:5]
    assert len(moving) >= 3
    errors, frozen, shuffled = [], [], []
    for s in moving:
        ref = reference_camera_track(s.trajectory, s.camera.cam_to_ego)
        r = vo.estimate(clip_of(s), s.camera.K)
        errors.append(consistency_error(camera_track_on_ground(r.T_wc, s.camera.cam_to_ego), ref).per_sample[0])
        frozen.append(np.abs(ref - ref.mean(0)).sum(-1).mean())
        order = np.random.default_rng(0).permutation(8) + 1
        clip = clip_of(s)
        r = vo.estimate([clip[0]] + [clip[i] for i in order], s.camera.K)
        shuffled.append(consistency_error(camera_track_on_ground(r.T_wc, s.camera.cam_to_ego), ref).per_sample[0])
    path = [np.hypot(*reference_camera_track(s.trajectory, s.camera.cam_to_ego)[-1]) for s in moving]
    # the measured figure (see the closing note): a few percent of the 20-50 m path
    assert np.median(errors) < 0.05 * np.median(path), (errors, path)
    assert np.median(errors) < 0.25 * np.median(shuffled)


def test_frozen_clip_is_flagged_not_raised(synthetic_samples):
    s = next(s for s in synthetic_samples if s.trajectory_valid.all() and s.ego_velocity[0] > 5)
    frame = load_frame(s.history_frames[-1])
    r = get_backend("opencv").estimate([frame] * 9, s.camera.K)
    assert not r.ok and r.reason == "no_motion" and np.allclose(r.T_wc, np.eye(4))
    ref = reference_camera_track(s.trajectory, s.camera.cam_to_ego)
    c = consistency_error(camera_track_on_ground(r.T_wc, s.camera.cam_to_ego), ref)
    assert c.flags[0] == 2 and np.isclose(c.per_sample[0], np.hypot(*(ref - ref.mean(0)).T).mean())


@pytest.mark.skipif(not KITTI.exists(), reason="real KITTI excerpt (../shared/data/real/kitti) not present")
def test_opencv_vo_on_real_kitti():
    P = np.loadtxt(KITTI / "calib.txt")[0].reshape(3, 4)
    poses = np.loadtxt(KITTI / "poses.txt").reshape(-1, 3, 4)
    files = sorted(glob.glob(str(KITTI / "image_l" / "*.png")))
    idx = list(range(0, 41, 5))  # 9 frames at 2 Hz (stride 5 of 10 Hz): now + 8 future frames
    T = np.tile(np.eye(4), (len(idx), 1, 1))
    T[:, :3, :] = poses[idx]
    gt = camera_track_on_ground(T, KITTI_CAM_TO_EGO)
    vo = get_backend("opencv")
    frames = [load_frame(files[i], grey=True) for i in idx]
    r = vo.estimate(frames, P[:, :3])
    err = consistency_error(camera_track_on_ground(r.T_wc, KITTI_CAM_TO_EGO), gt).per_sample[0]
    assert r.ok and err < 0.15, err          # measured 0.078 m over a 40 m path
    shuffled = [frames[0]] + [frames[i] for i in (5, 2, 8, 1, 7, 3, 6, 4)]
    r = vo.estimate(shuffled, P[:, :3])
    assert consistency_error(camera_track_on_ground(r.T_wc, KITTI_CAM_TO_EGO), gt).per_sample[0] > 1.0


def test_trajectory_files_round_trip(tmp_path):
    rng = np.random.default_rng(0)
    T = np.tile(np.eye(4), (5, 1, 1))
    for i in range(5):
        q, _ = np.linalg.qr(rng.normal(size=(3, 3)))
        T[i, :3, :3] = q * np.sign(np.linalg.det(q))
        T[i, :3, 3] = rng.normal(size=3)
    write_tum(tmp_path / "a.txt", np.arange(5) * 0.5, T)
    t, back = read_tum(tmp_path / "a.txt")
    assert np.allclose(t, np.arange(5) * 0.5) and np.allclose(back, T, atol=1e-12)
    write_kitti(tmp_path / "b.txt", T)
    assert np.allclose(read_kitti(tmp_path / "b.txt"), T)
    (tmp_path / "bad.txt").write_text("0 1 2\n")
    with pytest.raises(ValueError, match="line 1: 3 values, a TUM line has 8"):
        read_tum(tmp_path / "bad.txt")
    files = get_backend("files", directory=tmp_path, format="kitti")
    r = files.estimate([None] * 5, None, clip_id="b")
    assert r.ok and np.allclose(r.T_wc[0], np.eye(4)) and np.allclose(r.T_wc, np.linalg.inv(T[0]) @ T)
    assert not files.estimate([None] * 5, None, clip_id="missing").ok


def test_dpvo_backend_without_cuda_says_what_is_missing(tmp_path):
    frames = [np.zeros((32, 48, 3), np.uint8)] * 3
    K = np.array([[40.0, 0, 24], [0, 40.0, 16], [0, 0, 1]])
    images, calib = write_clip(frames, K, tmp_path)
    assert sorted(p.name for p in images.iterdir()) == ["000000.png", "000001.png", "000002.png"]
    assert calib.read_text() == "40.0 40.0 24.0 16.0\n" == calibration_line(K)
    if cuda_available():
        pytest.skip("CUDA present: the unavailability message is not shown here")
    with pytest.raises(VOUnavailable, match="CUDA"):
        DPVOBackend(dpvo_root=tmp_path).estimate(frames, K)

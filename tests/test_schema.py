import numpy as np
import pytest

from vatools.errors import SchemaError
from vatools.schema import AgentBoxes, Camera, Prediction, Sample, sample_differences
from vatools.synthetic import default_camera


def make_sample(**kw):
    args = dict(token="tok1", dataset="d", scene="sc", timestamp_us=10, trajectory=np.zeros((8, 3)),
                trajectory_valid=np.ones(8, bool))
    args.update(kw)
    return Sample(**args)


def test_valid_sample_and_yaw_wrapping():
    traj = np.zeros((8, 3))
    traj[:, 2] = 3 * np.pi  # wrapped to pi
    s = make_sample(trajectory=traj)
    assert np.allclose(s.trajectory[:, 2], np.pi)
    assert s.horizon == 8
    assert not s.trajectory.flags.writeable  # read-only: samples cannot be mutated by a metric


@pytest.mark.parametrize("kw, field", [
    (dict(trajectory=np.zeros((8, 2))), "trajectory"),
    (dict(trajectory=np.full((8, 3), np.nan)), "trajectory"),
    (dict(trajectory_valid=np.ones(7, bool)), "trajectory_valid"),
    (dict(trajectory_valid=np.full(8, 0.5)), "trajectory_valid"),
    (dict(ego_velocity=[1.0, np.inf]), "ego_velocity"),
    (dict(trajectory_dt_s=0.0), "trajectory_dt_s"),
    (dict(command="north"), "command"),
    (dict(timestamp_us=1.5), "timestamp_us"),
    (dict(history_frames=[np.zeros((4, 4, 3), np.float32)]), "history_frames"),
    (dict(drivable_area=[np.zeros((2, 2))]), "drivable_area[0]"),
])
def test_sample_errors_name_token_and_field(kw, field):
    with pytest.raises(SchemaError) as info:
        make_sample(**kw)
    assert info.value.token == "tok1" and info.value.field == field
    assert "'tok1'" in str(info.value) and repr(field) in str(info.value)
    assert isinstance(info.value, ValueError)


def make_agents(**kw):
    args = dict(centers=np.zeros((9, 2, 2)), size=np.ones((9, 2, 2)), yaw=np.zeros((9, 2)),
                valid=np.ones((9, 2), bool), category=np.array(["vehicle.car", "human.pedestrian.adult"]),
                track_id=np.array(["a", "b"]), token="tok1")
    args.update(kw)
    return AgentBoxes(**args)


def test_agent_boxes_validation():
    valid = np.ones((9, 2), bool)
    valid[5:, 1] = False
    centers = np.zeros((9, 2, 2))
    centers[5:, 1] = np.nan  # NaN allowed where invalid
    boxes = make_agents(valid=valid, centers=centers)
    assert len(boxes) == 2 and boxes.num_steps == 9
    with pytest.raises(SchemaError, match="agents.centers"):
        make_agents(centers=np.full((9, 2, 2), np.nan))
    with pytest.raises(SchemaError, match="agents.track_id"):
        make_agents(track_id=np.array(["a", "a"]))
    with pytest.raises(SchemaError, match="agents.size"):
        make_agents(size=np.zeros((9, 2, 2)))
    with pytest.raises(SchemaError, match="T\\+1"):
        make_sample(agents=make_agents(valid=np.ones((5, 2), bool), centers=np.zeros((5, 2, 2)),
                                       size=np.ones((5, 2, 2)), yaw=np.zeros((5, 2))))


def test_camera_validation_and_projection():
    cam = default_camera()
    # a point straight ahead on the optical axis projects to the principal point
    axis = cam.cam_to_ego[:3, :3] @ np.array([0, 0, 10.0]) + cam.cam_to_ego[:3, 3]
    uv, depth = cam.ego_to_pixels(axis)
    assert np.allclose(uv, cam.K[:2, 2]) and np.isclose(depth, 10.0)
    bad = cam.cam_to_ego.copy()
    bad[:3, :3] *= -1  # a reflection
    with pytest.raises(SchemaError, match="camera.cam_to_ego"):
        Camera(K=cam.K, cam_to_ego=bad, width=448, height=256)
    with pytest.raises(SchemaError, match="camera.K"):
        Camera(K=np.eye(3) * -1, cam_to_ego=cam.cam_to_ego, width=448, height=256)


def test_prediction_validation():
    p = Prediction(token="t", trajectory=np.zeros((6, 3)), dt_s=0.5, mode="trajectory")
    assert p.trajectory.shape == (6, 3)
    with pytest.raises(SchemaError, match="'t'.*'trajectory'"):
        Prediction(token="t", trajectory=np.zeros((6, 4)))
    with pytest.raises(SchemaError, match="mode"):
        Prediction(token="t", trajectory=np.zeros((6, 3)), mode="fast")
    with pytest.raises(SchemaError, match="needs a trajectory, a video"):
        Prediction(token="t", trajectory=None)


def test_sample_differences():
    a = make_sample()
    traj = np.zeros((8, 3))
    traj[3, 0] = 1e-9
    b = make_sample(trajectory=traj)
    assert sample_differences(a, b) == ["trajectory"]
    assert sample_differences(a, b, atol=1e-6) == []
    assert a == make_sample()

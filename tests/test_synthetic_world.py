import numpy as np

from vatools.schema import sample_differences
from vatools.synthetic import SCENARIO_WEIGHTS, make_scene, scene_samples, split_of
from vatools.synthetic.samples import FUTURE_STEPS, HISTORY_FRAMES


def world_samples(seed, scenes):
    return [s for i in range(scenes) for s in scene_samples(make_scene(seed, i))]


def test_same_seed_same_samples():
    a = world_samples(11, 4)
    b = world_samples(11, 4)
    assert [s.token for s in a] == [s.token for s in b]
    assert all(sample_differences(x, y) == [] for x, y in zip(a, b, strict=True))
    c = world_samples(12, 4)
    assert any(not np.array_equal(x.trajectory, y.trajectory) for x, y in zip(a, c, strict=True))


def test_sample_conventions(synthetic_samples):
    for s in synthetic_samples:
        assert s.horizon == FUTURE_STEPS and s.trajectory_dt_s == 0.5
        assert s.history_poses.shape == (HISTORY_FRAMES, 3) and np.allclose(s.history_poses[-1], 0)
        assert s.command in ("left", "straight", "right")
        # the ego drives forward (x) along its heading: the first future step is ahead, speed matches velocity
        if s.ego_velocity[0] > 1.0:
            assert s.trajectory[0, 0] > 0 and abs(s.trajectory[0, 1]) < 0.5
        assert s.ego_velocity[1] == 0.0  # rear-axle kinematic bicycle: no lateral velocity
        assert s.trajectory_valid[0]
        assert s.agents is None or s.agents.num_steps == FUTURE_STEPS + 1


def test_scene_end_has_truncated_future():
    samples = scene_samples(make_scene(0, 1))
    # keyframes 3..14 of a 10 s scene (21 keyframes): anchor 13 has 7 valid steps, anchor 14 has 6
    assert [s.trajectory_valid.sum() for s in samples[-3:]] == [8, 7, 6]
    last = samples[-1]
    assert np.array_equal(last.trajectory[6], last.trajectory[5])  # filler repeats the last valid pose


def test_gt_trajectory_is_consistent_with_velocity():
    # a kinematic bicycle at 2 Hz: the first step's distance is close to v * 0.5 s for smooth driving
    s = scene_samples(make_scene(0, 2))[0]
    assert abs(np.hypot(*s.trajectory[0, :2]) - 0.5 * s.ego_velocity[0]) < 0.6


def test_scenario_mix_and_splits():
    scenarios = {make_scene(0, i).scenario for i in range(60)}
    assert scenarios == set(SCENARIO_WEIGHTS)
    assert [split_of(i) for i in range(10)] == ["train"] * 7 + ["val"] + ["test"] * 2
    assert {make_scene(0, i).split for i in range(20)} == {"train", "val", "test"}


def test_stop_scenario_stops_behind_the_car():
    for i in range(60):
        scene = make_scene(0, i)
        if scene.scenario == "stop":
            break
    stopped = scene.agents[0]
    gap = np.hypot(*(stopped.poses[-1, :2] - scene.ego_poses[-1, :2]))
    assert scene.ego_speed[-1] < 0.5 and 3.5 < gap < 15


def test_drivable_area_contains_the_ego_path(synthetic_samples):
    from shapely.geometry import Point, Polygon

    for s in synthetic_samples[:30]:
        polys = [Polygon(p) for p in s.drivable_area]
        for x, y, _ in s.trajectory[s.trajectory_valid]:
            assert any(p.buffer(0.05).contains(Point(x, y)) for p in polys), s.token

"""nuScenes, NAVSIM and Bench2Drive loaders: round trips through files written from the synthetic world, the
format quirks each loader must handle, and the real nuScenes-schema excerpt."""

from __future__ import annotations

import json
import os
import pickle
from pathlib import Path

import numpy as np
import pytest

from conftest import SHARED_REAL
from vatools.errors import ConfigError, DatasetError
from vatools.frames import global_to_ego_poses, rotate_points
from vatools.loaders.bench2drive import Bench2DriveLoader
from vatools.loaders.common import yaw_pyquaternion, yaw_zyx
from vatools.loaders.navsim import NavsimLoader, read_token_file
from vatools.loaders.nuscenes import NuScenesLoader, _split_table
from vatools.synthetic.export import _token, write_bench2drive, write_navsim, write_nuscenes
from vatools.synthetic.samples import default_camera, scene_samples
from vatools.synthetic.world import make_scene

CAMERA = default_camera(160, 96)
ATOL = 1e-9


@pytest.fixture(scope="module")
def worlds():
    return [make_scene(0, 0), make_scene(0, 6)]        # a junction turn and a straight road with a lead car


@pytest.fixture(scope="module")
def reference(worlds):
    """The synthetic benchmark's own samples, by (scene, anchor tick)."""
    return {(s.scene, s.timestamp_us): s for w in worlds for s in scene_samples(w, camera=CAMERA)}


def assert_same_geometry(loaded, ref, track_of=lambda t: t) -> int:
    """Trajectory, validity, history and the agents both know, within float tolerance; returns how many
    (agent, step) boxes were compared."""
    np.testing.assert_array_equal(loaded.trajectory_valid, ref.trajectory_valid)
    v = ref.trajectory_valid
    np.testing.assert_allclose(loaded.trajectory[v], ref.trajectory[v], atol=1e-6)
    np.testing.assert_allclose(loaded.history_poses, ref.history_poses, atol=1e-6)
    np.testing.assert_allclose(loaded.camera.K, ref.camera.K, atol=ATOL)
    np.testing.assert_allclose(loaded.camera.cam_to_ego, ref.camera.cam_to_ego, atol=1e-9)
    if ref.agents is None or loaded.agents is None:
        return 0
    ids = {track_of(t): j for j, t in enumerate(ref.agents.track_id)}
    matched = 0
    for j, tid in enumerate(loaded.agents.track_id):
        if tid not in ids:
            continue
        r = ids[tid]
        both = loaded.agents.valid[:, j] & ref.agents.valid[:, r]
        np.testing.assert_allclose(loaded.agents.centers[both, j], ref.agents.centers[both, r], atol=1e-6)
        np.testing.assert_allclose(np.cos(loaded.agents.yaw[both, j] - ref.agents.yaw[both, r]), 1.0, atol=1e-9)
        np.testing.assert_allclose(loaded.agents.size[both, j], ref.agents.size[both, r], atol=1e-9)
        matched += int(both.sum())
    return matched


# ------------------------------------------------------------------------------------------ nuScenes
@pytest.fixture(scope="module")
def nuscenes_root(worlds, tmp_path_factory):
    root = tmp_path_factory.mktemp("nuscenes")
    return write_nuscenes(worlds, root, camera=CAMERA, names=["scene-0103", "scene-0061"])


def test_nuscenes_round_trip(worlds, reference, nuscenes_root):
    loader = NuScenesLoader(nuscenes_root, version="v1.0-mini")
    assert len(loader) == 2 * 21                      # every keyframe of both scenes is an anchor
    checked = boxes = 0
    for s in loader:
        world = worlds[0] if s.scene == "scene-0103" else worlds[1]
        ref = reference.get((world.name, s.timestamp_us))
        if ref is None:
            continue
        boxes += assert_same_geometry(s, ref, track_of=lambda t, w=world: _token("instance", w.name, t))
        # velocity: centred difference of the neighbouring keyframes (0.5 s either side) in the anchor frame
        tick = (s.timestamp_us - world.start_timestamp_us) // 100_000
        p0, p1 = world.ego_poses[tick - 5, :2], world.ego_poses[tick + 5, :2]
        np.testing.assert_allclose(s.ego_velocity, rotate_points((p1 - p0) / 1.0, -world.ego_poses[tick, 2]),
                                   atol=1e-6)
        assert s.command is None and all(os.path.isfile(f) for f in s.history_frames + s.future_frames)
        checked += 1
    assert checked == 2 * 12 and boxes > 100


def test_nuscenes_keyframe_times_and_pose_channel(nuscenes_root):
    tables = {n: json.loads((nuscenes_root / "v1.0-mini" / f"{n}.json").read_text()) for n in ("sample",)}
    stamp = {r["token"]: r["timestamp"] for r in tables["sample"]}
    nxt = {r["token"]: r["next"] for r in tables["sample"]}
    loader = NuScenesLoader(nuscenes_root, version="v1.0-mini")
    s = loader.get(loader.tokens()[3])
    chain, tok = [], s.token
    for _ in range(s.horizon):
        tok = nxt[tok]
        chain.append(tok)
    # the real keyframe times, seconds after the anchor as the UNIVERSE release computes them
    assert s.trajectory_timestamps_us.tolist() == [stamp[t] for t in chain]
    np.testing.assert_array_equal(s.trajectory_times_s(), [stamp[t] / 1e6 - stamp[s.token] / 1e6 for t in chain])
    cam = NuScenesLoader(nuscenes_root, version="v1.0-mini", pose_channel="CAM_FRONT").get(s.token)
    assert cam.meta["pose_channel"] == "CAM_FRONT" and s.meta["pose_channel"] == "LIDAR_TOP"
    with pytest.raises(ConfigError, match="pose_channel"):
        NuScenesLoader(nuscenes_root, version="v1.0-mini", pose_channel="RADAR")
    # reference="lidar": every pose moves to the LiDAR origin, ego axes kept. With the mount m in the ego frame
    # and future step k at (p_k, yaw_k) in the anchor frame, the LiDAR origin is at p_k + R(yaw_k) m, seen from
    # the anchor's LiDAR origin at m: (p_k + R(yaw_k) m - m), yaw unchanged
    lidar = NuScenesLoader(nuscenes_root, version="v1.0-mini", reference="lidar").get(s.token)
    cs = {r["token"]: r for r in json.loads((nuscenes_root / "v1.0-mini" / "calibrated_sensor.json").read_text())}
    sd = next(r for r in json.loads((nuscenes_root / "v1.0-mini" / "sample_data.json").read_text())
              if r["sample_token"] == s.token and r["is_key_frame"] and "LIDAR" in r["filename"])
    m = np.array(cs[sd["calibrated_sensor_token"]]["translation"][:2])
    assert np.hypot(*m) > 0.1                                     # the export mounts the LiDAR off the rear axle
    yaw = s.trajectory[:, 2]
    lever = np.stack([np.cos(yaw) * m[0] - np.sin(yaw) * m[1], np.sin(yaw) * m[0] + np.cos(yaw) * m[1]], -1)
    v = s.trajectory_valid
    np.testing.assert_allclose(lidar.trajectory[v, :2], s.trajectory[v, :2] + lever[v] - m, atol=1e-9)
    np.testing.assert_allclose(lidar.trajectory[v, 2], s.trajectory[v, 2], atol=1e-12)
    assert lidar.meta["reference"] == "lidar"


def test_nuscenes_track_ids_are_instance_tokens(nuscenes_root, worlds):
    loader = NuScenesLoader(nuscenes_root, split=["scene-0061"])
    s = loader.get(loader.tokens()[5])
    expected = {_token("instance", worlds[1].name, a.track_id) for a in worlds[1].agents}
    assert s.agents is not None and set(s.agents.track_id) <= expected
    assert set(s.agents.category) <= {a.category for a in worlds[1].agents}


def test_nuscenes_scene_end_start_and_privileged_command(nuscenes_root):
    loader = NuScenesLoader(nuscenes_root, split=["scene-0061"], command="gt_future")
    tokens = loader.tokens()
    first, last = loader.get(tokens[0]), loader.get(tokens[-2])
    # scene start: only the anchor's own frame exists -> the three older history slots are padding
    assert first.history_valid.tolist() == [False, False, False, True]
    # one keyframe before the end: a single valid future step, the rest repeat it
    assert last.trajectory_valid.tolist() == [True] + [False] * 7
    assert np.allclose(last.trajectory[1:], last.trajectory[0]) and len(last.future_frames) == 1
    assert "leaks" in first.meta["command_privileged"] and first.command in ("left", "straight", "right")


def test_nuscenes_dropped_keyframe_is_a_gap(worlds, tmp_path):
    root = write_nuscenes(worlds[1:], tmp_path, camera=CAMERA, render=False, drop={worlds[1].name: [6]})
    loader = NuScenesLoader(root, verify="none")
    by_time = {s.timestamp_us: s for s in loader}
    t4 = worlds[1].tick_timestamp_us(20)
    s = by_time[t4]
    # keyframe 5 is 0.5 s ahead, then keyframe 7 arrives 1.5 s after the anchor where 1.0 s was expected:
    # from that step on the chain is off the 0.5 s grid
    assert s.trajectory_valid.tolist() == [True] + [False] * 7 and s.meta["timestamp_gap"]
    assert by_time[worlds[1].tick_timestamp_us(10)].trajectory_valid[:2].tolist() == [True, True]
    # history of keyframe 8: slots hold keyframes 4, 5, 7, 8; 7 is 0.5 s back (on the grid), 5 is 1.5 s back
    # where 1.0 s was expected, so it and the older slot are invalid
    later = by_time[worlds[1].tick_timestamp_us(40)]
    assert later.history_valid.tolist() == [False, False, True, True] and later.meta["timestamp_gap"]


def test_nuscenes_yaw_formula_with_large_roll_and_pitch(worlds, reference, tmp_path):
    root = write_nuscenes(worlds[1:], tmp_path, camera=CAMERA, render=False)
    path = root / "v1.0-mini" / "ego_pose.json"
    poses = json.loads(path.read_text())
    tick = 20
    x, y, yaw = worlds[1].ego_poses[tick]
    # q = Rz(yaw) Ry(0.3) Rx(0.4) (ZYX Euler): the devkit formula returns yaw exactly, pyquaternion's does not
    cz, sz, cy, sy, cx, sx = (np.cos(yaw / 2), np.sin(yaw / 2), np.cos(0.15), np.sin(0.15), np.cos(0.2), np.sin(0.2))
    q = [cz * cy * cx + sz * sy * sx, cz * cy * sx - sz * sy * cx, cz * sy * cx + sz * cy * sx,
         sz * cy * cx - cz * sy * sx]
    assert abs(float(yaw_zyx(q)) - yaw) < 1e-12 and abs(float(yaw_pyquaternion(q)) - yaw) > 0.05
    for row in poses:
        if row["timestamp"] == worlds[1].tick_timestamp_us(tick):
            row["rotation"] = q
    path.write_text(json.dumps(poses))
    s = next(s for s in NuScenesLoader(root, verify="none") if s.timestamp_us == worlds[1].tick_timestamp_us(tick))
    ref = reference[(worlds[1].name, s.timestamp_us)]
    np.testing.assert_allclose(s.trajectory, ref.trajectory, atol=1e-6)   # the flat frame uses the ZYX yaw


def test_nuscenes_missing_image_raises_or_is_skipped(worlds, tmp_path):
    root = write_nuscenes(worlds[1:], tmp_path, camera=CAMERA)
    victim = sorted((root / "samples" / "CAM_FRONT").iterdir())[10]
    victim.unlink()
    with pytest.raises(DatasetError, match="frame file not found") as info:
        list(NuScenesLoader(root))
    assert info.value.path == str(victim)
    skipping = NuScenesLoader(root, on_error="skip")
    kept = list(skipping)
    assert len(kept) + len(skipping.failures) == 21 and skipping.failures
    assert all(f.path == str(victim) for f in skipping.failures)


def test_nuscenes_devkit_splits():
    splits = _split_table()
    assert (len(splits["train"]), len(splits["val"]), len(splits["test"])) == (700, 150, 150)
    assert not (splits["train"] & splits["val"]) and not (splits["val"] & splits["test"])
    assert splits["mini_val"] == {"scene-0103", "scene-0916"} and "scene-0061" in splits["mini_train"]
    assert splits["mini_train"] | splits["mini_val"] <= splits["train"] | splits["val"]


def test_nuscenes_split_selects_by_scene_name(nuscenes_root):
    loader = NuScenesLoader(nuscenes_root, split="mini_val")
    assert {loader.get(t).scene for t in loader.tokens()} == {"scene-0103"}
    with pytest.raises(ValueError, match="unknown nuScenes split"):
        NuScenesLoader(nuscenes_root, split="nope")


@pytest.mark.skipif(not (SHARED_REAL / "nuscenes").exists(), reason="../shared/data/real (real excerpts) absent")
def test_real_lyft_nuscenes_schema_tables():
    root = SHARED_REAL / "nuscenes" / "lyft_nuscenes_schema_subset"
    tables = {n: json.loads((root / "v1.01-train" / f"{n}.json").read_text())
              for n in ("sample", "sample_data", "ego_pose", "sample_annotation", "calibrated_sensor", "sensor")}
    loader = NuScenesLoader(root, version="v1.01-train", verify="none")
    assert loader.tokens() == [tables["sample"][0]["token"]]
    s = loader.get(loader.tokens()[0])
    # float timestamps are rounded to µs; prev/next point at rows that are not there: no history, no future
    assert s.timestamp_us == round(tables["sample"][0]["timestamp"])
    assert s.history_valid.tolist() == [False, False, False, True] and not s.trajectory_valid.any()
    # the anchor pose is the LIDAR_TOP keyframe's ego_pose, yaw by the ZYX formula
    sensor = {r["token"]: r["channel"] for r in tables["sensor"]}
    channel = {r["token"]: sensor[r["sensor_token"]] for r in tables["calibrated_sensor"]}
    lidar = next(r for r in tables["sample_data"] if channel[r["calibrated_sensor_token"]] == "LIDAR_TOP")
    pose = next(r for r in tables["ego_pose"] if r["token"] == lidar["ego_pose_token"])
    ego = np.array([pose["translation"][0], pose["translation"][1], float(yaw_zyx(pose["rotation"]))])
    assert s.meta["pose_channel"] == "LIDAR_TOP"
    anns = tables["sample_annotation"]
    assert s.agents.valid[0].sum() == len(anns) == 4
    for a in anns:
        j = list(s.agents.track_id).index(a["instance_token"])
        rel = global_to_ego_poses(np.array([a["translation"][0], a["translation"][1], yaw_zyx(a["rotation"])]), ego)
        np.testing.assert_allclose(s.agents.centers[0, j], rel[:2], atol=1e-9)
        np.testing.assert_allclose(s.agents.size[0, j], [a["size"][1], a["size"][0]])
    cam = next(r for r in tables["sample_data"] if channel[r["calibrated_sensor_token"]] == "CAM_FRONT")
    cs = next(r for r in tables["calibrated_sensor"] if r["token"] == cam["calibrated_sensor_token"])
    np.testing.assert_allclose(s.camera.K, cs["camera_intrinsic"])
    assert (s.camera.width, s.camera.height) == (cam["width"], cam["height"])
    assert set(s.agents.category) <= {"vehicle.car", "vehicle.truck", "human.pedestrian.adult", "vehicle.construction",
                                      "vehicle.bus.rigid", "vehicle.bicycle", "vehicle.motorcycle", "animal",
                                      "vehicle.emergency.police"}   # Lyft's names mapped to nuScenes'
    from vatools.metrics.planning import NUSCENES_CATEGORIES
    assert set(s.agents.category) <= set(NUSCENES_CATEGORIES)
    # the excerpt ships no images: checking files names the missing one
    with pytest.raises(DatasetError, match="frame file not found"):
        NuScenesLoader(root, version="v1.01-train").get(s.token)


# ------------------------------------------------------------------------------------------ NAVSIM
@pytest.fixture(scope="module")
def navsim_root(worlds, tmp_path_factory):
    return write_navsim(worlds, tmp_path_factory.mktemp("navsim"), camera=CAMERA, agent_range_m=1e9)


def test_navsim_round_trip(worlds, reference, navsim_root):
    loader = NavsimLoader(navsim_root, "mini", image_size=(CAMERA.width, CAMERA.height))
    # windows of 4 history + 10 future frames in 21-frame logs: current frames 3 ... 10 of each log
    assert len(loader) == 2 * 8
    boxes = 0
    for s in loader:
        world = next(w for w in worlds if w.name in s.scene)
        ref = reference[(world.name, s.timestamp_us)]
        boxes += assert_same_geometry(s, ref, track_of=lambda t, w=world: _token("track", w.name, t, n=16))
        np.testing.assert_allclose(s.ego_velocity, ref.ego_velocity, atol=1e-12)
        assert s.command == ref.command and len(s.future_frames) == 8
    assert boxes > 100


def test_navsim_pdm_scene_matches_the_synthetic_one(worlds, navsim_root):
    from vatools.metrics import pdms
    from vatools.synthetic.pdms_scenes import pdm_scenes

    loader = NavsimLoader(navsim_root, "mini", image_size=(CAMERA.width, CAMERA.height))
    direct = pdm_scenes(worlds[1])
    samples = {s.timestamp_us: s for s in scene_samples(worlds[1], camera=CAMERA)}
    for token in loader.tokens():
        s = loader.get(token)
        if worlds[1].name not in s.scene:
            continue
        from_files = loader.pdm_scene(token)
        same = direct[samples[s.timestamp_us].token]
        a = pdms.score_scene(from_files, s.trajectory).row()
        b = pdms.score_scene(same, s.trajectory).row()
        # the same scene through pickles and WKT: equal up to the rounding of the frame round trips
        assert a.pop("token") == token and b.pop("token") == samples[s.timestamp_us].token
        assert a == pytest.approx(b, abs=1e-9)


def test_navsim_dropped_frame_route_filter_and_token_list(worlds, tmp_path):
    root = write_navsim(worlds[1:], tmp_path, camera=CAMERA, render=False, drop={worlds[1].name: [8]})
    loader = NavsimLoader(root, "mini", verify="none")
    # 20 frames left: current frames 3 ... 9; the one at keyframe 5 sees keyframes 6, 7 then 9 (2.0 s, not 1.5 s)
    s = next(s for s in loader if s.timestamp_us == worlds[1].tick_timestamp_us(25))
    assert s.trajectory_valid.tolist() == [True, True] + [False] * 6 and s.meta["timestamp_gap"]
    tokens = loader.tokens()
    (tmp_path / "navtest.yaml").write_text("scene_filter:\n  has_route: true\ntokens:\n  - " + tokens[2] +
                                           "\n  - '" + tokens[0] + "'\nlog_names: []\n")
    assert read_token_file(tmp_path / "navtest.yaml") == [tokens[2], tokens[0]]
    assert NavsimLoader(root, "mini", tokens=tmp_path / "navtest.yaml", verify="none").tokens() == [tokens[2],
                                                                                                  tokens[0]]
    with pytest.raises(DatasetError, match="not scenes of split"):
        NavsimLoader(root, "mini", tokens=["feedbeef"], verify="none").tokens()
    # a current frame without a route is no scene (has_route)
    log = next((root / "navsim_logs" / "mini").glob("*.pkl"))
    frames = pickle.loads(log.read_bytes())
    frames[4]["roadblock_ids"] = []
    log.write_bytes(pickle.dumps(frames))
    assert frames[4]["token"] not in NavsimLoader(root, "mini", verify="none").tokens()


class _Exploit:
    def __reduce__(self):
        return (os.system, ("touch vatools-pwned",))


def test_navsim_refuses_a_malicious_pickle(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    logs = tmp_path / "navsim_logs" / "mini"
    logs.mkdir(parents=True)
    (logs / "evil.pkl").write_bytes(pickle.dumps([{"token": "x", "payload": _Exploit()}]))
    with pytest.raises(DatasetError, match=r"refusing to load global (posix|os)\.system") as info:
        NavsimLoader(tmp_path, "mini").tokens()
    assert info.value.path.endswith("evil.pkl")
    assert not Path("vatools-pwned").exists()


# ------------------------------------------------------------------------------------------ Bench2Drive
@pytest.fixture(scope="module")
def b2d_root(worlds, tmp_path_factory):
    return write_bench2drive(worlds[1:], tmp_path_factory.mktemp("b2d"), camera=CAMERA, nan_theta_frames=(20, 25),
                             none_speed_frames=(30,))


def test_bench2drive_round_trip_left_handed_frames(worlds, reference, b2d_root):
    loader = Bench2DriveLoader(b2d_root)
    world = worlds[1]
    # anchors every 5 frames from 15 (full history) while a next 0.5 s step exists: 15, 20, ..., 95
    assert len(loader) == 17
    checked = boxes = 0
    for s in loader:
        ref = reference.get((world.name, s.timestamp_us + world.start_timestamp_us))
        if ref is None:
            continue
        boxes += assert_same_geometry(s, ref, track_of=lambda t: str(int(t.replace("-", ""))))
        if s.meta["frame"] != 30:       # speed None there: estimated from the displacement
            np.testing.assert_allclose(s.ego_velocity, ref.ego_velocity, atol=1e-9)
        assert s.command == ref.command
        checked += 1
    assert checked == 12 and boxes > 50


def test_bench2drive_nan_theta_none_speed_and_clip_end(worlds, b2d_root):
    loader = Bench2DriveLoader(b2d_root)
    clip = loader.clips[0]
    s20 = loader.get(f"{clip}/00020")             # theta is NaN there: the ego box matrix gives the pose
    tick = 20
    np.testing.assert_allclose(s20.history_poses[-1], 0.0, atol=1e-12)
    expected = global_to_ego_poses(worlds[1].ego_poses[tick + 5], worlds[1].ego_poses[tick])
    np.testing.assert_allclose(s20.trajectory[0], expected, atol=1e-9)
    s30 = loader.get(f"{clip}/00030")             # speed None: displacement to the next frame over 0.1 s
    assert abs(s30.ego_velocity[0] - worlds[1].ego_speed[30]) < 0.2
    end = loader.get(f"{clip}/00090")             # frames 95 and 100 exist, 105+ do not
    assert end.trajectory_valid.tolist() == [True, True] + [False] * 6


def test_bench2drive_without_matrix_and_nan_theta_is_an_error(worlds, tmp_path):
    import gzip
    root = write_bench2drive(worlds[1:], tmp_path, camera=CAMERA, render=False, nan_theta_frames=(20,))
    clip = next(root.iterdir()).name
    path = root / clip / "anno" / "00020.json.gz"
    anno = json.loads(gzip.decompress(path.read_bytes()))
    anno["bounding_boxes"][0]["world2ego"] = None
    path.write_bytes(gzip.compress(json.dumps(anno).encode()))
    with pytest.raises(DatasetError, match="theta") as info:
        Bench2DriveLoader(root, verify="none").get(f"{clip}/00020")
    assert info.value.path == str(path) and info.value.field == "theta"


def test_loaders_are_registered_and_run_end_to_end(nuscenes_root, navsim_root, tmp_path):
    from vatools.cli import main
    from vatools.registry import loaders
    from vatools.results import read_run

    assert {"nuscenes", "navsim", "bench2drive"} <= set(loaders.names())
    out = tmp_path / "nus"
    assert main(["evaluate", "--model", "constant_velocity", "--dataset", "nuscenes", "--root", str(nuscenes_root),
                 "--split", "mini_val", "--out", str(out)]) == 0
    run = read_run(out)
    assert run.summary["dataset"]["num_samples"] == 21 and "pdms" in run.summary["skipped"]
    # loader options from the command line: the same tables under another version name
    import shutil
    other = tmp_path / "trainval"
    shutil.copytree(nuscenes_root / "v1.0-mini", other / "v1.0-trainval")
    (other / "samples").symlink_to(nuscenes_root / "samples")
    # without the option the default version's folder is missing: the CLI says so and exits 2
    assert main(["evaluate", "--model", "constant_velocity", "--dataset", "nuscenes", "--root", str(other)]) == 2
    assert main(["evaluate", "--model", "constant_velocity", "--dataset", "nuscenes", "--root", str(other),
                 "--dataset-option", "version=v1.0-trainval", "--dataset-option", "command=\"gt_future\"",
                 "--out", str(tmp_path / "nus2")]) == 0
    summary = read_run(tmp_path / "nus2").summary
    assert summary["dataset"]["options"] == {"version": "v1.0-trainval", "command": "gt_future"}
    assert summary["dataset"]["num_samples"] == 42
    out = tmp_path / "navsim"
    from vatools.runner import evaluate
    result = evaluate("ground_truth", "navsim", root=navsim_root, split="mini", out=out,
                      dataset_options={"image_size": (CAMERA.width, CAMERA.height)})
    assert result.summary["metrics"]["pdms"]["n"] == 16 and result.summary["metrics"]["pdms"]["value"] > 0.8
    assert (out / "tables" / "pdms_navsim.csv").exists()

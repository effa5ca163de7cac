"""mmdet3d-style nuScenes info pickles: VAD's temporal planning infos into Samples, the real detection infos read.

The planning info below is written as VAD's ``vad_nuscenes_converter.py`` writes one: the LiDAR frame is
nuScenes' (x right, y forward; lidar2ego a -90 degree yaw), offsets per step, boxes in SECOND's yaw
(``-yaw - pi/2``) with dims (w, l, h).
"""

from __future__ import annotations

import math
import os
import pickle

import numpy as np
import pytest

from vatools.errors import DatasetError
from vatools.loaders.mmdet3d_info import PlanningInfoLoader, read_infos
from vatools.metrics.planning import open_loop_metrics

REAL = os.path.join(os.path.dirname(__file__), "..", "..", "shared", "data", "real", "nuscenes")
MINUS_90 = [math.cos(-math.pi / 4), 0.0, 0.0, math.sin(-math.pi / 4)]      # lidar2ego rotation (w, x, y, z)


def vad_info(token="t0", scene="s0", speed=5.0):
    # the ego drives straight ahead at `speed` m per 0.5 s step: in the LiDAR frame that is +y
    fut = np.tile([0.0, speed], (6, 1)).astype(np.float32)
    # one car 10 m ahead and 2 m left (LiDAR x = -2, y = 10), heading forward (LiDAR yaw +pi/2, SECOND -pi),
    # moving 3 m per step; annotated for 4 future steps only; and a pedestrian standing 5 m to the right
    boxes = np.array([[-2.0, 10.0, 0.0, 1.8, 4.5, 1.5, -math.pi], [5.0, 0.0, 0.0, 0.6, 0.6, 1.7, -math.pi / 2]],
                     np.float32)
    agent_fut = np.zeros((2, 12), np.float32)
    agent_fut[0, 1:8:2] = 3.0
    masks = np.zeros((2, 6), np.float32)
    masks[0, :4] = 1
    masks[1, :] = 1
    return {"token": token, "scene_token": scene, "timestamp": 1_533_201_470_448_696, "prev": "", "next": "",
            "can_bus": np.r_[np.zeros(7), [0.2, 0.0, 0.0], np.zeros(3), [10.0, 0.1, 0.0], [0.0, 0.0]],
            "lidar2ego_translation": [0.94, 0.0, 1.84], "lidar2ego_rotation": MINUS_90,
            "gt_ego_fut_trajs": fut, "gt_ego_fut_masks": np.ones(6, np.float32),
            "gt_ego_fut_cmd": np.array([0, 0, 1], np.float32), "gt_boxes": boxes,
            "gt_names": np.array(["car", "pedestrian"]), "gt_agent_fut_trajs": agent_fut,
            "gt_agent_fut_masks": masks, "gt_agent_fut_yaw": np.zeros((2, 6), np.float32)}


def write(tmp_path, infos, name="vad_nuscenes_infos_temporal_val.pkl"):
    path = tmp_path / name
    path.write_bytes(pickle.dumps({"infos": infos, "metadata": {"version": "v1.0-trainval"}}))
    return path


def test_a_vad_info_becomes_a_sample_in_ego_axes(tmp_path):
    loader = PlanningInfoLoader(write(tmp_path, [vad_info()]))
    s = loader.get("t0")
    # the future is cumsum(gt_ego_fut_trajs) rotated by the -90 degree lidar2ego yaw: 5, 10, ... 30 m ahead
    np.testing.assert_allclose(s.trajectory[:, :2], np.stack([5.0 * np.arange(1, 7), np.zeros(6)], -1), atol=1e-6)
    np.testing.assert_allclose(s.trajectory[:, 2], 0.0, atol=1e-6)
    assert s.trajectory_valid.all() and s.command == "straight" and s.command_privileged
    np.testing.assert_allclose(s.ego_velocity, [10.0, 0.1]) and np.testing.assert_allclose(s.ego_acceleration,
                                                                                            [0.2, 0.0])
    a = s.agents
    # the car: 10 m ahead, 2 m left, heading 0, 4.5 x 1.8 m; then 3 m further per step while annotated
    np.testing.assert_allclose(a.centers[0, 0], [10.0, 2.0], atol=1e-6)
    np.testing.assert_allclose(a.centers[1:5, 0, 0], 10.0 + 3.0 * np.arange(1, 5), atol=1e-6)
    np.testing.assert_allclose(a.yaw[0, 0], 0.0, atol=1e-6)
    np.testing.assert_allclose(a.size[0, 0], [4.5, 1.8])
    assert a.valid[:, 0].tolist() == [True] * 5 + [False] * 2
    # the pedestrian 5 m to the right (LiDAR x = +5), heading along LiDAR x = ego -y
    np.testing.assert_allclose(a.centers[0, 1], [0.0, -5.0], atol=1e-6)
    assert list(a.category) == ["vehicle.car", "human.pedestrian.adult"]


def test_the_gt_scores_itself_to_zero_and_the_presets_see_the_car(tmp_path):
    # a prediction 2 m left of the GT drives in the car's lane at 5 m/step; the car (4.5 m long) moves 3 m/step.
    # vatools' ego box spans 5k - 0.556 ... 5k + 3.528 m (centre 1.486 m ahead, 4.084 m long), the car
    # 7.75 + 3k ... 12.25 + 3k: the first overlap is step k = 3 (14.44-18.53 vs 16.75-21.25), inside 2 s
    s = PlanningInfoLoader(write(tmp_path, [vad_info()])).get("t0")
    a = s.agents
    agents = {"xy": a.centers.transpose(1, 0, 2)[None], "yaw": a.yaw.T[None], "size": a.size[0][None],
              "category": a.category[None], "valid": a.valid.T[None]}
    gt = s.trajectory[None, :, :2]
    same = open_loop_metrics(gt, gt, s.trajectory_valid[None], agents, conventions="vad_legacy").summary
    assert same["reported"]["L2@3s"] == 0.0
    left = gt + np.array([0.0, 2.0])
    hit = open_loop_metrics(left, gt, s.trajectory_valid[None], agents, conventions="vatools").summary
    assert hit["collision_any_to_1s"] == 0.0 and hit["collision_any_to_2s"] == 1.0


def test_real_detection_infos_are_read_and_refused_for_planning():
    # mmdet3d's own test and demo infos (v1.1 data_list): tokens, timestamps in seconds, instance counts
    layout, records = read_infos(os.path.join(REAL, "mmdet3d_demo_scene0061_sample0",
                                              "n015-2018-07-24-11-22-45+0800.pkl"))
    assert layout == "detection" and records[0]["token"] == "ca9a282c9e77460f8360f564131a8af5"
    assert len(records[0]["instances"]) == 69
    np.testing.assert_allclose(np.asarray(records[0]["ego2global"])[:3, 3], [411.3039, 1180.8904, 0.0], atol=1e-4)
    path = os.path.join(REAL, "mmdet3d_tests", "nus_info.pkl")
    layout, records = read_infos(path)
    assert layout == "detection" and records[0]["token"] == "fd8420396768425eabec9bdddf7e64b6"
    with pytest.raises(DatasetError, match="nus_info.pkl.*no ego future.*gt_ego_fut_trajs"):
        PlanningInfoLoader(path)


def test_bad_infos_name_the_file_token_and_field(tmp_path):
    info = vad_info()
    info["gt_ego_fut_trajs"] = np.zeros((6, 3))
    loader = PlanningInfoLoader(write(tmp_path, [info]))
    with pytest.raises(DatasetError, match="t0.*gt_ego_fut_trajs has shape"):
        loader.get("t0")
    with pytest.raises(DatasetError, match="duplicate sample tokens"):
        PlanningInfoLoader(write(tmp_path, [vad_info(), vad_info()], "dup.pkl"))

    class Payload:
        def __reduce__(self):
            return os.system, ("echo owned",)

    evil = tmp_path / "evil.pkl"
    evil.write_bytes(pickle.dumps({"infos": [Payload()]}))
    with pytest.raises(DatasetError, match=r"refusing to load global (posix|nt)\.system"):
        PlanningInfoLoader(evil)


def test_a_folder_and_split_find_the_temporal_info(tmp_path):
    write(tmp_path, [vad_info()])
    assert PlanningInfoLoader(tmp_path, split="val").tokens() == ["t0"]
    with pytest.raises(DatasetError, match="expected one"):
        PlanningInfoLoader(tmp_path, split="train")


def test_score_a_predictions_file_against_the_info_gt(tmp_path):
    # predictions 1 m to the left of every GT waypoint score L2 = 1 m at every horizon, as VAD's own L2 would
    from vatools import score
    from vatools.io import write_predictions
    from vatools.schema import Prediction

    infos = [vad_info("a"), vad_info("b", speed=3.0)]
    path = write(tmp_path, infos)
    loader = PlanningInfoLoader(path)
    preds = [Prediction(t, loader.get(t).trajectory + np.array([0.0, 1.0, 0.0])) for t in loader.tokens()]
    write_predictions(tmp_path / "preds.parquet", preds)
    result = score(tmp_path / "preds.parquet", "nuscenes_infos", root=path, video_quality=False, consistency=False,
                   pdms=None)
    metrics = result.summary["metrics"]
    assert metrics["L2@3s"]["value"] == pytest.approx(1.0) and metrics["L2@3s"]["n"] == 2


def _vad_results(infos, preds, cmd_index=2, boxes=None):
    """VAD's results.pkl (mmcv.dump, pickle protocol 2) for ``infos`` in timestamp order."""
    import torch

    order = sorted(range(len(infos)), key=lambda i: infos[i]["timestamp"])
    out = []
    for i in order:
        cmd = torch.zeros(1, 1, 1, 3)
        cmd[..., cmd_index] = 1
        out.append({"pts_bbox": {"ego_fut_preds": torch.as_tensor(preds[i], dtype=torch.float32),
                                 "ego_fut_cmd": cmd, "scores_3d": torch.rand(3), **({"boxes_3d": boxes} if boxes
                                                                                   else {})},
                    "metric_results": {"plan_L2_1s": 0.0}})
    return pickle.dumps(out, protocol=2)


def test_vad_results_are_read_in_the_info_files_timestamp_order(tmp_path, capsys):
    import sys
    import types

    from vatools.cli import main
    from vatools.loaders.planning_results import read_vad_results

    # two infos written out of time order; VAD's per-command plans (3, 6, 2) in the LiDAR frame: the
    # straight-command plan goes +y (forward) 4 m per step, the others 1 m: only index 2 (straight) is read
    infos = [vad_info("late"), vad_info("early")]
    infos[0]["timestamp"] += 500_000
    path = write(tmp_path, infos)
    preds = np.zeros((2, 3, 6, 2))
    preds[:, :, :, 1] = 1.0
    preds[:, 2, :, 1] = 4.0
    preds[1, 2, :, 1] = 5.0                     # "early" (second in file, first in time) plans exactly its GT

    class LiDARInstance3DBoxes:                 # mmdet3d's box class, as it pickles (never imported by vatools)
        def __init__(self):
            self.tensor, self.box_dim, self.with_yaw = np.zeros((3, 9)), 9, True

    module = types.ModuleType("mmdet3d.core.bbox.structures.lidar_box3d")
    LiDARInstance3DBoxes.__module__ = module.__name__
    LiDARInstance3DBoxes.__qualname__ = "LiDARInstance3DBoxes"
    module.LiDARInstance3DBoxes = LiDARInstance3DBoxes
    names = ["mmdet3d", "mmdet3d.core", "mmdet3d.core.bbox", "mmdet3d.core.bbox.structures", module.__name__]
    saved = {n: sys.modules.get(n) for n in names}
    for n in names[:-1]:
        sys.modules[n] = types.ModuleType(n)
    sys.modules[module.__name__] = module
    try:
        data = _vad_results(infos, preds, boxes=LiDARInstance3DBoxes())
    finally:
        for n, m in saved.items():
            if m is None:
                sys.modules.pop(n, None)
            else:
                sys.modules[n] = m
    results = tmp_path / "results.pkl"
    results.write_bytes(data)
    plans = read_vad_results(results, path)
    # in time order: "early" is entry 0 (plan 5 m/step = its GT), "late" entry 1 (4 m/step)
    np.testing.assert_allclose(plans["early"][:, 0], 5.0 * np.arange(1, 7), atol=1e-5)
    np.testing.assert_allclose(plans["late"][:, 0], 4.0 * np.arange(1, 7), atol=1e-5)
    np.testing.assert_allclose(plans["late"][:, 1], 0.0, atol=1e-5)
    # scored against the same info file: "early" L2 0, "late" L2 = 1 m per step behind -> 6 m at 3 s
    assert main(["score", str(results), "--format", "vad", "--dataset", "nuscenes_infos", "--root", str(path),
                 "--planning", "vad_legacy", "--out", str(tmp_path / "run")]) == 0
    import json
    summary = json.loads((tmp_path / "run" / "summary.json").read_text())
    # vad_legacy averages up to t: late's errors 1..6 m -> mean(1..6) = 3.5 at 3 s; early 0 -> 1.75 over both
    assert summary["metrics"]["L2@3s"]["value"] == pytest.approx(1.75, abs=1e-5)
    # one entry short of the info file: refused with the counts
    results.write_bytes(_vad_results(infos[:1], preds[:1]))
    with pytest.raises(DatasetError, match="1 results for 2 infos"):
        read_vad_results(results, path)
    assert main(["score", str(results), "--format", "vad", "--dataset", "synthetic"]) == 2
    assert "--dataset nuscenes_infos --root INFO_FILE" in capsys.readouterr().err


def _sparsedrive_results(infos, plans):
    """SparseDrive's results.pkl: ``[{"img_bbox": {...}}]`` as ``HierarchicalPlanningDecoder.decode`` fills it
    (per-command, per-mode cumulated plans; the GT-command, best-mode one as ``final_planning``)."""
    import torch

    order = sorted(range(len(infos)), key=lambda i: infos[i]["timestamp"])
    out = []
    for i in order:
        final = torch.as_tensor(plans[i], dtype=torch.float32)
        out.append({"img_bbox": {"boxes_3d": torch.zeros(2, 10), "scores_3d": torch.rand(2),
                                 "planning_score": torch.rand(3, 6), "planning": final.expand(3, 6, 6, 2).clone(),
                                 "final_planning": final, "ego_period": torch.zeros(1),
                                 "ego_anchor_queue": torch.zeros(1, 4, 11)}})
    return pickle.dumps(out, protocol=2)


def test_sparsedrive_and_genad_results_are_read_in_info_order(tmp_path):
    from vatools.loaders.planning_results import read_results

    # SparseDrive: final_planning is already cumulated (LiDAR frame, +y forward): 2 m per step for "b"
    infos = [vad_info("b"), vad_info("a")]
    infos[0]["timestamp"] += 500_000
    path = write(tmp_path, infos)
    plans = np.zeros((2, 6, 2))
    plans[0, :, 1] = 2.0 * np.arange(1, 7)
    plans[1, :, 1] = 5.0 * np.arange(1, 7)
    results = tmp_path / "sparsedrive.pkl"
    results.write_bytes(_sparsedrive_results(infos, plans))
    poses = read_results(results, "sparsedrive", infos_path=path)
    np.testing.assert_allclose(poses["b"][:, 0], 2.0 * np.arange(1, 7), atol=1e-5)   # LiDAR +y = ego +x
    np.testing.assert_allclose(poses["a"][:, :2], [[5.0 * k, 0.0] for k in range(1, 7)], atol=1e-5)
    # GenAD keeps VAD's layout (per-step offsets per command, the GT command's row cumulated)
    offsets = np.zeros((2, 3, 6, 2))
    offsets[:, 2, :, 1] = [[2.0], [5.0]]
    genad = tmp_path / "genad.pkl"
    genad.write_bytes(_vad_results(infos, offsets))
    for token, p in read_results(genad, "genad", infos_path=path).items():
        np.testing.assert_allclose(p, poses[token], atol=1e-5)
    results.write_bytes(pickle.dumps([{"img_bbox": {"planning": np.zeros((3, 6, 6, 2))}}] * 2))
    with pytest.raises(DatasetError, match="entry 0 has no img_bbox.final_planning"):
        read_results(results, "sparsedrive", infos_path=path)


def _uniad_results(entries):
    """UniAD's results.pkl: ``custom_multi_gpu_test``'s ``{"bbox_results": [...], ...}``; each entry keeps
    ``token`` and ``planning_traj`` = the planning head's cumulated ``sdc_traj`` (1, 6, 2), LiDAR frame."""
    import torch

    out = [{"token": token, "planning_traj": torch.as_tensor(plan[None], dtype=torch.float32),
            "planning_traj_gt": [torch.zeros(1, 1, 6, 3)], "command": torch.tensor([2]),
            "scores_3d": torch.rand(3), "track_ids": torch.arange(3)} for token, plan in entries]
    return pickle.dumps({"bbox_results": out, "planning_results_computed": {"L2": torch.zeros(6)}}, protocol=2)


def test_uniad_results_score_against_the_nuscenes_tables(tmp_path, capsys):
    import json

    from vatools.cli import main
    from vatools.frames import rotate_points
    from vatools.loaders.nuscenes import NuScenesLoader
    from vatools.synthetic.export import write_nuscenes
    from vatools.synthetic.samples import default_camera
    from vatools.synthetic.world import make_scene

    root = write_nuscenes([make_scene(0, 6)], tmp_path / "nus", camera=default_camera(160, 96), names=["scene-0061"])
    loader = NuScenesLoader(root, reference="lidar")        # UniAD's GT: the LiDAR origin's path
    tokens = [t for t in loader.tokens() if loader.get(t).trajectory_valid.all()][:4]
    # UniAD plans the GT exactly, in the LiDAR frame: the GT (ego axes) rotated by minus the LiDAR-to-ego yaw
    entries = [(t, rotate_points(loader.get(t).trajectory[:6, :2], -loader.lidar_to_ego_yaw(t))) for t in tokens]
    results = tmp_path / "uniad.pkl"
    results.write_bytes(_uniad_results(entries))
    assert main(["score", str(results), "--format", "uniad", "--dataset", "nuscenes", "--root", str(root),
                 "--allow-missing", "--planning", "uniad_legacy", "--out", str(tmp_path / "run")]) == 0
    summary = json.loads((tmp_path / "run" / "summary.json").read_text())
    assert summary["metrics"]["L2@3s"]["value"] == pytest.approx(0.0, abs=1e-5)
    assert summary["metrics"]["L2@3s"]["n"] == len(tokens)
    # a token the dataset does not have is named
    results.write_bytes(_uniad_results(entries + [("f" * 32, entries[0][1])]))
    assert main(["score", str(results), "--format", "uniad", "--dataset", "nuscenes", "--root", str(root),
                 "--allow-missing", "--out", str(tmp_path / "run2")]) == 2
    assert "f" * 32 in capsys.readouterr().err
    results.write_bytes(pickle.dumps([{"token": "x"}]))
    assert main(["score", str(results), "--format", "uniad", "--dataset", "nuscenes", "--root", str(root),
                 "--out", str(tmp_path / "run3")]) == 2
    assert "bbox_results" in capsys.readouterr().err

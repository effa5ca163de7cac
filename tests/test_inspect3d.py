"""3-D inspection: the exported .glb holds the sample's boxes, in the ego frame, under named nodes."""

import subprocess
import sys

import numpy as np
import pytest
import trimesh

from vatools import evaluate
from vatools.cli import main
from vatools.metrics.geometry import box_corners
from vatools.viz3d.inspect import inspect_run, open_run_dataset, render_png
from vatools.viz3d.scene import category_style, node_transform_in_ego

OPTS = {"scenes": 6, "seed": 3}


@pytest.fixture(scope="module")
def cv_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("runs") / "cv"
    evaluate("constant_velocity", "synthetic", dataset_options=OPTS, out=out)
    return out


def world_vertices(scene, node):
    geom = scene.geometry[scene.graph[node][1]]
    T = node_transform_in_ego(scene, node)
    return geom.vertices @ T[:3, :3].T + T[:3, 3]


def test_export_reload_and_check_boxes(cv_run, tmp_path):
    from vatools.results import read_run

    run = read_run(cv_run)
    record = next(r for r in run.per_sample if r["collision_any"])
    token = record["token"]
    path = inspect_run(cv_run, token=token, out=tmp_path / "scene.glb")[0]
    scene = trimesh.load(str(path), file_type="glb")
    sample = open_run_dataset(run.summary).get(token)
    names = set(scene.graph.nodes_geometry)
    a = sample.agents
    agent_nodes = {n for n in names if n.startswith("agent/")}
    assert len(agent_nodes) == int(a.valid.sum())  # one node per agent and valid step
    assert {f"ego_gt/t{k}" for k in range(1, 9) if sample.trajectory_valid[k - 1]} == \
        {n for n in names if n.startswith("ego_gt/")}
    assert {f"ego_pred/t{k}" for k in range(1, 9)} == {n for n in names if n.startswith("ego_pred/")}
    assert "camera_frustum" in names and "ground" in names
    # every agent box's vertices are the sample's box corners (ego frame, z up) to 1e-6
    for m in range(len(a)):
        _, height = category_style(str(a.category[m]))
        for k in np.flatnonzero(a.valid[:, m]):
            v = world_vertices(scene, f"agent/{a.track_id[m]}/t{k}")
            corners = box_corners(*a.centers[k, m], a.yaw[k, m], *a.size[k, m])
            expected = np.concatenate([np.c_[corners, np.zeros(4)], np.c_[corners, np.full(4, height)]])
            dist = np.linalg.norm(v[:, None] - expected[None], axis=-1).min(1)
            assert dist.max() < 1e-6 and len(v) == 8
    # the colliding prediction steps are red, the others blue
    dt = sample.trajectory_dt_s
    for k in range(1, 7):
        geom = scene.geometry[scene.graph[f"ego_pred/t{k}"][1]]
        red = tuple(geom.visual.face_colors[0][:3]) == (230, 30, 30)
        assert red == bool(record[f"collision_{k * dt:g}s"])
    # glTF is +Y up: the root node stands the ego frame (z up) up
    up = scene.graph.get("ego_frame")[0] @ np.array([0, 0, 1.0, 0])
    assert np.allclose(up[:3], [0, 1, 0])


def test_all_collisions_and_vo_tracks(tmp_path):
    run_dir = tmp_path / "gt"
    evaluate("ground_truth", "synthetic", mode="joint", dataset_options=OPTS, consistency_max_samples=4, out=run_dir,
             video_quality=False)
    from vatools.results import read_run

    rec = next(r for r in read_run(run_dir).per_sample if r.get("vo_track_sim2"))
    path = inspect_run(run_dir, token=rec["token"], out=tmp_path / "vo.glb")[0]
    scene = trimesh.load(str(path), file_type="glb")
    vo_nodes = sorted(n for n in scene.graph.nodes_geometry if n.startswith("vo/sim2/"))
    assert len(vo_nodes) == len(rec["vo_track_sim2"])
    # the oracle never collides: --all-collisions exports nothing
    assert main(["inspect", str(run_dir), "--all-collisions", "--out", str(tmp_path / "none")]) == 0
    assert not (tmp_path / "none").exists() or not any((tmp_path / "none").iterdir())


def test_cli_inspect_and_rendering(cv_run, tmp_path, capsys):
    assert main(["inspect", str(cv_run), "--all-collisions", "--out", str(tmp_path / "hits")]) == 0
    files = sorted((tmp_path / "hits").glob("*.glb"))
    assert files and len(files) == len(capsys.readouterr().out.split())
    render_png(files[0], tmp_path / "scene.png")
    assert (tmp_path / "scene.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert main(["inspect", str(cv_run), "--token", "nope"]) == 2
    # --view says what is missing instead of failing obscurely
    try:
        import open3d  # noqa: F401
    except ImportError:
        assert main(["inspect", str(cv_run), "--token", files[0].stem, "--out", str(tmp_path / "v.glb"),
                     "--view"]) == 1
        assert "open3d" in capsys.readouterr().err


def test_metrics_and_evaluate_do_not_import_trimesh_or_open3d():
    code = ("import sys, vatools.metrics, vatools.metrics.planning, vatools.runner; "
            "import vatools; vatools.evaluate('constant_velocity', 'synthetic', dataset_options={'scenes': 2}); "
            "print('trimesh' in sys.modules, 'open3d' in sys.modules)")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout.split()
    assert out == ["False", "False"]


def test_open3d_registration_cross_checks_sim3_umeyama():
    o3d = pytest.importorskip("open3d", reason="open3d (optional viz3d extra) is not installed or does not load",
                              exc_type=ImportError)
    from vatools.dpvo_bridge.align import umeyama

    rng = np.random.default_rng(0)
    src = rng.normal(size=(50, 3))
    q, _ = np.linalg.qr(rng.normal(size=(3, 3)))
    R = q * np.sign(np.linalg.det(q))
    dst = 2.5 * src @ R.T + [1.0, -2.0, 0.5]
    pcd_s, pcd_d = o3d.geometry.PointCloud(), o3d.geometry.PointCloud()
    pcd_s.points, pcd_d.points = o3d.utility.Vector3dVector(src), o3d.utility.Vector3dVector(dst)
    corr = o3d.utility.Vector2iVector(np.c_[np.arange(50), np.arange(50)])
    est = o3d.pipelines.registration.TransformationEstimationPointToPoint(with_scaling=True)
    T = est.compute_transformation(pcd_s, pcd_d, corr)
    r = umeyama(src, dst)
    assert np.allclose(T[:3, :3], r.s * r.R, atol=1e-9) and np.allclose(T[:3, 3], r.t, atol=1e-9)

"""Precomputed NAVSIM PDMS scenes: exact round trips, a resumable build, the same PDMS as from the logs."""

from __future__ import annotations

import json

import numpy as np
import pytest
import shapely

from vatools import score
from vatools.cli import main
from vatools.errors import DatasetError
from vatools.io import write_predictions
from vatools.loaders.navsim import NavsimLoader
from vatools.loaders.pdms_scene_file import read_scene_file, write_scene_file
from vatools.schema import Prediction
from vatools.synthetic.export import write_navsim
from vatools.synthetic.samples import default_camera
from vatools.synthetic.world import make_scene


@pytest.fixture(scope="module")
def navsim_root(tmp_path_factory):
    return write_navsim([make_scene(0, 6)], tmp_path_factory.mktemp("nav"), camera=default_camera(160, 96),
                        render=False)


def test_a_scene_file_reads_back_exactly(tmp_path, navsim_root):
    loader = NavsimLoader(navsim_root, "mini", verify="none")
    token = next(t for t in loader.tokens() if loader.pdm_scene(t) is not None)
    record = loader.pdm_scene(token)
    record["reference"] = np.arange(41 * 11, dtype=float).reshape(41, 11) / 7
    back = read_scene_file(write_scene_file(tmp_path / "s.npz", record, reference_protocol="navsim_v1.1"), token)
    assert set(back) == set(record)
    for key in ("initial_state", "centerline", "reference", "human_trajectory", "human_past"):
        np.testing.assert_array_equal(back[key], record[key])
    assert back["previous_token"] == record["previous_token"]
    assert back["traffic_lights"] == record["traffic_lights"]
    # NAVSIM v2's inputs come from the logs: the logged plan is the sample's GT trajectory, the past its
    # history, and a frame 0.5 s earlier in the log is the previous token
    sample = loader.get(token)
    np.testing.assert_allclose(record["human_trajectory"], sample.trajectory, atol=1e-9)
    assert record["human_past"].shape == (4, 7) and record["previous_token"] is not None
    record["traffic_lights"] = [{"7": k < 3, "8": False} for k in range(9)]
    lit = read_scene_file(write_scene_file(tmp_path / "lit.npz", record), token)
    assert lit["traffic_lights"] == record["traffic_lights"]
    assert back["route_lane_ids"] == list(record["route_lane_ids"])
    assert back["speed_limit_mps"] == record["speed_limit_mps"]
    for got, want in zip(back["agents"], record["agents"], strict=True):
        for name, values in want.items():
            np.testing.assert_array_equal(got[name], values)
    for layer, items in record["map_polygons"].items():
        assert set(back["map_polygons"][layer]) == set(items)
        for pid, wkt in items.items():
            assert back["map_polygons"][layer][pid].equals_exact(shapely.from_wkt(wkt), 0.0)
    with pytest.raises(DatasetError, match="holds scene"):
        read_scene_file(tmp_path / "s.npz", "another-token")
    (tmp_path / "bad.npz").write_bytes(b"PK\x03\x04 damaged")
    with pytest.raises(DatasetError, match="bad.npz"):
        read_scene_file(tmp_path / "bad.npz", token)


def test_the_cache_builds_resumes_and_scores_as_the_logs_do(tmp_path, navsim_root, capsys):
    args = ["navsim", "cache", "--root", str(navsim_root), "--split", "mini", "--executor", "serial"]
    assert main(args) == 0
    cache = navsim_root / "pdms_scenes" / "mini"
    manifest = json.loads((cache / "manifest.json").read_text())
    loader = NavsimLoader(navsim_root, "mini", verify="none")
    scored = [t for t in loader.tokens() if loader.pdm_scene_from_logs(t) is not None]
    assert manifest["num_scenes"] == len(scored) == len(list(cache.glob("*.npz"))) > 0
    assert manifest["num_tokens"] - manifest["num_scenes"] == len(manifest["not_eligible"])
    assert "written" in capsys.readouterr().out
    # a second build keeps every file
    assert main(args) == 0
    assert f"0 scene files written, {len(scored)} kept" in capsys.readouterr().out
    # PDMS from the cached scenes equals PDMS from logs + map records, scene by scene
    preds = {t: Prediction(t, loader.targets(t).trajectory * 0.8, 0.5) for t in loader.tokens()}
    path = write_predictions(tmp_path / "p.parquet", preds)
    options = {"verify": "none"}
    cached = score(path, "navsim", root=navsim_root, split="mini", dataset_options=options, metrics=["pdms"])
    empty = tmp_path / "no-cache"
    empty.mkdir()
    direct = score(path, "navsim", root=navsim_root, split="mini", metrics=["pdms"],
                   dataset_options={**options, "scene_cache": str(empty)})
    assert cached.summary["metrics"]["pdms"] == direct.summary["metrics"]["pdms"]
    per_token = [(r["token"], r.get("pdms")) for r in cached.per_sample]
    assert per_token == [(r["token"], r.get("pdms")) for r in direct.per_sample]
    assert sum(v is not None and np.isfinite(v) for _, v in per_token) == len(scored)


def test_has_pdm_scene_agrees_with_pdm_scene(tmp_path, navsim_root):
    # logs + map records (every NAVSIM window has 5 s of future), then no map records and a scene cache for half
    # of the tokens: the cheap check says exactly which tokens have a record
    loader = NavsimLoader(navsim_root, "mini", verify="none")
    tokens = loader.tokens()
    with_scene = [t for t in tokens if loader.pdm_scene(t) is not None]
    assert len(with_scene) > 1
    assert [loader.has_pdm_scene(t) for t in tokens] == [t in with_scene for t in tokens]
    for t in with_scene[: len(with_scene) // 2]:
        write_scene_file(tmp_path / f"{t}.npz", loader.pdm_scene(t))
    no_maps = NavsimLoader(navsim_root, "mini", verify="none", maps_dir=tmp_path / "none", scene_cache=tmp_path)
    found = [no_maps.has_pdm_scene(t) for t in tokens]
    assert found == [no_maps.pdm_scene(t) is not None for t in tokens] and 0 < sum(found) < len(tokens)

"""NAVSIM metric caches read as NAVSIM writes them: the same PDMS as the scene they hold, nothing executed."""

from __future__ import annotations

import lzma
import os
import pickle

import navsim_pickles
import numpy as np
import pytest

from vatools.errors import DatasetError
from vatools.loaders.navsim_cache import MetricCache, read_metric_cache, sample_reference, scene_record
from vatools.metrics import pdms

T0 = 1_630_000_000_000_000       # a start time whose 0.1 s samples NAVSIM's float arithmetic hits exactly


@pytest.fixture(scope="module", autouse=True)
def navsim_classes():
    saved = navsim_pickles.install()
    yield
    navsim_pickles.restore(saved)


@pytest.fixture(scope="module")
def world():
    from vatools.synthetic.pdms_scenes import pdm_scenes
    from vatools.synthetic.samples import scene_samples
    from vatools.synthetic.world import make_scene

    scenes, plans = [], []
    for index in (0, 6):                      # a junction turn (with its light) and a straight road
        w = make_scene(0, index)
        samples = {s.token: s for s in scene_samples(w)}
        for token, scene in sorted(pdm_scenes(w).items()):
            scenes.append(pdms.PDMScene.coerce(scene))
            plans.append(samples[token].trajectory)
    pdms.score_scenes(scenes, plans)          # computes and keeps every scene's PDM-Closed reference
    return scenes, plans


def _write_all(root, scenes):
    for scene in scenes:
        log = scene.token.rsplit("-k", 1)[0]
        anchor = int(scene.token.rsplit("-k", 1)[1])
        navsim_pickles.write_metric_cache(root, scene, t0_us=T0 + 500_000 * anchor, log_name=log)


@pytest.mark.parametrize("protocol", ["navsim_v1.1", "navsim_v2_one_stage"])
def test_pdms_from_the_metric_cache_equals_pdms_of_the_scene_it_holds(tmp_path, world, protocol):
    scenes, plans = world
    _write_all(tmp_path, scenes)
    cache = MetricCache(tmp_path)
    assert cache.tokens() == sorted(s.token for s in scenes)
    records = [cache.pdm_scene(s.token) for s in scenes]
    direct = pdms.score_scenes(scenes, plans, protocol=protocol)
    cached = pdms.score_scenes(records, plans, protocol=protocol)
    columns = pdms.result_columns(pdms.load_pdms_protocol(protocol))
    for a, b in zip(direct, cached, strict=True):
        for c in columns:
            assert getattr(b, c) == pytest.approx(getattr(a, c), abs=1e-9, nan_ok=True), (a.token, c)
    # the inputs themselves: boxes rebuilt from the occupancy polygons, the sampled reference, the maps
    for scene, record in zip(scenes, records, strict=True):
        want, got = pdms.prepare_scene(scene), pdms.prepare_scene(pdms.PDMScene.coerce(record))
        assert list(got[1].tokens) == list(want[1].tokens) and list(got[1].types) == list(want[1].types)
        np.testing.assert_array_equal(got[1].present, want[1].present)
        np.testing.assert_array_equal(got[1].stopped, want[1].stopped)
        yaw = np.cos(got[1].boxes[..., 2] - want[1].boxes[..., 2])
        assert np.allclose(np.delete(got[1].boxes, 2, -1)[want[1].present],
                           np.delete(want[1].boxes, 2, -1)[want[1].present], atol=1e-9)
        assert np.allclose(yaw[want[1].present], 1.0, atol=1e-12)
        np.testing.assert_allclose(record["reference"][:, :3], scene.reference[:, :3], atol=1e-9)
        np.testing.assert_allclose(got[0], want[0], atol=1e-9)
        assert sorted(got[2].ids) == sorted(want[2].ids)
    # the frames of one log pair up 0.5 s apart (NAVSIM's infer_start_adjacent_mapping) ...
    assert [r["previous_token"] for r in records] == [s.previous_token for s in scenes]
    # ... and the junction's light, green here, is read back from the occupancy maps as no red light
    assert all(r["traffic_lights"] is None for r in records)


def test_a_red_light_in_the_cache_becomes_traffic_lights(tmp_path, world):
    scenes, _ = world
    scene = next(s for s in scenes if s.traffic_lights)
    connector = next(iter(scene.traffic_lights[0]))
    red = pdms.PDMScene(**{**scene.__dict__, "traffic_lights": [{connector: f >= 2} for f in range(9)]})
    path = navsim_pickles.write_metric_cache(tmp_path, red, t0_us=T0, log_name="log")
    record = scene_record(read_metric_cache(path), red.token, str(path))
    assert record["traffic_lights"] == [[connector] if f >= 2 else [] for f in range(9)]


def test_reference_sampling_follows_navsims_microsecond_arithmetic():
    # a start time where int((t0_s + k 0.1) * 1e6) falls 1 µs short for some k: the sample is the linear
    # interpolation 1 µs before the state (x moves 10 m/s * 1e-6 s = 1e-5 m less), exactly as NAVSIM samples
    t0 = 1_630_000_000_123_457
    times = t0 + 100_000 * np.arange(41)
    rows = np.zeros((41, 9))
    rows[:, 0], rows[:, 1] = times, 10.0 * 0.1 * np.arange(41)
    got = sample_reference(rows, t0)
    sample_us = np.array([int(t * 1e6) for t in np.arange(0.0, 4.1, 0.1) + t0 * 1e-6])
    short = sample_us < times
    assert short.any() and (times - sample_us <= 1).all()
    np.testing.assert_allclose(got[:, 0], rows[:, 1] - 10.0 * 1e-6 * (times - sample_us), atol=1e-12)


def test_foreign_classes_payloads_and_truncation_are_refused(tmp_path, world):
    scenes, _ = world
    good = navsim_pickles.write_metric_cache(tmp_path, scenes[0], t0_us=T0, log_name="log")

    class Payload:
        def __reduce__(self):
            return os.system, ("echo owned",)

    for name, obj in (("evil", Payload()), ("foreign", {"x": np.random.default_rng(0)})):
        path = tmp_path / name / "metric_cache.pkl"
        path.parent.mkdir()
        path.write_bytes(lzma.compress(pickle.dumps(obj)))
        with pytest.raises(DatasetError, match=r"refusing to load global (posix|nt)\.system|refusing.*numpy\.random"):
            read_metric_cache(path)
    truncated = tmp_path / "cut.pkl"
    truncated.write_bytes(good.read_bytes()[:200])
    with pytest.raises(DatasetError, match="cut.pkl.*lzma|lzma.*cut.pkl|not a readable lzma"):
        read_metric_cache(truncated)
    plain = tmp_path / "plain.pkl"
    plain.write_bytes(lzma.compress(pickle.dumps({"a": 1})))
    with pytest.raises(DatasetError, match="not a NAVSIM MetricCache"):
        read_metric_cache(plain)


def test_score_reads_a_metric_cache_beside_the_logs(tmp_path, capsys):
    # a NAVSIM export of the synthetic world, its PDMS scenes cached as NAVSIM's metric cache (with the
    # references PDM-Closed gave from the logs): `score --metric-cache` gives the very same PDMS
    from vatools import score
    from vatools.cli import main
    from vatools.loaders.navsim import NavsimLoader
    from vatools.synthetic.export import write_navsim
    from vatools.synthetic.samples import default_camera
    from vatools.synthetic.world import make_scene

    root = write_navsim([make_scene(0, 6)], tmp_path / "nav", camera=default_camera(160, 96), render=False)
    loader = NavsimLoader(root, "mini", verify="none")
    tokens = [t for t in loader.tokens() if loader.pdm_scene(t) is not None]
    scenes = [pdms.PDMScene.coerce(loader.pdm_scene(t)) for t in tokens]
    pdms.score_scenes(scenes, [loader.targets(t).trajectory for t in tokens])
    for k, scene in enumerate(scenes):
        navsim_pickles.write_metric_cache(tmp_path / "cache", scene, t0_us=T0 + 500_000 * k, log_name="log")
    plans = {t: loader.targets(t).trajectory for t in loader.tokens()}
    path = tmp_path / "submission.pkl"
    sampling = navsim_pickles.TrajectorySampling()
    path.write_bytes(pickle.dumps({t: navsim_pickles.Trajectory(p.astype(np.float32), sampling)
                                   for t, p in plans.items()}))
    plain = score(path, "navsim", root=root, split="mini", dataset_options={"verify": "none"})
    cached = score(path, "navsim", root=root, split="mini",
                   dataset_options={"verify": "none", "metric_cache": str(tmp_path / "cache")})
    assert cached.summary["metrics"]["pdms"]["value"] == pytest.approx(plain.summary["metrics"]["pdms"]["value"],
                                                                      abs=1e-9)
    assert main(["score", str(path), "--dataset", "navsim", "--root", str(root), "--split", "mini",
                 "--metric-cache", str(tmp_path / "cache"), "--dataset-option", "verify=none",
                 "--out", str(tmp_path / "run")]) == 0
    assert main(["score", str(path), "--metric-cache", str(tmp_path / "cache")]) == 2
    assert "--metric-cache is a NAVSIM option" in capsys.readouterr().err

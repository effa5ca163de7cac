"""Metric families: one interface for every family, protocols carried and checked, third-party families."""

from __future__ import annotations

import json
import subprocess
import sys
import textwrap

import numpy as np
import pytest

import tiny_features
from vatools.metrics import protocols
from vatools.metrics.errors import ProtocolMismatchError
from vatools.metrics.frechet import GaussianStats, frechet_distance, kid
from vatools.runner import evaluate, score

OPTS = {"scenes": 3, "seed": 5}


@pytest.fixture(autouse=True)
def _tiny_extractors():
    tiny_features.register()


def test_protocol_files_are_discovered_and_versioned():
    for family in protocols.FAMILIES:
        names = protocols.names(family)
        assert names[0] == protocols.default(family) and len(set(names)) == len(names) >= 2
        for name in names:
            record = protocols.load(family, name)
            assert record["name"] == name and isinstance(record["version"], int) and record["description"]
    with pytest.raises(protocols.ProtocolError, match="did you mean 'fid_clean'"):
        protocols.load("fid", "fid_cleen")


def test_fid_preprocessing_follows_the_protocol_file(monkeypatch):
    # a protocol file's resize/size fields drive the code: changing the file changes the network input
    from vatools.metrics import fid

    images = np.random.default_rng(0).integers(0, 256, (1, 40, 60, 3), dtype=np.uint8)
    base = fid.preprocess(images, "fid_tf1_bilinear")
    assert tuple(base.shape) == (1, 3, 299, 299)
    original = protocols.load

    def patched(family, name):
        record = original(family, name)
        if name == "fid_tf1_bilinear":
            record["size"] = [64, 64]
        return record

    monkeypatch.setattr(protocols, "load", patched)
    assert tuple(fid.preprocess(images, "fid_tf1_bilinear").shape) == (1, 3, 64, 64)


def _stats(name: str, seed: int, sha="a" * 64) -> GaussianStats:
    record = protocols.load("fid", name)
    s = GaussianStats(protocol={**protocols.identity(record), "weights_sha256": sha}, keep_features=True)
    return s.update(np.random.default_rng(seed).normal(size=(40, 4)))


def test_statistics_of_different_protocols_are_refused_naming_both(tmp_path):
    clean, tf1 = _stats("fid_clean", 0), _stats("fid_tf1_bilinear", 1)
    assert frechet_distance(clean, _stats("fid_clean", 2)) > 0
    for action in (lambda: frechet_distance(clean, tf1), lambda: clean.merge(tf1), lambda: kid(clean, tf1,
                                                                                               subset_size=10)):
        with pytest.raises(ProtocolMismatchError, match="fid_clean v1.*fid_tf1_bilinear v1"):
            action()
    # other weights under the same protocol are another feature space too
    with pytest.raises(ProtocolMismatchError, match="weights bbbbbbbbbbbb"):
        frechet_distance(clean, _stats("fid_clean", 3, sha="b" * 64))
    # a saved reference of another protocol
    clean.save(tmp_path / "ref.npz")
    with pytest.raises(ProtocolMismatchError):
        frechet_distance(GaussianStats.load(tmp_path / "ref.npz"), tf1)


def test_cli_fid_refuses_statistics_files_of_different_protocols(tmp_path, capsys, imported_weights):
    from vatools.cli import main

    _stats("fid_clean", 0).save(tmp_path / "a.npz")
    _stats("fid_tf1_bilinear", 1).save(tmp_path / "b.npz")
    assert main(["fid", str(tmp_path / "a.npz"), str(tmp_path / "b.npz")]) == 2
    assert "cannot compare statistics of fid_clean v1" in capsys.readouterr().err


def test_cli_fid_of_statistics_files_takes_rtol(tmp_path, capsys, imported_weights):
    from vatools.cli import main

    _stats("fid_clean", 0).save(tmp_path / "a.npz")
    _stats("fid_clean", 1).save(tmp_path / "b.npz")
    assert main(["fid", str(tmp_path / "a.npz"), str(tmp_path / "b.npz")]) == 0
    default = capsys.readouterr().out
    assert main(["fid", str(tmp_path / "a.npz"), str(tmp_path / "b.npz"), "--rtol", "1e-6"]) == 0
    assert capsys.readouterr().out == default and default.startswith("FID ")
    assert main(["fid", str(tmp_path / "a.npz"), str(tmp_path / "b.npz"), "--rtol", "-1"]) == 2
    assert "rtol must be a non-negative number" in capsys.readouterr().err


def _comparable(summary: dict) -> dict:
    return {k: v["value"] for k, v in summary["metrics"].items()}


def test_score_of_a_predictions_file_with_videos_equals_evaluate(tmp_path):
    options = {"video": tiny_features.TINY_VIDEO_OPTIONS}
    ran = evaluate("ground_truth", "synthetic", mode="joint", dataset_options=OPTS, out=tmp_path / "run",
                   consistency_max_samples=2, video_max_samples=4, family_options=options)
    from vatools.synthetic.loader import SyntheticLoader

    gt_frames = SyntheticLoader(**OPTS).root   # the oracle's video is the dataset's own frames
    scored = score(tmp_path / "run" / "predictions.parquet", "synthetic", dataset_options=OPTS,
                   out=tmp_path / "scored", consistency_max_samples=2, video_max_samples=4, family_options=options,
                   video_root=gt_frames)
    for name in ("consistency_sim2", "consistency_origin", "fid", "fvd", "kid", "L2@3s", "pdms"):
        assert name in ran.metrics and name in scored.metrics, name
    assert _comparable(scored.summary) == _comparable(ran.summary)
    assert ran.metrics["fid"]["n"] == 4 * 8 and ran.metrics["fvd"]["n"] == 4
    assert ran.metrics["kid"]["subset_size"] == 32 and ran.metrics["kid"]["protocol"]["name"] == "fid_tf1_bilinear"
    assert {"fid", "fvd", "consistency", "planning", "pdms"} <= set(scored.summary["protocols"])
    # a trajectory-only file says why video metrics are skipped
    plain = score(tmp_path / "run" / "predictions.parquet", "synthetic", dataset_options=OPTS, video_quality=False,
                  consistency=False, video_root=gt_frames)
    assert plain.summary["skipped"]["fid"] == "video not requested"
    assert plain.summary["skipped"]["consistency"] == "consistency not requested"


def test_every_metric_record_carries_its_protocol_name_and_version(tmp_path):
    r = evaluate("constant_velocity", "synthetic", dataset_options=OPTS, planning=["vatools", "uniad_legacy"])
    assert r.metrics and all(set(m["protocol"]) == {"name", "version"} for m in r.metrics.values())
    assert r.metrics["uniad_legacy/L2@1s"]["protocol"] == {"name": "uniad_legacy", "version": 1}
    assert r.metrics["pdms"]["protocol"] == protocols.identity(protocols.load("pdms", "navsim_v1.1"))
    for family in ("planning", "pdms"):
        assert {"name", "version"} <= set(r.summary["protocols"][family])


TOY_FAMILY = '''
"""A third-party metric family: the mean forward displacement of the predicted endpoint."""
from dataclasses import dataclass

from vatools.families import Column, FamilyResult, MetricFamily, TableLayout
from vatools.results import metric_entry


@dataclass(frozen=True)
class Options:
    scale: float = 1.0


class EndpointFamily(MetricFamily):
    name = "toy"
    requires = frozenset({"trajectory"})
    Options = Options
    layouts = (TableLayout("toy", "Mean endpoint x (m)", (Column("toy_endpoint_x", "x (m)"),)),)

    def shard(self, context, samples, predictions):
        x = [float(predictions[s.token].trajectory[-1, 0]) * self.options.scale for s in samples]
        return {"sum": sum(x), "n": len(x), "rows": {s.token: {"toy_x": v} for s, v in zip(samples, x)}}

    def merge(self, states):
        n = sum(s["n"] for s in states)
        value = sum(s["sum"] for s in states) / n
        record = metric_entry(value, unit="m", higher_is_better=False, n=n, protocol={"name": "toy", "version": 1})
        rows = {t: r for s in states for t, r in s["rows"].items()}
        return FamilyResult(metrics={"toy_endpoint_x": record}, rows=rows,
                            protocols={"toy": {"name": "toy", "version": 1}})
'''


def test_a_third_party_family_takes_one_class_and_one_entry_point(tmp_path):
    pkg = tmp_path / "toy_pkg"
    (pkg / "toy_family").mkdir(parents=True)
    (pkg / "toy_family" / "__init__.py").write_text(textwrap.dedent(TOY_FAMILY))
    (pkg / "pyproject.toml").write_text(textwrap.dedent('''
        [build-system]
        requires = ["setuptools>=68"]
        build-backend = "setuptools.build_meta"
        [project]
        name = "toy-family"
        version = "0.1.0"
        [project.entry-points."vatools.metric_families"]
        toy = "toy_family:EndpointFamily"
        [tool.setuptools]
        packages = ["toy_family"]
        '''))
    subprocess.run([sys.executable, "-m", "pip", "install", "--no-deps", "--no-build-isolation", "-q", "--target",
                    str(tmp_path / "site"), str(pkg)], check=True, capture_output=True)
    run, scored = tmp_path / "run", tmp_path / "scored"
    code = textwrap.dedent(f'''
        import sys; sys.path.insert(0, {str(tmp_path / "site")!r})
        import vatools
        from vatools.cli import main
        r = vatools.evaluate("constant_velocity", "synthetic", dataset_options={OPTS!r}, out={str(run)!r},
                             family_options={{"toy": {{"scale": 2.0}}}})
        s = vatools.score({str(run / "predictions.parquet")!r}, "synthetic", dataset_options={OPTS!r},
                          out={str(scored)!r}, metrics="planning,toy")
        print(r.value("toy_endpoint_x"), s.value("toy_endpoint_x"))
        assert main(["table", {str(run)!r}, {str(scored)!r} + "=scored", "--layout", "toy"]) == 0
        ''')
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    assert out.returncode == 0, out.stderr
    lines = out.stdout.splitlines()
    ran_value, scored_value = map(float, lines[0].split())
    summary = json.loads((run / "summary.json").read_text())
    # constant velocity's endpoint x is 4 s x vx; the family's option doubled it, the summary records the option
    assert ran_value == pytest.approx(2 * scored_value) and ran_value > 0
    assert summary["protocols"]["toy"] == {"name": "toy", "version": 1}
    assert summary["config"]["metric_families"]["toy"] == {"scale": 2.0}
    assert "| x (m)" in out.stdout and "| scored" in out.stdout
    assert "Mean endpoint x (m)" in (run / "report.html").read_text()
    assert "toy_x" in json.dumps(vatools_rows(run))


def vatools_rows(run) -> list:
    from vatools.results import read_run

    return read_run(run).per_sample[:2]


def test_cli_fid_with_kid_and_a_pytorch_fid_reference(tmp_path, capsys, monkeypatch):
    # `vatools fid A B --kid`: FID and KID of two folders (the tiny extractor stands in for Inception); a
    # pytorch-fid mu/sigma reference compares under the run's protocol, and --kid refuses statistics files
    import cv2

    import vatools.features as features
    from vatools.cli import main
    from vatools.metrics.frechet import frechet_distance as fd
    from vatools.metrics.frechet import kid as kid_of

    monkeypatch.setattr(features, "fid_inception", lambda protocol, device: tiny_features.TinyFeatures(protocol))
    rng = np.random.default_rng(3)
    for name, shift in (("real", 0), ("fake", 40)):
        (tmp_path / name).mkdir()
        for i in range(24):
            image = np.clip(rng.normal(120 + shift, 40, (32, 32, 3)), 0, 255).astype(np.uint8)
            cv2.imwrite(str(tmp_path / name / f"{i:02d}.png"), image)
    assert main(["fid", str(tmp_path / "real"), str(tmp_path / "fake"), "--kid", "--kid-subsets", "5"]) == 0
    out = capsys.readouterr().out.splitlines()
    from vatools.distributed import folder_stats

    extractor = tiny_features.TinyFeatures("fid_tf1_bilinear")
    real = folder_stats(tmp_path / "real", extractor, clips=False, keep_features=True)
    fake = folder_stats(tmp_path / "fake", extractor, clips=False, keep_features=True)
    assert out[0].startswith(f"FID {fd(real, fake):.4f} ")
    mean, std = kid_of(real, fake, subsets=5, subset_size=24)
    assert out[1] == f"KID {mean:.6f} ± {std:.6f} (5 subsets of 24)"
    np.savez(tmp_path / "ref.npz", mu=real.mean, sigma=real.cov)
    assert main(["fid", str(tmp_path / "ref.npz"), str(tmp_path / "fake")]) == 0
    assert capsys.readouterr().out.startswith(f"FID {fd(real, fake):.4f} ")
    assert main(["fid", str(tmp_path / "ref.npz"), str(tmp_path / "fake"), "--kid"]) == 2
    assert "--kid needs the feature rows" in capsys.readouterr().err
    # `vatools stats FOLDER`: the folder's statistics, in vatools' format or pytorch-fid's
    for fmt in ("vatools", "pytorch-fid"):
        assert main(["stats", str(tmp_path / "real"), "--out", str(tmp_path / f"{fmt}.npz"), "--format", fmt]) == 0
        back = GaussianStats.load(tmp_path / f"{fmt}.npz")
        assert back.foreign == (fmt == "pytorch-fid") and np.allclose(back.mean, real.mean, rtol=1e-12)
        assert np.allclose(back.cov, real.cov, rtol=1e-12)

"""NAVSIM submission pickles read as NAVSIM writes them, with stand-ins for its classes and nothing executed."""

from __future__ import annotations

import os
import pickle
import types

import navsim_pickles
import numpy as np
import pytest

from vatools import score
from vatools.cli import main
from vatools.errors import DatasetError, PredictionsFileError
from vatools.io import read_predictions, validate_predictions
from vatools.loaders.navsim import NavsimLoader
from vatools.loaders.navsim_submission import read_submission
from vatools.synthetic.export import write_navsim
from vatools.synthetic.samples import default_camera
from vatools.synthetic.world import make_scene

# NAVSIM's Trajectory and nuPlan's TrajectorySampling with their module paths and fields, so that pickle writes
# the globals run_create_submission_pickle.py writes (registered only while these tests run)
Trajectory, TrajectorySampling = navsim_pickles.Trajectory, navsim_pickles.TrajectorySampling


@pytest.fixture(scope="module", autouse=True)
def navsim_classes():
    saved = navsim_pickles.install()
    yield
    navsim_pickles.restore(saved)


def _submission(trajectories: dict) -> dict:
    return {"team_name": "t", "authors": ["a"], "email": "e", "institution": "i", "country / region": "c",
            "predictions": [{t: Trajectory(p.astype(np.float32), TrajectorySampling()) for t, p in
                             trajectories.items()}]}


def _poses(speed: float = 5.0) -> np.ndarray:
    k = np.arange(1, 9)
    return np.stack([speed * 0.5 * k, np.zeros(8), np.zeros(8)], -1)


def test_a_submission_reads_back_through_stand_ins(tmp_path):
    path = tmp_path / "submission.pkl"
    path.write_bytes(pickle.dumps(_submission({"a": _poses(), "b": _poses(2.0)})))
    sub = read_submission(path)
    assert sub.meta["team_name"] == "t" and sub.problems == []
    np.testing.assert_array_equal(sub.trajectories["b"][0], _poses(2.0).astype(np.float32))
    assert sub.trajectories["a"][1] == 0.5
    preds = read_predictions(path)
    assert set(preds) == {"a", "b"} and preds["a"].dt_s == 0.5


def test_foreign_classes_payloads_and_truncation_are_refused(tmp_path):
    class Payload:
        def __reduce__(self):
            return (os.system, ("echo pwned > " + str(tmp_path / "ran"),))

    bad = tmp_path / "payload.pkl"
    bad.write_bytes(pickle.dumps({"predictions": [{"a": Payload()}]}))
    with pytest.raises(DatasetError, match=r"refusing to load global (posix|os)\.system"):
        read_submission(bad)
    assert not (tmp_path / "ran").exists()
    foreign = tmp_path / "foreign.pkl"
    foreign.write_bytes(pickle.dumps({"predictions": [{"a": types.SimpleNamespace(poses=_poses())}]}))
    with pytest.raises(DatasetError, match="types.SimpleNamespace"):
        read_submission(foreign)
    cut = tmp_path / "cut.pkl"
    cut.write_bytes(pickle.dumps(_submission({"a": _poses()}))[:-40])
    with pytest.raises(DatasetError, match="cut.pkl"):
        read_submission(cut)
    report = validate_predictions(cut)
    assert report.problems and "not a readable pickle" in str(report.problems[0])


def test_every_bad_trajectory_gets_its_own_line(tmp_path):
    nan = _poses()
    nan[3, 1] = np.nan
    sub = _submission({"ok": _poses(), "nan": nan, "short": _poses()[:6]})
    sub["predictions"][0]["sampled"] = Trajectory(_poses(), TrajectorySampling(8, 8.0, 1.0))
    path = tmp_path / "submission.pkl"
    path.write_bytes(pickle.dumps(sub))
    report = validate_predictions(path, expected_tokens={"ok", "nan", "short", "sampled", "absent"})
    lines = sorted(str(p) for p in report.problems)
    assert len(lines) == 3
    assert "token 'nan'" in lines[0] and "non-finite value at pose 3" in lines[0]
    assert "token 'sampled'" in lines[1] and "8 poses at 1.0 s" in lines[1]
    assert "token 'short'" in lines[2] and "shape (6, 3)" in lines[2]
    assert report.missing_tokens == ["absent"]
    with pytest.raises(PredictionsFileError):
        read_predictions(path)


@pytest.fixture(scope="module")
def navsim_root(tmp_path_factory):
    return write_navsim([make_scene(0, 6)], tmp_path_factory.mktemp("nav"), camera=default_camera(160, 96),
                        render=False)


def test_score_takes_a_submission_as_it_is(tmp_path, navsim_root, capsys):
    loader = NavsimLoader(navsim_root, "mini", verify="none")
    tokens = loader.tokens()
    future = {t: loader.targets(t).trajectory for t in tokens}
    path = tmp_path / "submission.pkl"
    path.write_bytes(pickle.dumps(_submission({t: future[t] for t in tokens[:-1]})))
    args = ["score", str(path), "--dataset", "navsim", "--root", str(navsim_root), "--split", "mini",
            "--dataset-option", "verify=none"]
    # one token is not in the submission: refused unless --allow-missing, and named
    assert main(args) != 0
    assert tokens[-1] in capsys.readouterr().err
    result = score(path, "navsim", root=navsim_root, split="mini", dataset_options={"verify": "none"},
                   allow_missing=True)
    # the submission is the logged future (float32): L2 is float32 rounding, PDMS is scored where maps exist
    metrics = result.summary["metrics"]
    assert metrics["l2_at_3s"]["value"] < 1e-5 and metrics["l2_at_3s"]["n"] == len(tokens) - 1
    assert result.summary["missing_predictions"] == {"count": 1, "tokens": [tokens[-1]]}
    assert 0.0 < metrics["pdms"]["value"] <= 1.0

import json

import numpy as np
import pytest

from vatools import evaluate, score
from vatools.cli import main
from vatools.errors import PredictionsFileError, RunDirectoryError
from vatools.io import read_predictions, write_predictions
from vatools.results import read_run

OPTS = {"scenes": 5, "seed": 1}


def test_ground_truth_scores_zero(tmp_path):
    r = evaluate("ground_truth", "synthetic", dataset_options=OPTS, out=tmp_path / "gt", planning="all")
    for name in ("l2_at_1s", "l2_at_2s", "l2_at_3s", "l2_avg_to_3s", "L2@avg", "stp3_legacy/L2@3s"):
        assert r.value(name) == 0.0, name
    # the synthetic world's ego never hits anything: no GT collisions, so the oracle never collides either
    assert r.summary["protocols"]["planning"]["num_gt_collisions"] == 0
    assert r.value("collision_any_to_3s") == 0.0 and r.value("uniad_legacy/Col@3s") == 0.0
    summary = json.loads((tmp_path / "gt" / "summary.json").read_text())
    assert summary["metrics"]["l2_at_1s"] == {"value": 0.0, "unit": "m", "higher_is_better": False,
                                              "n": r.metrics["l2_at_1s"]["n"],
                                              "protocol": {"name": "vatools", "version": 1}}
    assert summary["protocols"]["planning"]["conventions"]["collision_method"] == "exact"
    # the default first, the other presets in protocols.names() order
    assert [p["name"] for p in summary["protocols"]["planning"]["also"]] == [
        "bevplanner_legacy", "stp3_legacy", "uniad_legacy", "universe_b2d_legacy", "universe_nuscenes_legacy",
        "vad_legacy"]
    assert summary["dataset"]["num_samples"] == len(r.per_sample)
    assert summary["metrics"]["l2_avg_to_avg"]["n"] == summary["metrics"]["l2_avg_to_3s"]["n"] > 0
    assert summary["metrics"]["collision_any_to_avg"]["n"] == summary["metrics"]["collision_any_to_3s"]["n"]
    assert (tmp_path / "gt" / "config.json").exists()


def test_constant_velocity_grows_with_horizon(tmp_path):
    r = evaluate("constant_velocity", "synthetic", dataset_options=OPTS)
    values = [r.value(f"l2_at_{t}s") for t in (1, 2, 3)]
    assert values[0] > 0 and all(b > a for a, b in zip(values, values[1:], strict=False))
    # any-collision-up-to-t can only grow with t
    cols = [r.value(f"collision_any_to_{t}s") for t in (1, 2, 3)]
    assert cols == sorted(cols)


def test_per_sample_matches_hand_computation():
    from vatools.synthetic.loader import SyntheticLoader

    r = evaluate("constant_velocity", "synthetic", dataset_options=OPTS)
    s = SyntheticLoader(**OPTS).get(r.per_sample[0]["token"])
    # constant velocity: position at step k is k * 0.5 s * (vx, vy)
    expect = np.hypot(*(2 * 0.5 * s.ego_velocity - s.trajectory[1, :2]))
    assert np.isclose(r.per_sample[0]["l2_1s"], expect)
    # the headline number is the mean of the per-sample values over the samples valid at that step
    rows = [row for row in r.per_sample if row["valid_steps"] >= 6]
    assert np.isclose(r.value("l2_at_3s"), np.mean([row["l2_3s"] for row in rows]))
    assert r.metrics["l2_at_3s"]["n"] == len(rows)


def test_score_equals_evaluate(tmp_path):
    ev = evaluate("constant_velocity", "synthetic", dataset_options=OPTS, out=tmp_path / "run")
    preds = tmp_path / "run" / "predictions.parquet"
    sc = score(preds, "synthetic", dataset_options=OPTS, out=tmp_path / "scored")
    assert sc.metrics == ev.metrics
    assert read_run(tmp_path / "scored").summary["metrics"] == ev.metrics


def test_missing_predictions_are_an_error_unless_allowed(tmp_path):
    ev = evaluate("constant_velocity", "synthetic", dataset_options=OPTS, out=tmp_path / "run")
    preds = read_predictions(tmp_path / "run" / "predictions.parquet")
    dropped = list(preds)[0]
    del preds[dropped]
    write_predictions(tmp_path / "partial.jsonl", preds)
    with pytest.raises(PredictionsFileError, match="1 dataset tokens have no prediction"):
        score(tmp_path / "partial.jsonl", "synthetic", dataset_options=OPTS)
    r = score(tmp_path / "partial.jsonl", "synthetic", dataset_options=OPTS, allow_missing=True)
    assert r.summary["missing_predictions"] == {"count": 1, "tokens": [dropped]}
    assert r.summary["dataset"]["num_samples"] == ev.summary["dataset"]["num_samples"] - 1


def test_refuses_to_overwrite_a_finished_run(tmp_path, capsys):
    evaluate("ground_truth", "synthetic", dataset_options=OPTS, out=tmp_path / "run")
    with pytest.raises(RunDirectoryError):
        evaluate("ground_truth", "synthetic", dataset_options=OPTS, out=tmp_path / "run")
    args = ["evaluate", "--model", "ground_truth", "--scenes", "5", "--seed", "1", "--split", "all",
            "--out", str(tmp_path / "run")]
    assert main(args) == 2 and "already there" in capsys.readouterr().err
    assert main(args + ["--overwrite"]) == 0


def test_cli_score_and_evaluate(tmp_path, capsys):
    assert main(["evaluate", "--model", "constant_velocity", "--scenes", "5", "--seed", "1", "--split", "all",
                 "--out", str(tmp_path / "a")]) == 0
    assert main(["score", str(tmp_path / "a" / "predictions.parquet"), "--scenes", "5", "--seed", "1", "--split", "all",
                 "--out", str(tmp_path / "b")]) == 0
    out = capsys.readouterr().out
    assert "L2 3s" in out and "constant_velocity" in out and "'vatools'" in out
    assert main(["evaluate", "--model", "nope", "--scenes", "5"]) == 2
    assert "unknown model 'nope'" in capsys.readouterr().err

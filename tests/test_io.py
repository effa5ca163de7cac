import json

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
import pytest

from vatools.cli import main
from vatools.errors import PredictionsFileError
from vatools.io import read_predictions, validate_predictions, write_predictions
from vatools.schema import Prediction


def preds(n=5, T=6, seed=0):
    rng = np.random.default_rng(seed)
    return [Prediction(token=f"t{i}", trajectory=rng.normal(size=(T, 3)) * 10, dt_s=0.5, mode="trajectory",
                       meta={"score": float(i)}) for i in range(n)]


@pytest.mark.parametrize("suffix", [".parquet", ".jsonl"])
def test_round_trip_is_exact(tmp_path, suffix):
    path = tmp_path / f"p{suffix}"
    original = preds()
    write_predictions(path, original)
    back = read_predictions(path)
    assert list(back) == [p.token for p in original]
    for p in original:
        q = back[p.token]
        assert np.array_equal(q.trajectory, p.trajectory)  # bit-exact
        assert q.dt_s == p.dt_s and q.mode == p.mode and q.meta == p.meta


def test_video_path_is_relative_to_file(tmp_path):
    (tmp_path / "videos").mkdir()
    p = Prediction(token="a", trajectory=np.zeros((2, 3)), video=str(tmp_path / "videos" / "a.mp4"))
    write_predictions(tmp_path / "p.parquet", [p])
    assert pq.read_table(tmp_path / "p.parquet").column("video_path").to_pylist() == ["videos/a.mp4"]
    assert read_predictions(tmp_path / "p.parquet")["a"].video == str(tmp_path / "videos" / "a.mp4")


def write_rows(path, rows):
    path.write_text("".join(json.dumps(r) + "\n" for r in rows))
    return path


GOOD = [{"token": f"t{i}", "trajectory": [[1.0, 2.0, 0.0]] * 3, "dt_s": 0.5} for i in range(4)]


def row(i, **kw):
    r = dict(GOOD[i])
    r.update(kw)
    return r


# (rows, expected token, expected column, a fragment of the message)
BAD_CASES = {
    "duplicate": ([GOOD[0], GOOD[1], GOOD[1]], "t1", "token", "duplicate"),
    "nan": ([GOOD[0], row(1, trajectory=[[1.0, float("nan"), 0.0]] * 3)], "t1", "trajectory", "non-finite"),
    "inf": ([GOOD[0], row(1, trajectory=[[1.0, 2.0, float("inf")]] * 3)], "t1", "trajectory", "non-finite"),
    "row_length": ([GOOD[0], row(1, trajectory=[[1.0, 2.0]] * 3)], "t1", "trajectory", "2 values, expected 3"),
    "inconsistent": ([GOOD[0], GOOD[1], row(2, trajectory=[[1.0, 2.0, 0.0]] * 2)], "t2", "trajectory",
                     "inconsistent"),
    "dt_zero": ([GOOD[0], row(1, dt_s=0.0)], "t1", "dt_s", "positive"),
    "dt_negative": ([GOOD[0], row(1, dt_s=-0.5)], "t1", "dt_s", "positive"),
}


@pytest.mark.parametrize("case", sorted(BAD_CASES))
def test_each_problem_names_token_and_column(tmp_path, case, capsys):
    rows, token, column, fragment = BAD_CASES[case]
    path = write_rows(tmp_path / "bad.jsonl", rows)
    report = validate_predictions(path)
    assert not report.ok
    hits = [p for p in report.problems if p.token == token and p.column == column and fragment in p.message]
    assert hits, report.problems
    with pytest.raises(PredictionsFileError) as info:
        read_predictions(path)
    assert info.value.token == token and info.value.column == column
    assert main(["validate", str(path)]) == 1
    out = capsys.readouterr().out
    assert f"token {token!r}" in out and f"column {column!r}" in out and str(path) in out


def test_missing_column(tmp_path, capsys):
    path = write_rows(tmp_path / "bad.jsonl", [{"token": "t0", "trajectory": [[0, 0, 0]]}])
    assert main(["validate", str(path)]) == 1
    assert "column 'dt_s': missing required column" in capsys.readouterr().out


def test_unknown_and_missing_tokens(tmp_path, capsys):
    path = write_rows(tmp_path / "p.jsonl", GOOD[:3])
    tokens = tmp_path / "tokens.txt"
    tokens.write_text("t0\nt1\n# a comment\nt9\nt8\n")
    assert main(["validate", str(path), "--tokens", str(tokens)]) == 1
    out = capsys.readouterr().out
    assert "token 't2': column 'token': unknown token" in out
    assert "2 expected token(s) have no prediction: 't8', 't9'" in out


def test_valid_file_exits_zero(tmp_path, capsys):
    path = write_rows(tmp_path / "p.jsonl", GOOD)
    assert main(["validate", str(path)]) == 0
    assert "OK, 4 predictions" in capsys.readouterr().out


@pytest.mark.parametrize("content", [b"PAR1 not really parquet", b""])
def test_corrupt_parquet_gives_clear_error(tmp_path, content, capsys):
    path = tmp_path / "p.parquet"
    path.write_bytes(content)
    with pytest.raises(PredictionsFileError, match="not a readable Parquet file"):
        read_predictions(path)
    assert main(["validate", str(path)]) == 1
    assert "not a readable Parquet file" in capsys.readouterr().out


def test_truncated_parquet(tmp_path):
    path = tmp_path / "p.parquet"
    write_predictions(path, preds(50))
    data = path.read_bytes()
    path.write_bytes(data[: len(data) // 2])
    with pytest.raises(PredictionsFileError, match=str(path)):
        read_predictions(path)


def test_truncated_jsonl(tmp_path):
    path = tmp_path / "p.jsonl"
    write_predictions(path, preds(3))
    path.write_text(path.read_text()[:-20])
    with pytest.raises(PredictionsFileError, match="line 3: invalid JSON"):
        read_predictions(path)


def test_parquet_written_by_another_tool(tmp_path):
    # a file written with plain pyarrow (float32 values, extra column) is accepted and the extra column kept
    table = pa.table({"token": ["a"], "trajectory": pa.array([[[1.0, 2.0, 0.5]]], pa.list_(pa.list_(pa.float32()))),
                      "dt_s": [0.5], "confidence": [0.9]})
    pq.write_table(table, tmp_path / "p.parquet")
    p = read_predictions(tmp_path / "p.parquet")["a"]
    assert p.trajectory.tolist() == [[1.0, 2.0, 0.5]] and p.meta == {"confidence": 0.9}

"""Run directories that cannot be mixed or corrupted: a lock, verified shards, byte-identical resumes."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest
import toy_models

from vatools import evaluate
from vatools.errors import OutputExistsError, RunDirectoryError
from vatools.run_dir import run_lock

OPTS = {"scenes": 3, "seed": 5}
TESTS = Path(__file__).resolve().parent


def _kill_midway(out: Path, mode: str, kill_at: int) -> int:
    code = (f"import sys; sys.path.insert(0, {str(TESTS)!r}); import toy_models; toy_models.register(); "
            f"import vatools; vatools.evaluate('toy_video', 'synthetic', mode={mode!r}, batch_size=8, "
            f"dataset_options={OPTS!r}, out={str(out)!r}, consistency_max_samples=2, video_quality=False)")
    import os

    env = {**os.environ, "VATOOLS_TEST_KILL_AT": str(kill_at)}
    return subprocess.run([sys.executable, "-c", code], env=env, capture_output=True).returncode


@pytest.mark.parametrize("mode, kill_at", [("trajectory", 3), ("video", 2), ("joint", 4)])
def test_kill_9_and_resume_gives_byte_identical_results(tmp_path, mode, kill_at):
    toy_models.register()
    kw = dict(mode=mode, batch_size=8, dataset_options=OPTS, consistency_max_samples=2, video_quality=False)
    clean = evaluate("toy_video", "synthetic", out=tmp_path / "clean", **kw)
    killed = tmp_path / "killed"
    assert _kill_midway(killed, mode, kill_at) == -9          # died by SIGKILL, mid-run
    manifest = json.loads((killed / ".partial" / "manifest.json").read_text())
    assert len(manifest["shards"]) == kill_at - 1 and not (killed / "summary.json").exists()
    resumed = evaluate("toy_video", "synthetic", out=killed, **kw)
    assert resumed.summary["timing"]["resumed_batches"] == kill_at - 1
    assert (killed / "per_sample.parquet").read_bytes() == (tmp_path / "clean" / "per_sample.parquet").read_bytes()
    assert (killed / "predictions.parquet").read_bytes() == (tmp_path / "clean" / "predictions.parquet").read_bytes()
    assert {k: v["value"] for k, v in resumed.metrics.items()} == {k: v["value"] for k, v in clean.metrics.items()}
    assert not (killed / ".partial").exists() and not (killed / ".lock").exists()


def _interrupted(out: Path) -> Path:
    assert _kill_midway(out, "trajectory", 3) == -9
    return sorted((out / ".partial").glob("predictions-*.parquet"))[0]


def test_an_altered_shard_is_refused_by_name(tmp_path):
    toy_models.register()
    shard = _interrupted(tmp_path / "run")
    data = bytearray(shard.read_bytes())
    data[len(data) // 2] ^= 0x01
    shard.write_bytes(bytes(data))
    with pytest.raises(RunDirectoryError, match=f"{shard.name}.*sha256 differs"):
        evaluate("toy_video", "synthetic", batch_size=8, dataset_options=OPTS, out=tmp_path / "run")


def test_shards_without_their_manifest_or_of_another_model_are_refused(tmp_path):
    toy_models.register()
    _interrupted(tmp_path / "run")
    with pytest.raises(OutputExistsError, match="another configuration"):
        evaluate("ground_truth", "synthetic", batch_size=8, dataset_options=OPTS, out=tmp_path / "run")
    (tmp_path / "run" / ".partial" / "manifest.json").unlink()
    with pytest.raises(RunDirectoryError, match="shards without a manifest"):
        evaluate("toy_video", "synthetic", batch_size=8, dataset_options=OPTS, out=tmp_path / "run")
    # overwrite starts afresh and finishes
    r = evaluate("toy_video", "synthetic", batch_size=8, dataset_options=OPTS, out=tmp_path / "run", overwrite=True)
    assert r.summary["timing"]["resumed_batches"] == 0 and (tmp_path / "run" / "summary.json").exists()


def test_a_second_writer_fails_at_once_naming_the_holder(tmp_path, capsys):
    from vatools.cli import main

    out = tmp_path / "run"
    with run_lock(out):
        with pytest.raises(RunDirectoryError, match=r"in use by another vatools run \(pid \d+"):
            evaluate("constant_velocity", "synthetic", dataset_options=OPTS, out=out, overwrite=True)
        args = ["evaluate", "--model", "constant_velocity", "--scenes", "3", "--seed", "5", "--split", "all",
                "--out", str(out), "--overwrite"]
        assert main(args) == 2 and "in use by another vatools run" in capsys.readouterr().err
    assert main(args) == 0   # the lock is released with its holder


def test_the_summary_is_written_last(tmp_path, monkeypatch):
    # a report that fails leaves no summary: the run is not finished, and a rerun resumes it
    import vatools.report

    def broken(*args, **kwargs):
        raise RuntimeError("the report broke")

    monkeypatch.setattr(vatools.report, "write_report", broken)
    with pytest.raises(RuntimeError, match="the report broke"):
        evaluate("constant_velocity", "synthetic", dataset_options=OPTS, out=tmp_path / "run")
    assert (tmp_path / "run" / "per_sample.parquet").exists() and not (tmp_path / "run" / "summary.json").exists()
    monkeypatch.undo()
    r = evaluate("constant_velocity", "synthetic", dataset_options=OPTS, out=tmp_path / "run")
    assert r.summary["timing"]["resumed_batches"] == 1 and (tmp_path / "run" / "summary.json").exists()

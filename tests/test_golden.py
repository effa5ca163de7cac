"""Golden results: today's numbers of two baselines and the demo's FID/FVD check, pinned to float tolerance.

A fresh run on the suite's seeded world (6 scenes, seed 3) must reproduce ``tests/golden/synthetic-w<N>/``; a
difference prints a table of what changed. Regenerating the files (``python tests/golden/runs.py``) bumps a
file's ``revision`` when a value changes, and CHANGELOG.md must then name that revision and say why.
"""

from __future__ import annotations

import json
import re
from pathlib import Path

import pytest

from golden import runs

REPO = Path(__file__).resolve().parents[1]


def _golden(name: str) -> dict:
    path = runs.folder() / f"{name}.json"
    assert path.exists(), (f"{path} is missing: the synthetic world's version changed or the run is new; run "
                           "`python tests/golden/runs.py` and say why in CHANGELOG.md")
    return json.loads(path.read_text())


@pytest.mark.parametrize("name", ["constant_velocity", "ground_truth_joint", "planning_probe"])
def test_fresh_runs_reproduce_the_golden_results(name):
    golden = _golden(name)
    diffs = runs.differences(name, golden, runs.RUNS[name]())
    assert not diffs, runs.readable(name, diffs)


def test_the_demo_video_check_reproduces_its_golden_values(imported_weights):
    golden = _golden("video_check")
    fresh = runs.video_check()
    diffs = runs.differences("video_check", golden, fresh)
    assert not diffs, runs.readable("video_check", diffs)
    m = fresh["metrics"]
    # and both metrics still rank the blurred, noisy copies below the GT
    assert m["fid/gt_vs_degraded"]["value"] > m["fid/gt_vs_gt"]["value"]
    assert m["fvd/gt_vs_degraded"]["value"] > m["fvd/gt_vs_gt"]["value"]


def test_every_golden_revision_has_a_changelog_entry():
    changelog = (REPO / "CHANGELOG.md").read_text()
    files = sorted(runs.folder().glob("*.json"))
    assert {f.stem for f in files} == set(runs.RUNS)
    for f in files:
        rel = f"{runs.folder().name}/{f.stem}"
        revision = json.loads(f.read_text())["revision"]
        assert re.search(rf"`{re.escape(rel)}`[^\n]*revision {revision}\b", changelog), (
            f"CHANGELOG.md has no entry for golden {rel} revision {revision} (say why its values changed)")


def test_a_perturbed_value_is_reported_readably():
    golden = _golden("constant_velocity")
    fresh = json.loads(json.dumps(golden))
    fresh["metrics"]["L2@3s"]["value"] *= 1 + 1e-6
    text = runs.readable("constant_velocity", runs.differences("constant_velocity", golden, fresh))
    assert "1 golden value(s)" in text and "L2@3s" in text

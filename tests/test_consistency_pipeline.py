"""Video-action consistency through the runner and the CLI."""

import numpy as np

from vatools import evaluate, registry
from vatools.cli import main
from vatools.schema import Prediction

OPTS = {"scenes": 6, "seed": 3}


class ShuffledVideo:
    """GT trajectory with the GT future frames in a wrong order: the video contradicts the trajectory."""

    name, modes = "shuffled_video", ("joint",)
    privileged = True   # built from the GT: it must declare it to see the sample

    def predict(self, samples, mode="joint"):
        rng = np.random.default_rng(0)
        return [Prediction(token=s.token, trajectory=s.trajectory, dt_s=s.trajectory_dt_s, mode=mode,
                           video=tuple(s.future_frames[i] for i in rng.permutation(len(s.future_frames))))
                for s in samples]


def test_consistency_moves_the_right_way(tmp_path):
    gt = evaluate("ground_truth", "synthetic", mode="joint", dataset_options=OPTS, consistency_max_samples=4,
                  video_quality=False,
                  out=tmp_path / "gt")
    registry.models.register("shuffled_video", ShuffledVideo)
    try:
        bad = evaluate("shuffled_video", "synthetic", mode="joint", dataset_options=OPTS, consistency_max_samples=4,
                       video_quality=False)
    finally:
        registry.models.unregister("shuffled_video")
    g, b = gt.value("consistency_sim2"), bad.value("consistency_sim2")
    assert gt.metrics["consistency_sim2"]["n"] == 4 and np.isfinite(g)
    assert b > 2 * g, (g, b)
    assert gt.summary["protocols"]["consistency"]["name"] == "consistency_sim2"
    rows = [r for r in gt.per_sample if "consistency_sim2" in r]
    assert len(rows) == 4 and np.isclose(np.nanmean([r["consistency_sim2"] for r in rows]), g)
    # the interchange file keeps the video as frame paths, and the CLI model row reproduces the figure
    out = tmp_path / "table"
    from vatools.synthetic.loader import SyntheticLoader

    frames = str(SyntheticLoader(**OPTS).root)   # the oracle's video is the dataset's frames: allow that folder
    assert main(["consistency", "--scenes", "6", "--seed", "3", "--split", "all", "--limit", "4", "--trajectories",
                 str(tmp_path / "gt" / "predictions.parquet"), "--video-root", frames, "--label", "oracle",
                 "--out", str(out)]) == 0
    table = (out / "consistency.md").read_text()
    gt_row = next(line for line in table.splitlines() if line.startswith("| GT reference"))
    oracle_row = next(line for line in table.splitlines() if line.startswith("| oracle"))
    assert gt_row.split("|")[2] == oracle_row.split("|")[2]


def test_trajectory_only_model_skips_consistency_with_a_reason():
    r = evaluate("constant_velocity", "synthetic", dataset_options=OPTS)
    assert "consistency_sim2" not in r.metrics
    assert "no video" in r.summary["skipped"]["consistency"]

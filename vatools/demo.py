"""``vatools demo``: the embedded synthetic benchmark end to end.

Scores two baselines (planning and PDMS), the GT-reference row of the video-action consistency table, the
shipped UNIVERSE checkpoints against constant velocity on the test split, and an FID/FVD sanity check (GT
against GT, and against blurred, noisy copies: the metrics must rank the degraded set worse); writes run
directories, ``tables.md``, ``universe_tables.md`` and ``index.html``. Text goes to ``emit`` line by line.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from pathlib import Path

import cv2
import numpy as np

from .atomic import atomic_write
from .runner import evaluate
from .schema import load_frame
from .tables import build_table, render_table, run_label

UNIVERSE_RUNS = (("constant_velocity", None, "trajectory", "constant_velocity_trajectory_test"),
                 ("universe", None, "trajectory", "universe_trajectory_test"),
                 ("universe", "demo-novid", "trajectory", "universe_novid_trajectory_test"),
                 ("universe", None, "joint", "universe_joint_test"))


def run_demo(out="vatools-demo", *, scenes: int = 64, seed: int = 0, planning="vatools",
             consistency_samples: int = 32, video_clips: int = 8, emit: Callable[[str], None] = print) -> Path:
    """Run the demo into ``out`` and return it; every printed line goes through ``emit``."""
    from .weights import WeightsError

    out = Path(out)
    started = time.perf_counter()
    dataset = {"scenes": scenes, "seed": seed}
    runs = []
    for model in ("constant_velocity", "ground_truth"):
        result = evaluate(model, "synthetic", out=out / model, planning=planning, dataset_options=dataset,
                          overwrite=True)
        runs.append((model, result.summary))
    summary = runs[0][1]
    planning_record = summary["protocols"]["planning"]
    emit(f"vatools demo: synthetic benchmark, {scenes} scenes, {summary['dataset']['num_samples']} samples, "
         f"seed {seed}")
    emit(f"open-loop planning, protocol {planning_record['name']!r} (L2 {planning_record['reported_as']['L2']}, "
         f"collision {planning_record['reported_as']['Col']}, {planning_record['num_used']} samples used)")
    emit(render_table(build_table(runs, "planning"), "md"))
    if "pdms" in summary["metrics"]:
        pdms = summary["metrics"]["pdms"]
        emit(f"NAVSIM PDMS, protocol {pdms['protocol']['name']!r}, on the {pdms['n']} samples with 5 s of future; "
             "PDM-Closed reference re-implemented")
        emit(render_table(build_table(runs, "navsim"), "md"))
    _write_tables(out, runs)
    # the GT-reference row of the video-action consistency table: VO on the GT future video vs the GT trajectory
    ref = evaluate("ground_truth", "synthetic", split="test", mode="joint", out=out / "ground_truth_video",
                   dataset_options=dataset, video_quality=False, consistency_max_samples=consistency_samples,
                   overwrite=True)
    sim2, origin = ref.metrics["consistency_sim2"], ref.metrics["consistency_origin"]
    emit(f"video-action consistency, GT reference (VO {sim2['backend']} on {sim2['n']} test clips): "
         f"Sim(2) {sim2['value']:.3f} m, origin-anchored {origin['value']:.3f} m")
    _universe(out, dataset, consistency_samples, ref, emit)
    try:
        from .registry import open_dataset

        test = list(open_dataset("synthetic", split="test", **dataset))
        vq = video_quality_check(test, clips_per_set=video_clips)
        emit(f"video quality on {video_clips} vs {video_clips} GT test clips (8 frames, 2 Hz; few samples, so only "
             "the comparison is meaningful):")
        emit(f"  FID (fid_tf1_bilinear): GT vs GT {vq['fid'][0]:.1f}, GT vs blurred+noisy {vq['fid'][1]:.1f}")
        emit(f"  FVD (fvd_tfhub_8f):     GT vs GT {vq['fvd'][0]:.1f}, GT vs blurred+noisy {vq['fvd'][1]:.1f}")
    except WeightsError as exc:
        emit(f"FID/FVD skipped: {exc}")
    _write_index(out, runs)
    emit(f"run directories under {out}/, paper tables in {out / 'tables.md'}, reports in {out / 'index.html'} "
         f"({time.perf_counter() - started:.1f} s)")
    return out


def _universe(out: Path, dataset: dict, consistency_samples: int, gt_video, emit) -> None:
    """The shipped UNIVERSE checkpoints against constant velocity on the test split (they trained on train)."""
    runs = []
    try:
        for model, checkpoint, mode, folder in UNIVERSE_RUNS:
            r = evaluate(model, "synthetic", split="test", mode=mode, out=out / folder, checkpoint=checkpoint,
                         dataset_options=dataset, video_quality=False, consistency_max_samples=consistency_samples,
                         overwrite=True)
            runs.append((run_label(r.summary), r.summary))
    except ImportError as exc:
        emit(f"UNIVERSE skipped: {exc}")
        return
    emit(f"UNIVERSE (the shipped checkpoints, trained on the train split) on the "
         f"{runs[0][1]['dataset']['num_samples']} test samples:")
    planning = render_table(build_table(runs[:3], "planning"), "md")
    consistency = render_table(build_table([("GT video (reference)", gt_video.summary), runs[3]], "consistency"),
                               "md")
    efficiency = render_table(build_table([runs[1], runs[3]], "efficiency"), "md")
    emit(planning + "\n" + consistency + "\n" + efficiency.rstrip("\n"))
    atomic_write(out / "universe_tables.md", "## planning (test split)\n\n" + planning + "\n## consistency\n\n" +
                 consistency + "\n## efficiency\n\n" + efficiency)


def _write_index(out: Path, runs) -> None:
    """``index.html``: the comparison tables of the demo's runs (one group per token list) and their reports."""
    from .report import write_index
    from .results import read_run

    folders = [*(label for label, _ in runs), "ground_truth_video", *(run[3] for run in UNIVERSE_RUNS)]
    indexed = []
    for folder in folders:
        if (out / folder / "summary.json").is_file():
            summary = read_run(out / folder).summary
            indexed.append((run_label(summary), summary, folder))
    write_index(out, indexed, title="vatools demo")


def _write_tables(out: Path, runs) -> None:
    """``tables.md``: the paper layouts of the demo's runs."""
    parts = []
    for layout in ("planning", "navsim", "efficiency"):
        parts.append(f"## {layout}\n\n" + render_table(build_table(runs, layout), "md"))
    atomic_write(out / "tables.md", "\n".join(parts))


def degrade(frames: np.ndarray, seed: int = 0) -> np.ndarray:
    """Gaussian blur (sigma 2.5 px) plus noise (sigma 12 grey levels): a blurry, noisy generator."""
    rng = np.random.default_rng(seed)
    out = np.stack([cv2.GaussianBlur(f, (0, 0), 2.5) for f in frames]).astype(np.float32)
    return np.clip(out + rng.normal(0, 12, out.shape), 0, 255).astype(np.uint8)


def video_quality_check(samples, *, clips_per_set: int = 8, device: str = "auto", fid_features=None,
                        fvd_features=None) -> dict:
    """``{"fid": (GT vs GT, GT vs degraded), "fvd": (...)}`` on two disjoint sets of GT future clips.

    ``fid_features`` / ``fvd_features`` are extractor factories ``(protocol, device) -> extractor``
    (default: the standard networks).

    Raises:
        WeightsError: the FID/FVD weights are not imported.
    """
    import warnings

    from .errors import DatasetError
    from .features import fid_inception, i3d_tfhub
    from .metrics.frechet import frechet_distance
    from .video_stats import feature_statistics

    full = [s for s in samples if len(s.future_frames) >= 8][: 2 * clips_per_set]
    if len(full) < 2 * clips_per_set:
        raise DatasetError(f"need {2 * clips_per_set} samples with 8 future frames, have {len(full)}")
    clips = [np.stack([load_frame(f) for f in s.future_frames[:8]]) for s in full]
    groups = (clips[:clips_per_set], clips[clips_per_set:],
              [degrade(c, i) for i, c in enumerate(clips[:clips_per_set])])
    out = {}
    fid_extractor = (fid_features or fid_inception)(protocol="fid_tf1_bilinear", device=device)
    fvd_extractor = (fvd_features or i3d_tfhub)(protocol="fvd_tfhub_8f", device=device)
    for name, extractor, kind in (("fid", fid_extractor, "frames"), ("fvd", fvd_extractor, "clips")):
        stats = [feature_statistics([(str(i), lambda c=c: c) for i, c in enumerate(group)], extractor, kind=kind,
                                    frames=8, desc=name).stats for group in groups]
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", RuntimeWarning)  # few samples: n <= d, said in the demo output
            out[name] = (frechet_distance(stats[0], stats[1]), frechet_distance(stats[0], stats[2]))
    return out

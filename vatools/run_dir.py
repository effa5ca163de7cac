"""Writing a run directory: the finished-run guard, prediction shards of an unfinished run, and the final files.

Layout (see :mod:`vatools.results`): ``summary.json``, ``per_sample.parquet``, ``predictions.parquet``,
``config.json``, the families' files (``tables/pdms_navsim.csv``), ``tables/``, ``plots/``, ``report.html``,
and ``videos/<token>.mp4`` for videos a model returned as arrays. While ``evaluate`` runs, each prediction
batch is written to ``.partial/predictions-<first index>-<count>.parquet``; ``.partial/run.json`` holds the
run's fingerprint, and a rerun with the same fingerprint resumes from the shards.
"""

from __future__ import annotations

import json
import logging
import re
import shutil
from collections.abc import Mapping, Sequence
from pathlib import Path

import numpy as np

from .atomic import atomic_write, atomic_write_json
from .errors import OutputExistsError, PredictionsFileError
from .io import read_predictions, write_predictions
from .progress import progress
from .results import PREDICTIONS, SUMMARY, RunResult, write_run
from .schema import Prediction, Sample

log = logging.getLogger("vatools.runner")

PARTIAL = ".partial"


def json_options(options) -> dict | None:
    """Options as JSON-safe values (tuples become lists) for the run's records."""
    return None if options is None else json.loads(json.dumps(options, default=str))


def peak_rss_mb() -> float | None:
    """The process's peak resident memory so far (Linux/macOS ``getrusage``), in MB."""
    try:
        import resource
        import sys
        peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
        return peak / (1024 * 1024 if sys.platform == "darwin" else 1024)
    except (ImportError, OSError):
        return None


def check_out(out, overwrite: bool) -> Path | None:
    """The run directory ``out``, refusing a finished run there unless ``overwrite``.

    ``overwrite`` also drops an unfinished run's shards.
    """
    if out is None:
        return None
    out = Path(out)
    if (out / SUMMARY).exists() and not overwrite:
        raise OutputExistsError("a finished run is already there; pass overwrite=True (--overwrite) to replace it",
                                path=str(out))
    if overwrite and (out / PARTIAL).exists():
        shutil.rmtree(out / PARTIAL)
    return out


def partial_dir(out: Path | None, fingerprint: dict) -> Path | None:
    """The shard folder of an unfinished run; a folder left by a run with another configuration is refused."""
    if out is None:
        return None
    partial = out / PARTIAL
    stamp = partial / "run.json"
    if stamp.exists():
        if json.loads(stamp.read_text()) != fingerprint:
            raise OutputExistsError("an unfinished run with another configuration is there; pass overwrite=True "
                                    "(--overwrite) to start afresh", path=str(out))
        log.info("resuming the unfinished run in %s", out)
    else:
        atomic_write_json(stamp, fingerprint)
    return partial


def is_privileged(model) -> bool:
    """Whether ``model`` declares itself an oracle that sees the ground truth (``privileged = True``)."""
    from .registry import PrivilegedModel

    return isinstance(model, PrivilegedModel) and model.privileged is True


def predict_all(model, samples: Sequence[Sample], *, mode: str = "trajectory", batch_size: int = 64,
                shard_dir: Path | None = None) -> dict:
    """``{token: Prediction}`` for every sample, in batches, checking the model answers every token.

    The model gets each sample's :class:`~vatools.schema.ModelInput` (the past only); a privileged oracle
    (:func:`is_privileged`) gets the samples. With ``shard_dir``, each batch is written there as it completes
    (``predictions-<first index>.parquet``) and batches already there are read back instead of predicted: an
    interrupted run resumes.
    """
    privileged = is_privileged(model)
    out: dict[str, Prediction] = {}
    batches = range(0, len(samples), batch_size)
    for i in progress(batches, desc=f"predict {getattr(model, 'name', '')}", unit="batch"):
        batch = samples[i:i + batch_size]
        shard = None if shard_dir is None else shard_dir / f"predictions-{i:08d}-{len(batch):05d}.parquet"
        if shard is not None and shard.exists():
            done = read_predictions(shard)
            if list(done) != [s.token for s in batch]:
                raise PredictionsFileError("the shard does not hold this batch's tokens; remove the partial run "
                                           "or pass overwrite", path=str(shard))
            out.update(done)
            continue
        preds = model.predict(batch if privileged else [s.model_input() for s in batch], mode=mode)
        if len(preds) != len(batch):
            raise PredictionsFileError(f"model {model.name!r} returned {len(preds)} predictions for {len(batch)} "
                                       "samples")
        for s, p in zip(batch, preds, strict=True):
            if p.token != s.token:
                raise PredictionsFileError(f"model {model.name!r} returned token {p.token!r} for this sample",
                                           token=s.token)
            out[p.token] = p
        if shard is not None:
            write_predictions(shard, videos_to_files({p.token: p for p in preds}, shard_dir.parent, batch))
    return out


def videos_to_files(predictions: Mapping[str, Prediction], out: Path, samples=()) -> dict:
    """Predictions whose video is an array, with it written to ``videos/<token>.mp4``.

    The interchange file holds paths, not pixels (scoring in ``evaluate`` uses the arrays, ``score`` of the
    file the MP4s); the other predictions are returned unchanged.
    """
    import cv2

    dt = {s.token: s.frame_dt_s for s in samples}
    result = {}
    for token, p in predictions.items():
        if isinstance(p.video, np.ndarray):
            path = out / "videos" / (re.sub(r"[^A-Za-z0-9_.-]", "_", token) + ".mp4")
            if path.exists():   # written with its prediction shard
                result[token] = Prediction(p.token, p.trajectory, p.dt_s, video=str(path), mode=p.mode, meta=p.meta)
                continue
            path.parent.mkdir(parents=True, exist_ok=True)
            tmp = path.with_name(path.stem + ".tmp.mp4")
            T, H, W, _ = p.video.shape
            writer = cv2.VideoWriter(str(tmp), cv2.VideoWriter_fourcc(*"mp4v"), 1.0 / dt.get(token, 0.5), (W, H))
            for frame in p.video:
                writer.write(np.ascontiguousarray(frame[..., ::-1]))
            writer.release()
            tmp.replace(path)
            p = Prediction(p.token, p.trajectory, p.dt_s, video=str(path), mode=p.mode, meta=p.meta)
        result[token] = p
    return result


def finish(summary: dict, rows: list, predictions: Mapping[str, Prediction], out: Path | None, *,
           files: Mapping[str, str] = (), samples: Sequence[Sample] = ()) -> RunResult:
    """The run's result; with ``out``, its directory.

    Writes the predictions, the families' files, the run files and the report, then removes the unfinished
    run's shards.
    """
    result = RunResult(summary, rows)
    if out is None:
        return result
    out.mkdir(parents=True, exist_ok=True)
    write_predictions(out / PREDICTIONS, videos_to_files(predictions, out, samples))
    for rel, text in dict(files).items():
        atomic_write(out / rel, text)
    write_run(out, result)
    try:
        from .report import write_report
        write_report(out, result, {s.token: s for s in samples}, predictions)
    except ImportError as exc:  # matplotlib (the plot extra) absent: the run itself is complete
        log.warning("report.html skipped: %s", exc)
    if (out / PARTIAL).exists():
        shutil.rmtree(out / PARTIAL)
    return result

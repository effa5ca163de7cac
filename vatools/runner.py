"""Run a model on a dataset and score it (``evaluate``), or score a predictions file (``score``).

The adapters from samples to the metrics' array inputs live in :mod:`vatools.scoring`. Both entry points
return a :class:`~vatools.results.RunResult` and, with ``out``, write the run
directory described in :mod:`vatools.results`.
"""

from __future__ import annotations

import json
import logging
import os
import shutil
import time
from pathlib import Path
from typing import Any, Mapping, Sequence

import numpy as np

from . import registry
from .atomic import atomic_write, atomic_write_json
from .errors import PredictionsFileError
from .io import read_predictions, write_predictions
from .results import PREDICTIONS, SUMMARY, RunResult, new_summary, token_list_sha256, write_run
from .schema import Prediction, Sample
from .scoring import (_progress, consistency_records, consistency_shard, consistency_subset, pdms_records,
                      pdms_shard, planning_conventions, planning_records, planning_shard, score_video_quality)

log = logging.getLogger("vatools.runner")


def resolve_dataset(dataset, *, split=None, root=None, **options):
    """A loader object from a registered name (or the object itself)."""
    if isinstance(dataset, str):
        kw = dict(options)
        if split is not None:
            kw["split"] = split
        if root is not None:
            kw["root"] = root
        return registry.open_dataset(dataset, **kw)
    return dataset


def resolve_model(model, **options):
    if isinstance(model, str):
        return registry.create_model(model, **options)
    return model


def _dataset_info(loader, tokens: Sequence[str]) -> dict:
    return {"name": getattr(loader, "name", type(loader).__name__), "split": getattr(loader, "split", None),
            "root": None if getattr(loader, "root", None) is None else str(loader.root),
            "num_samples": len(tokens), "token_list_sha256": token_list_sha256(tokens)}


def _model_info(model, checkpoint=None) -> dict:
    info = {"name": getattr(model, "name", type(model).__name__), "distribution": None, "version": None,
            "checkpoint": None if checkpoint is None else str(checkpoint), "checkpoint_sha256": None}
    for row in registry.models.info():
        if row.name == info["name"]:
            info["distribution"], info["version"] = row.distribution, row.version
    if getattr(model, "label", None):
        info["label"] = model.label
    if getattr(model, "checkpoint_sha256", None):
        info["checkpoint"] = getattr(model, "checkpoint", info["checkpoint"])
        info["checkpoint_sha256"] = model.checkpoint_sha256
    elif checkpoint is not None and os.path.isfile(checkpoint):
        from .results import file_sha256

        info["checkpoint_sha256"] = file_sha256(checkpoint)
    return info


PARTIAL = ".partial"


def predict_all(model, samples: Sequence[Sample], *, mode: str = "trajectory", batch_size: int = 64,
                shard_dir: Path | None = None) -> dict:
    """``{token: Prediction}`` for every sample, in batches, checking the model answers every token.

    With ``shard_dir``, each batch is written there as it completes (``predictions-<first index>.parquet``)
    and batches already there are read back instead of predicted: an interrupted run resumes.
    """
    out: dict[str, Prediction] = {}
    batches = range(0, len(samples), batch_size)
    for i in _progress(batches, desc=f"predict {getattr(model, 'name', '')}", unit="batch"):
        batch = samples[i:i + batch_size]
        shard = None if shard_dir is None else shard_dir / f"predictions-{i:08d}-{len(batch):05d}.parquet"
        if shard is not None and shard.exists():
            done = read_predictions(shard)
            if list(done) != [s.token for s in batch]:
                raise PredictionsFileError("the shard does not hold this batch's tokens; remove the partial run "
                                           "or pass overwrite", path=str(shard))
            out.update(done)
            continue
        preds = model.predict(batch, mode=mode)
        if len(preds) != len(batch):
            raise ValueError(f"model {model.name!r} returned {len(preds)} predictions for {len(batch)} samples")
        for s, p in zip(batch, preds):
            if p.token != s.token:
                raise ValueError(f"model {model.name!r} returned token {p.token!r} for sample {s.token!r}")
            out[p.token] = p
        if shard is not None:
            write_predictions(shard, _videos_to_files({p.token: p for p in preds}, shard_dir.parent, batch))
    return out


def _check_out(out, overwrite: bool) -> Path | None:
    if out is None:
        return None
    out = Path(out)
    if (out / SUMMARY).exists() and not overwrite:
        raise FileExistsError(f"{out}: a finished run is already there; pass overwrite=True (--overwrite) to replace it")
    if overwrite and (out / PARTIAL).exists():
        shutil.rmtree(out / PARTIAL)
    return out


def _partial_dir(out: Path | None, fingerprint: dict) -> Path | None:
    """The shard folder of an unfinished run; a folder left by a run with another configuration is refused."""
    if out is None:
        return None
    partial = out / PARTIAL
    stamp = partial / "run.json"
    if stamp.exists():
        if json.loads(stamp.read_text()) != fingerprint:
            raise FileExistsError(f"{out}: an unfinished run with another configuration is there; pass "
                                  "overwrite=True (--overwrite) to start afresh")
        log.info("resuming the unfinished run in %s", out)
    else:
        atomic_write_json(stamp, fingerprint)
    return partial


def _finish(summary, metrics, rows, predictions, out, pdms_results=(), samples=()) -> RunResult:
    summary["metrics"].update(metrics)
    result = RunResult(summary, rows)
    if out is not None:
        out.mkdir(parents=True, exist_ok=True)
        write_predictions(out / PREDICTIONS, _videos_to_files(predictions, out, samples))
        if pdms_results:
            from vatools.metrics.pdms_csv import navsim_csv
            atomic_write(out / "tables" / "pdms_navsim.csv", navsim_csv(pdms_results))
        write_run(out, result)
        try:
            from .report import write_report
            write_report(out, result, {s.token: s for s in samples}, predictions)
        except ImportError as exc:  # matplotlib (the plot extra) absent: the run itself is complete
            log.warning("report.html skipped: %s", exc)
        if (out / PARTIAL).exists():
            shutil.rmtree(out / PARTIAL)
    return result


def _videos_to_files(predictions: Mapping[str, Prediction], out: Path, samples=()) -> dict:
    """Predictions whose video is an array get it written to ``videos/<token>.mp4`` (the interchange file holds
    paths, not pixels; scoring in ``evaluate`` uses the arrays, ``score`` of the file the MP4s); the others are
    returned unchanged."""
    import re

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


def _trajectory_only(predictions: Mapping[str, Prediction], tokens) -> dict:
    return {t: Prediction(t, predictions[t].trajectory, predictions[t].dt_s) for t in tokens
            if predictions[t].trajectory is not None}


def _score_shard(job: dict) -> dict:
    """Planning and PDMS of one shard of tokens (runs on an executor worker)."""
    loader, predictions = job["loader"], job["predictions"]
    samples = job.get("samples") or list(loader.iter_samples(job["tokens"]))
    out = {"planning": planning_shard(samples, predictions, job["conventions"])}
    if job["pdms"] is not None:
        out["pdms"] = pdms_shard(loader, samples, predictions, protocol=job["pdms"])
    return out


def score_sharded(loader, samples: Sequence[Sample], predictions: Mapping[str, Prediction], conventions, *,
                  pdms: str | None, executor="serial", workers: int | None = None, address: str | None = None):
    """Planning (and PDMS) records of ``samples``, computed in shards on ``executor`` and merged.

    Returns ``(metrics, rows, planning protocol, pdms records or None)``; the numbers do not depend on the
    executor or the number of shards.
    """
    from .executors import get_executor, split_evenly

    missing = [s.token for s in samples if predictions[s.token].trajectory is None]
    if missing and len(missing) < len(samples):
        raise PredictionsFileError("some predictions have a trajectory and others not", token=missing[0],
                                   column="trajectory")
    if missing:  # a video-only run: no planning or PDMS, only the per-token rows
        c = conventions[0]
        protocol = {"name": c.name, "version": c.version, "conventions": c.to_dict(), "num_samples": len(samples),
                    "num_used": 0, "skipped": "the model returned no trajectories (video mode)"}
        skipped = ({}, {}, {"pdms": "the model returned no trajectories (video mode)"}, [])
        return {}, [{"token": s.token, "scene": s.scene} for s in samples], protocol, (skipped if pdms else None)
    ex = get_executor(executor, workers=workers, address=address)
    try:
        if ex.name == "serial":
            jobs = [{"loader": loader, "samples": list(samples), "predictions": predictions,
                     "conventions": conventions, "pdms": pdms}]
        else:
            tokens = [s.token for s in samples]
            jobs = [{"loader": loader, "tokens": part, "predictions": _trajectory_only(predictions, part),
                     "conventions": conventions, "pdms": pdms}
                    for part in split_evenly(tokens, 2 * ex.workers)]
        shards = ex.map(_score_shard, jobs)
    finally:
        ex.close()
    metrics, protocol = planning_records([sh["planning"] for sh in shards], conventions)
    rows = [r for sh in shards for r in sh["planning"]["rows"]]
    p_records = pdms_records([sh["pdms"] for sh in shards], protocol=pdms) if pdms is not None else None
    return metrics, rows, protocol, p_records


def evaluate(model: Any, dataset: Any = "synthetic", *, out=None, split=None, root=None, mode: str = "trajectory",
             batch_size: int = 64, planning: Sequence[str] | str = "vatools", checkpoint=None, tokens=None,
             vo_backend: str = "opencv", consistency: bool = True, consistency_max_samples: int | None = None,
             device: str = "auto", video_quality: bool = True, video_max_samples: int | None = None,
             pdms: str | None = "navsim_v1.1", executor="serial", workers: int | None = None,
             address: str | None = None, model_options: dict | None = None, dataset_options: dict | None = None,
             overwrite: bool = False) -> RunResult:
    """Run ``model`` (a name or an object) on ``dataset`` (a name or a loader) and score it.

    ``planning`` names the planning preset(s): the first is the headline protocol, the others are reported
    beside it as ``<preset>/L2@1s`` …; ``"all"`` scores every preset. ``pdms`` names the PDMS protocol
    (None skips it); it runs where the dataset supplies PDMS scenes. ``consistency`` and ``video_quality``
    run on models that return video. Planning, PDMS and consistency run in shards on ``executor`` (``serial``,
    ``local``, ``ray``; same numbers on each). With ``out``, predictions are written batch by batch and an
    interrupted run resumes from them; a finished run is replaced only with ``overwrite``.
    """
    out = _check_out(out, overwrite)
    model_options = dict(model_options or {})
    if checkpoint is not None:
        model_options["checkpoint"] = checkpoint
    model = resolve_model(model, **model_options)
    loader = resolve_dataset(dataset, split=split, root=root, **(dataset_options or {}))
    tokens = list(tokens) if tokens is not None else loader.tokens()
    samples = list(loader.iter_samples(tokens))
    tokens = [s.token for s in samples]
    if not samples:
        raise ValueError(f"dataset {getattr(loader, 'name', loader)!r} has no samples to evaluate")
    model_info, dataset_info = _model_info(model, checkpoint), _dataset_info(loader, tokens)
    dataset_info["options"] = _json_options(dataset_options)
    shard_dir = _partial_dir(out, {"model": model_info, "dataset": dataset_info, "mode": mode,
                                   "batch_size": batch_size, "model_options": _json_options(model_options)})
    resumed = len(list(shard_dir.glob("predictions-*.parquet"))) if shard_dir is not None else 0
    started = time.perf_counter()
    predictions = predict_all(model, samples, mode=mode, batch_size=batch_size, shard_dir=shard_dir)
    predict_s = time.perf_counter() - started
    conv, extra = _planning(planning, loader)
    metrics, rows, protocol, p_records = score_sharded(loader, samples, predictions, [conv, *extra], pdms=pdms,
                                                       executor=executor, workers=workers, address=address)
    summary = new_summary(model=model_info, dataset=dataset_info, protocols={"planning": protocol},
                          config={"command": "evaluate", "mode": mode, "batch_size": batch_size,
                                  "planning": [c.name for c in (conv, *extra)], "vo_backend": vo_backend,
                                  "dataset_options": _json_options(dataset_options), "pdms": pdms,
                                  "executor": getattr(executor, "name", executor),
                                  "consistency_max_samples": consistency_max_samples})
    summary["timing"] = {"predict_s": predict_s, "predict_ms_per_sample": 1000 * predict_s / len(samples),
                         "resumed_batches": resumed, "peak_rss_mb": _peak_rss_mb()}
    pdms_results = _add_pdms(summary, metrics, rows, p_records, pdms)
    if consistency:
        _add_consistency(summary, metrics, rows, samples, predictions, vo_backend, consistency_max_samples,
                         executor=executor, workers=workers, address=address)
    else:
        summary["skipped"]["consistency"] = "consistency not requested"
    if not video_quality:
        summary["skipped"].update({"fid": "video quality not requested", "fvd": "video quality not requested"})
    elif any(p.video is not None for p in predictions.values()):
        v_metrics, _, v_skipped = score_video_quality(samples, predictions, device=device,
                                                      max_samples=video_max_samples)
        metrics.update(v_metrics)
        summary["skipped"].update(v_skipped)
    _record_failures(summary, loader)
    return _finish(summary, metrics, rows, predictions, out, pdms_results, samples)


def _peak_rss_mb() -> float | None:
    """The process's peak resident memory so far (Linux/macOS ``getrusage``), in MB."""
    try:
        import resource
        import sys
        peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
        return peak / (1024 * 1024 if sys.platform == "darwin" else 1024)
    except (ImportError, OSError):
        return None


def _json_options(options) -> dict | None:
    """Options as JSON-safe values (tuples become lists) for the run's records."""
    return None if options is None else json.loads(json.dumps(options, default=str))


def score(predictions: Any, dataset: Any = "synthetic", *, out=None, split=None, root=None,
          planning: Sequence[str] | str = "vatools", allow_missing: bool = False,
          pdms: str | None = "navsim_v1.1", executor="serial", workers: int | None = None,
          address: str | None = None, dataset_options: dict | None = None, overwrite: bool = False) -> RunResult:
    """Score a predictions file (or a ``{token: Prediction}`` mapping) against ``dataset``."""
    out = _check_out(out, overwrite)
    loader = resolve_dataset(dataset, split=split, root=root, **(dataset_options or {}))
    expected = loader.tokens()
    source = None
    if isinstance(predictions, (str, os.PathLike)):
        source = str(predictions)
        predictions = read_predictions(predictions, expected_tokens=expected)
    else:
        unknown = sorted(set(predictions) - set(expected))
        if unknown:
            raise PredictionsFileError(f"{len(unknown)} unknown token(s), e.g. {unknown[0]!r}", token=unknown[0])
    missing = [t for t in expected if t not in predictions]
    if missing and not allow_missing:
        raise PredictionsFileError(f"{len(missing)} of {len(expected)} dataset tokens have no prediction "
                                   f"(first: {missing[0]!r}); pass allow_missing=True (--allow-missing) to score "
                                   "the rest and report them", path=source)
    tokens = [t for t in expected if t in predictions]
    samples = list(loader.iter_samples(tokens))
    conv, extra = _planning(planning, loader)
    metrics, rows, protocol, p_records = score_sharded(loader, samples, predictions, [conv, *extra], pdms=pdms,
                                                       executor=executor, workers=workers, address=address)
    dataset_info = _dataset_info(loader, [s.token for s in samples])
    dataset_info["options"] = _json_options(dataset_options)
    summary = new_summary(model={"name": "predictions", "distribution": None, "version": None,
                                 "checkpoint": source, "checkpoint_sha256": None},
                          dataset=dataset_info, protocols={"planning": protocol},
                          config={"command": "score", "predictions": source, "allow_missing": allow_missing,
                                  "dataset_options": _json_options(dataset_options), "pdms": pdms,
                                  "executor": getattr(executor, "name", executor),
                                  "planning": [c.name for c in (conv, *extra)]})
    if missing:
        summary["missing_predictions"] = {"count": len(missing), "tokens": missing}
    pdms_results = _add_pdms(summary, metrics, rows, p_records, pdms)
    _record_failures(summary, loader)
    return _finish(summary, metrics, rows, predictions, out, pdms_results, samples)


def _planning(planning, loader):
    """Primary and extra planning conventions from preset names (``"all"`` = every preset, primary first)."""
    from vatools.metrics.planning import PRESETS

    names = [planning] if isinstance(planning, str) else list(planning)
    if names == ["all"]:
        names = list(PRESETS)
    convs = [planning_conventions(n, loader) for n in names]
    return convs[0], convs[1:]


def _add_pdms(summary, metrics, rows, records, protocol) -> list:
    if protocol is None:
        summary["skipped"]["pdms"] = "PDMS not requested"
        return []
    p_metrics, p_rows, skipped, results = records
    metrics.update(p_metrics)
    summary["skipped"].update(skipped)
    if p_metrics:
        summary["protocols"]["pdms"] = {"name": protocol, "reference": "PDM-Closed (vatools re-implementation)",
                                        "csv": "tables/pdms_navsim.csv"}
    for row in rows:
        row.update(p_rows.get(row["token"], {}))
    return results


def _consistency_job(job: dict) -> dict:
    return consistency_shard(job["samples"], job["predictions"], job["backend"])


def _add_consistency(summary, metrics, rows, samples, predictions, backend, max_samples, executor="serial",
                     workers=None, address=None) -> None:
    """Consistency of the clips a model generated, in shards of clips on ``executor`` (VO is the costly part)."""
    from .executors import get_executor, split_evenly

    todo = consistency_subset(samples, predictions, max_samples)
    if not todo:
        summary["skipped"]["consistency"] = "the model returned no video with a trajectory (use --mode joint)"
        return
    ex = get_executor(executor, workers=workers, address=address)
    try:
        parts = [todo] if ex.name == "serial" else split_evenly(todo, 2 * ex.workers)
        shards = ex.map(_consistency_job, [{"samples": part, "predictions": {s.token: predictions[s.token]
                                                                               for s in part}, "backend": backend}
                                           for part in parts])
    finally:
        ex.close()
    c_metrics, c_rows = consistency_records(shards, len(todo))
    metrics.update(c_metrics)
    summary["protocols"]["consistency"] = {"name": "consistency_sim2", "also": ["consistency_origin"],
                                           "backend": backend, "ground_plane": "camera track, current frame"}
    for row in rows:
        row.update(c_rows.get(row["token"], {}))


def _record_failures(summary: dict, loader) -> None:
    failures = getattr(loader, "failures", [])
    if failures:
        summary["load_failures"] = {"count": len(failures),
                                    "items": [{"token": f.token, "path": f.path, "reason": f.reason} for f in failures]}

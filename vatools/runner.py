"""Run a model on a dataset and score it (``evaluate``), or score a predictions file (``score``).

The runner is the only place that adapts :class:`~vatools.schema.Sample` objects to the metrics' array
inputs. Both entry points return a :class:`~vatools.results.RunResult` and, with ``out``, write the run
directory described in :mod:`vatools.results`.
"""

from __future__ import annotations

import logging
import os
import sys
from pathlib import Path
from typing import Any, Mapping, Sequence

import numpy as np
from tqdm import tqdm

from . import registry
from .errors import PredictionsFileError
from .io import read_predictions, write_predictions
from .results import (PREDICTIONS, SUMMARY, RunResult, metric_entry, new_summary, token_list_sha256, write_run)
from .schema import Prediction, Sample

log = logging.getLogger("vatools.runner")

L2_PROTOCOL = "l2_per_step"


def _progress(iterable, **kw):
    return tqdm(iterable, disable=not sys.stderr.isatty(), file=sys.stderr, **kw)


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
    if checkpoint is not None and os.path.isfile(checkpoint):
        from .results import file_sha256

        info["checkpoint_sha256"] = file_sha256(checkpoint)
    return info


def predict_all(model, samples: Sequence[Sample], *, mode: str = "trajectory", batch_size: int = 64) -> dict:
    """``{token: Prediction}`` for every sample, in batches, checking the model answers every token."""
    out: dict[str, Prediction] = {}
    batches = range(0, len(samples), batch_size)
    for i in _progress(batches, desc=f"predict {getattr(model, 'name', '')}", unit="batch"):
        batch = samples[i:i + batch_size]
        preds = model.predict(batch, mode=mode)
        if len(preds) != len(batch):
            raise ValueError(f"model {model.name!r} returned {len(preds)} predictions for {len(batch)} samples")
        for s, p in zip(batch, preds):
            if p.token != s.token:
                raise ValueError(f"model {model.name!r} returned token {p.token!r} for sample {s.token!r}")
            out[p.token] = p
    return out


def _stack(samples: Sequence[Sample], predictions: Mapping[str, Prediction], horizon: int):
    """Ego-frame arrays for the metrics: pred/gt ``(N, T, 3)`` and validity ``(N, T)``."""
    pred = np.zeros((len(samples), horizon, 3))
    gt = np.zeros((len(samples), horizon, 3))
    valid = np.zeros((len(samples), horizon), bool)
    for i, s in enumerate(samples):
        p = predictions[s.token]
        if p.trajectory is None:
            raise PredictionsFileError("no trajectory", token=s.token, column="trajectory")
        if abs(p.dt_s - s.trajectory_dt_s) > 1e-9:
            raise PredictionsFileError(f"dt_s {p.dt_s} differs from the dataset's {s.trajectory_dt_s}",
                                       token=s.token, column="dt_s")
        if len(p.trajectory) < horizon:
            raise PredictionsFileError(f"{len(p.trajectory)} steps, the protocol scores {horizon}",
                                       token=s.token, column="trajectory")
        pred[i] = p.trajectory[:horizon]
        gt[i] = s.trajectory[:horizon]
        valid[i] = s.trajectory_valid[:horizon]
    return pred, gt, valid


def score_samples(samples: Sequence[Sample], predictions: Mapping[str, Prediction], *,
                  horizon: int | None = None) -> tuple[dict, list[dict]]:
    """Metric records and per-sample rows for trajectories (the planning metrics)."""
    from vatools.metrics.planning import L2Accumulator

    horizon = horizon or min(s.horizon for s in samples)
    dt = samples[0].trajectory_dt_s
    pred, gt, valid = _stack(samples, predictions, horizon)
    acc = L2Accumulator(horizon)
    per_step = acc.update(pred[..., :2], gt[..., :2], valid)
    means = acc.compute()
    metrics = {}
    seconds = [k for k in range(1, horizon + 1) if abs((k * dt) % 1.0) < 1e-9]
    for k in seconds:
        t = int(round(k * dt))
        metrics[f"l2_at_{t}s"] = metric_entry(means[k - 1], unit="m", higher_is_better=False,
                                              n=int(acc.count[k - 1]), protocol=L2_PROTOCOL)
    if seconds:
        metrics["l2_avg"] = metric_entry(float(np.nanmean(means[[k - 1 for k in seconds]])), unit="m",
                                         higher_is_better=False, n=int(acc.count[seconds[-1] - 1]),
                                         protocol=L2_PROTOCOL, over=[f"l2_at_{int(round(k * dt))}s" for k in seconds])
    rows = []
    for i, s in enumerate(samples):
        row = {"token": s.token, "scene": s.scene, "command": s.command,
               "scenario": s.meta.get("scenario"), "valid_steps": int(valid[i].sum())}
        for k in range(horizon):
            row[f"l2_{(k + 1) * dt:g}s"] = float(per_step[i, k])
        rows.append(row)
    return metrics, rows


def _check_out(out, overwrite: bool) -> Path | None:
    if out is None:
        return None
    out = Path(out)
    if (out / SUMMARY).exists() and not overwrite:
        raise FileExistsError(f"{out}: a finished run is already there; pass overwrite=True (--overwrite) to replace it")
    return out


def _finish(summary, metrics, rows, predictions, out) -> RunResult:
    summary["metrics"].update(metrics)
    result = RunResult(summary, rows)
    if out is not None:
        out.mkdir(parents=True, exist_ok=True)
        write_predictions(out / PREDICTIONS, predictions)
        write_run(out, result)
    return result


def evaluate(model: Any, dataset: Any = "synthetic", *, out=None, split=None, root=None, mode: str = "trajectory",
             batch_size: int = 64, horizon: int | None = None, checkpoint=None, tokens=None,
             model_options: dict | None = None, dataset_options: dict | None = None,
             overwrite: bool = False) -> RunResult:
    """Run ``model`` (a name or an object) on ``dataset`` (a name or a loader) and score it."""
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
    predictions = predict_all(model, samples, mode=mode, batch_size=batch_size)
    metrics, rows = score_samples(samples, predictions, horizon=horizon)
    summary = new_summary(model=_model_info(model, checkpoint), dataset=_dataset_info(loader, tokens),
                          protocols={"planning": {"name": L2_PROTOCOL, "version": 1}},
                          config={"command": "evaluate", "mode": mode, "batch_size": batch_size, "horizon": horizon})
    _record_failures(summary, loader)
    return _finish(summary, metrics, rows, predictions, out)


def score(predictions: Any, dataset: Any = "synthetic", *, out=None, split=None, root=None,
          horizon: int | None = None, allow_missing: bool = False, dataset_options: dict | None = None,
          overwrite: bool = False) -> RunResult:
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
    metrics, rows = score_samples(samples, predictions, horizon=horizon)
    summary = new_summary(model={"name": "predictions", "distribution": None, "version": None,
                                 "checkpoint": source, "checkpoint_sha256": None},
                          dataset=_dataset_info(loader, [s.token for s in samples]),
                          protocols={"planning": {"name": L2_PROTOCOL, "version": 1}},
                          config={"command": "score", "predictions": source, "horizon": horizon,
                                  "allow_missing": allow_missing})
    if missing:
        summary["missing_predictions"] = {"count": len(missing), "tokens": missing}
    _record_failures(summary, loader)
    return _finish(summary, metrics, rows, predictions, out)


def _record_failures(summary: dict, loader) -> None:
    failures = getattr(loader, "failures", [])
    if failures:
        summary["load_failures"] = {"count": len(failures),
                                    "items": [{"token": f.token, "path": f.path, "reason": f.reason} for f in failures]}

"""Run a model on a dataset and score it (``evaluate``), or score a predictions file (``score``).

The adapters from samples to the metrics' array inputs live in :mod:`vatools.scoring`. Both entry points
return a :class:`~vatools.results.RunResult` and, with ``out``, write the run
directory described in :mod:`vatools.results`.
"""

from __future__ import annotations

import logging
import os
from pathlib import Path
from typing import Any, Sequence

from . import registry
from .errors import PredictionsFileError
from .io import read_predictions, write_predictions
from .results import PREDICTIONS, SUMMARY, RunResult, new_summary, token_list_sha256, write_run
from .schema import Prediction, Sample
from .scoring import (_progress, planning_conventions, score_consistency, score_pdms, score_samples,
                      score_video_quality)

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


def _check_out(out, overwrite: bool) -> Path | None:
    if out is None:
        return None
    out = Path(out)
    if (out / SUMMARY).exists() and not overwrite:
        raise FileExistsError(f"{out}: a finished run is already there; pass overwrite=True (--overwrite) to replace it")
    return out


def _finish(summary, metrics, rows, predictions, out, pdms_results=()) -> RunResult:
    summary["metrics"].update(metrics)
    result = RunResult(summary, rows)
    if out is not None:
        out.mkdir(parents=True, exist_ok=True)
        write_predictions(out / PREDICTIONS, predictions)
        if pdms_results:
            from vatools.metrics.pdms_csv import write_navsim_csv
            (out / "tables").mkdir(exist_ok=True)
            write_navsim_csv(pdms_results, out / "tables" / "pdms_navsim.csv")
        write_run(out, result)
    return result


def _add_pdms(summary, metrics, rows, loader, samples, predictions, protocol) -> list:
    if protocol is None:
        summary["skipped"]["pdms"] = "PDMS not requested"
        return []
    p_metrics, p_rows, skipped, results = score_pdms(loader, samples, predictions, protocol=protocol)
    metrics.update(p_metrics)
    summary["skipped"].update(skipped)
    if p_metrics:
        summary["protocols"]["pdms"] = {"name": protocol, "reference": "PDM-Closed (vatools re-implementation)",
                                        "csv": "tables/pdms_navsim.csv"}
    for row in rows:
        row.update(p_rows.get(row["token"], {}))
    return results


def evaluate(model: Any, dataset: Any = "synthetic", *, out=None, split=None, root=None, mode: str = "trajectory",
             batch_size: int = 64, planning: Sequence[str] | str = "vatools", checkpoint=None, tokens=None,
             vo_backend: str = "opencv", consistency_max_samples: int | None = None, device: str = "auto",
             video_quality: bool = True, video_max_samples: int | None = None, pdms: str | None = "navsim_v1.1",
             model_options: dict | None = None, dataset_options: dict | None = None,
             overwrite: bool = False) -> RunResult:
    """Run ``model`` (a name or an object) on ``dataset`` (a name or a loader) and score it.

    ``planning`` names the planning preset(s): the first is the headline protocol, the others are reported
    beside it as ``<preset>/L2@1s`` …; ``"all"`` scores every preset. ``pdms`` names the PDMS protocol
    (None skips it); it runs where the dataset supplies PDMS scenes.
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
    predictions = predict_all(model, samples, mode=mode, batch_size=batch_size)
    conv, extra = _planning(planning, loader)
    metrics, rows, protocol = score_samples(samples, predictions, conventions=conv, extra_conventions=extra)
    summary = new_summary(model=_model_info(model, checkpoint), dataset=_dataset_info(loader, tokens),
                          protocols={"planning": protocol},
                          config={"command": "evaluate", "mode": mode, "batch_size": batch_size,
                                  "planning": [c.name for c in (conv, *extra)], "vo_backend": vo_backend,
                                  "dataset_options": dataset_options, "pdms": pdms,
                                  "consistency_max_samples": consistency_max_samples})
    pdms_results = _add_pdms(summary, metrics, rows, loader, samples, predictions, pdms)
    _add_consistency(summary, metrics, rows, samples, predictions, vo_backend, consistency_max_samples)
    if not video_quality:
        summary["skipped"].update({"fid": "video quality not requested", "fvd": "video quality not requested"})
    elif any(p.video is not None for p in predictions.values()):
        v_metrics, _, v_skipped = score_video_quality(samples, predictions, device=device,
                                                      max_samples=video_max_samples)
        metrics.update(v_metrics)
        summary["skipped"].update(v_skipped)
    _record_failures(summary, loader)
    return _finish(summary, metrics, rows, predictions, out, pdms_results)


def score(predictions: Any, dataset: Any = "synthetic", *, out=None, split=None, root=None,
          planning: Sequence[str] | str = "vatools", allow_missing: bool = False,
          pdms: str | None = "navsim_v1.1", dataset_options: dict | None = None,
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
    conv, extra = _planning(planning, loader)
    metrics, rows, protocol = score_samples(samples, predictions, conventions=conv, extra_conventions=extra)
    summary = new_summary(model={"name": "predictions", "distribution": None, "version": None,
                                 "checkpoint": source, "checkpoint_sha256": None},
                          dataset=_dataset_info(loader, [s.token for s in samples]),
                          protocols={"planning": protocol},
                          config={"command": "score", "predictions": source, "allow_missing": allow_missing,
                                  "dataset_options": dataset_options, "pdms": pdms,
                                  "planning": [c.name for c in (conv, *extra)]})
    if missing:
        summary["missing_predictions"] = {"count": len(missing), "tokens": missing}
    pdms_results = _add_pdms(summary, metrics, rows, loader, samples, predictions, pdms)
    _record_failures(summary, loader)
    return _finish(summary, metrics, rows, predictions, out, pdms_results)


def _planning(planning, loader):
    """Primary and extra planning conventions from preset names (``"all"`` = every preset, primary first)."""
    from vatools.metrics.planning import PRESETS

    names = [planning] if isinstance(planning, str) else list(planning)
    if names == ["all"]:
        names = list(PRESETS)
    convs = [planning_conventions(n, loader) for n in names]
    return convs[0], convs[1:]


def _add_consistency(summary, metrics, rows, samples, predictions, backend, max_samples) -> None:
    c_metrics, c_rows, skipped = score_consistency(samples, predictions, backend=backend, max_samples=max_samples)
    metrics.update(c_metrics)
    summary["skipped"].update(skipped)
    if c_metrics:
        summary["protocols"]["consistency"] = {"name": "consistency_sim2", "also": ["consistency_origin"],
                                               "backend": backend, "ground_plane": "camera track, current frame"}
    for row in rows:
        row.update(c_rows.get(row["token"], {}))


def _record_failures(summary: dict, loader) -> None:
    failures = getattr(loader, "failures", [])
    if failures:
        summary["load_failures"] = {"count": len(failures),
                                    "items": [{"token": f.token, "path": f.path, "reason": f.reason} for f in failures]}

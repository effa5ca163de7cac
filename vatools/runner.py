"""Run a model on a dataset and score it (``evaluate``), or score a predictions file (``score``).

Both share everything after prediction (:func:`score_predictions`): every requested metric family
(:mod:`vatools.families`) selects its samples, runs in shards on one executor per run, and merges into metric
records, per-sample rows and protocol records. Both return a :class:`~vatools.results.RunResult` and, with
``out``, write the run directory described in :mod:`vatools.results` (:mod:`vatools.run_dir`).
"""

from __future__ import annotations

import os
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

from . import registry
from .errors import DatasetError, PredictionsFileError
from .families import ScoringContext, create_families, family_names, resolve_names
from .families.base import FamilyResult
from .results import RunResult, new_summary, token_list_sha256
from .run_dir import ShardStore, check_out, finish, is_privileged, json_options, peak_rss_mb, predict_all, run_lock
from .schema import Prediction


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
    """A model object from a registered name (or the object itself)."""
    if isinstance(model, str):
        return registry.create_model(model, **options)
    return model


def _dataset_info(loader, tokens: Sequence[str], options) -> dict:
    return {"name": getattr(loader, "name", type(loader).__name__), "split": getattr(loader, "split", None),
            "root": None if getattr(loader, "root", None) is None else str(loader.root),
            "num_samples": len(tokens), "token_list_sha256": token_list_sha256(tokens),
            "options": json_options(options)}


def _model_info(model, checkpoint=None) -> dict:
    from .results import file_sha256

    info = {"name": getattr(model, "name", type(model).__name__), "distribution": None, "version": None,
            "checkpoint": None if checkpoint is None else str(checkpoint), "checkpoint_sha256": None}
    for row in registry.models.info():
        if row.name == info["name"]:
            info["distribution"], info["version"] = row.distribution, row.version
    if isinstance(model, registry.LabelledModel) and model.label:
        info["label"] = model.label
    info["privileged"] = is_privileged(model)
    if isinstance(model, registry.CheckpointedModel) and model.checkpoint_sha256:
        info["checkpoint"] = model.checkpoint or info["checkpoint"]
        info["checkpoint_sha256"] = model.checkpoint_sha256
    elif checkpoint is not None and os.path.isfile(checkpoint):
        info["checkpoint_sha256"] = file_sha256(checkpoint)
    return info


# ----------------------------------------------------------------------------------------------- scoring
def _without_video(p: Prediction) -> Prediction:
    return Prediction(p.token, p.trajectory, p.dt_s, mode=p.mode, meta=p.meta) if p.video is not None else p


def _run_shard(job: tuple) -> dict:
    family, context, samples, predictions = job
    return family.shard(context, samples, predictions)


def score_predictions(loader, samples: Sequence, predictions: Mapping[str, Prediction], families, *,
                      executor="serial", workers: int | None = None, address: str | None = None) -> dict:
    """Every family's result merged into ``{"metrics", "rows", "protocols", "skipped", "files"}``.

    ``rows`` holds one row per sample (``token``, ``scene`` and each family's columns). The numbers do not
    depend on the executor or the number of shards (the accumulators sum exactly).
    """
    from .executors import get_executor, split_evenly

    context = ScoringContext(loader)
    results: dict[str, FamilyResult] = {}
    jobs: dict[str, list] = {}
    ex = None
    try:
        for family in families:
            family.prepare(context)
            chosen = family.select(context, samples, predictions)
            if isinstance(chosen, str):
                results[family.name] = FamilyResult(skipped=dict.fromkeys(family.skip_keys(), chosen))
                continue
            remote = not family.in_process and getattr(executor, "name", executor) != "serial"
            if remote and ex is None:
                ex = get_executor(executor, workers=workers, address=address)
            parts = split_evenly(chosen, 2 * ex.workers if remote else 1)
            if family.max_shards:
                parts = split_evenly(chosen, min(len(parts), family.max_shards))
            keep_video = "video" in family.requires
            jobs[family.name] = [(family, context, part, {s.token: predictions[s.token] if keep_video else
                                                         _without_video(predictions[s.token]) for s in part})
                                 for part in parts]
        for family in families:
            if family.name not in jobs:
                continue
            remote = ex is not None and not family.in_process
            states = ex.map(_run_shard, jobs[family.name]) if remote else [_run_shard(j) for j in jobs[family.name]]
            results[family.name] = family.merge(states)
    finally:
        if ex is not None:
            ex.close()
    out: dict[str, Any] = {"metrics": {}, "rows": {s.token: {"token": s.token, "scene": s.scene} for s in samples},
                           "protocols": {}, "skipped": {}, "files": {}}
    for family in families:
        r = results[family.name]
        out["metrics"].update(r.metrics)
        for token, row in r.rows.items():
            out["rows"][token].update(row)
        out["protocols"].update(r.protocols)
        out["skipped"].update(r.skipped)
        out["files"].update(r.files)
    out["rows"] = list(out["rows"].values())
    return out


def choose_families(metrics=None, family_options: Mapping | None = None, *, planning="vatools",
                    pdms: str | None = "navsim_v1.1", consistency: bool = True, vo_backend: str = "opencv",
                    consistency_max_samples: int | None = None, video_quality: bool = True,
                    video_max_samples: int | None = None, device: str = "auto"):
    """The metric families of a run and the skip reasons of those not requested.

    The keyword arguments are the classic switches of :func:`evaluate`; ``family_options`` (``{family:
    {option: value}}``) overrides them and configures third-party families.
    """
    names = resolve_names(metrics)
    off = {"pdms": pdms is None, "consistency": not consistency, "video": not video_quality}
    names = [n for n in names if not off.get(n)]
    options = {"planning": {"presets": planning}, "pdms": {"protocol": pdms or "navsim_v1.1"},
               "consistency": {"backend": vo_backend, "max_samples": consistency_max_samples},
               "video": {"device": device, "max_samples": video_max_samples}}
    options = {k: v for k, v in options.items() if k in family_names()}
    for name, extra in (family_options or {}).items():
        options[name] = {**options.get(name, {}), **dict(extra)}
    families = create_families(names, {n: o for n, o in options.items() if n in names})
    skipped = {}
    for cls_name in family_names():
        if cls_name not in names:
            cls = registry.metric_families.get(cls_name)
            for key in cls.metric_names or (cls.name,):
                skipped[key] = f"{cls_name} not requested"
    return families, skipped


def _score_and_finish(summary, loader, samples, predictions, families, skipped, out, *, executor, workers,
                      address) -> RunResult:
    scored = score_predictions(loader, samples, predictions, families, executor=executor, workers=workers,
                               address=address)
    summary["config"]["metric_families"] = {f.name: f.config() for f in families}
    summary["protocols"].update(scored["protocols"])
    summary["metrics"].update(scored["metrics"])
    summary["skipped"].update({**skipped, **scored["skipped"]})
    failures = getattr(loader, "failures", [])
    if failures:
        summary["load_failures"] = {"count": len(failures),
                                    "items": [{"token": f.token, "path": f.path, "reason": f.reason} for f in failures]}
    return finish(summary, scored["rows"], predictions, out, files=scored["files"], samples=samples)


def evaluate(model: Any, dataset: Any = "synthetic", *, out=None, split=None, root=None, mode: str = "trajectory",
             batch_size: int = 64, planning: Sequence[str] | str = "vatools", checkpoint=None, tokens=None,
             vo_backend: str = "opencv", consistency: bool = True, consistency_max_samples: int | None = None,
             device: str = "auto", video_quality: bool = True, video_max_samples: int | None = None,
             pdms: str | None = "navsim_v1.1", metrics=None, family_options: Mapping | None = None,
             executor="serial", workers: int | None = None, address: str | None = None,
             model_options: dict | None = None, dataset_options: dict | None = None,
             overwrite: bool = False) -> RunResult:
    """Run ``model`` (a name or an object) on ``dataset`` (a name or a loader) and score it.

    ``metrics`` names the metric families (default: every registered one that applies); ``planning`` the
    planning preset(s) (the first is the headline protocol, the others are reported as ``<preset>/L2@1s`` …;
    ``"all"`` scores every preset); ``pdms`` the PDMS protocol (None skips it; it runs where the dataset
    supplies PDMS scenes); consistency and video quality run on models that return video. Families run in
    shards on ``executor`` (``serial``, ``local``, ``ray``; same numbers on each). With ``out``, predictions
    are written batch by batch and an interrupted run resumes from them; a finished run is replaced only with
    ``overwrite``.
    """
    with run_lock(None if out is None else Path(out)):
        out = check_out(out, overwrite)
        families, skipped = choose_families(metrics, family_options, planning=planning, pdms=pdms,
                                            consistency=consistency, vo_backend=vo_backend,
                                            consistency_max_samples=consistency_max_samples,
                                            video_quality=video_quality, video_max_samples=video_max_samples,
                                            device=device)
        model_options = dict(model_options or {})
        if checkpoint is not None:
            model_options["checkpoint"] = checkpoint
        placement = {}     # a model that can be placed goes where the feature extractors go (--device)
        if isinstance(model, str) and "device" not in model_options and registry.model_takes(model, "device"):
            placement["device"] = device
        model = resolve_model(model, **model_options, **placement)
        loader = resolve_dataset(dataset, split=split, root=root, **(dataset_options or {}))
        tokens = list(tokens) if tokens is not None else loader.tokens()
        samples = list(loader.iter_samples(tokens))
        tokens = [s.token for s in samples]
        if not samples:
            raise DatasetError(f"dataset {getattr(loader, 'name', loader)!r} has no samples to evaluate")
        model_info, dataset_info = _model_info(model, checkpoint), _dataset_info(loader, tokens, dataset_options)
        fingerprint = {"model": model_info, "dataset": dataset_info, "mode": mode, "batch_size": batch_size,
                       "model_options": json_options(model_options)}
        shards = ShardStore(out, fingerprint) if out is not None else None
        resumed = shards.resumed if shards is not None else 0
        timing: dict = {"predict_s": 0.0}
        predictions = predict_all(model, samples, mode=mode, batch_size=batch_size, shards=shards, timing=timing)
        predict_s = timing["predict_s"]
        summary = new_summary(model=model_info, dataset=dataset_info, protocols={},
                              config={"command": "evaluate", "mode": mode, "batch_size": batch_size,
                                      "dataset_options": json_options(dataset_options),
                                      "executor": getattr(executor, "name", executor)})
        summary["timing"] = {"predict_s": predict_s, "predict_ms_per_sample": 1000 * predict_s / len(samples),
                             "resumed_batches": resumed, "peak_rss_mb": peak_rss_mb()}
        return _score_and_finish(summary, loader, samples, predictions, families, skipped, out, executor=executor,
                                 workers=workers, address=address)


def score(predictions: Any, dataset: Any = "synthetic", *, out=None, split=None, root=None,
          planning: Sequence[str] | str = "vatools", allow_missing: bool = False,
          pdms: str | None = "navsim_v1.1", metrics=None, family_options: Mapping | None = None,
          vo_backend: str = "opencv", consistency: bool = True, consistency_max_samples: int | None = None,
          device: str = "auto", video_quality: bool = True, video_max_samples: int | None = None,
          label: str | None = None, video_root=None, executor="serial", workers: int | None = None,
          address: str | None = None,
          dataset_options: dict | None = None, overwrite: bool = False) -> RunResult:
    """Score a predictions file (or a ``{token: Prediction}`` mapping) against ``dataset``.

    The file passes exactly the checks of ``vatools validate`` (:func:`vatools.validation.validate`), then the
    same metric families as :func:`evaluate` run; videos in the file are scored for consistency and video
    quality. ``label`` names the row in tables (default: the file name's stem). Video paths in the file must
    stay inside its folder or ``video_root``.
    """
    with run_lock(None if out is None else Path(out)):
        from .results import file_sha256
        from .validation import validate

        out = check_out(out, overwrite)
        families, skipped = choose_families(metrics, family_options, planning=planning, pdms=pdms,
                                            consistency=consistency, vo_backend=vo_backend,
                                            consistency_max_samples=consistency_max_samples,
                                            video_quality=video_quality, video_max_samples=video_max_samples,
                                            device=device)
        loader = resolve_dataset(dataset, split=split, root=root, **(dataset_options or {}))
        source = str(predictions) if isinstance(predictions, (str, os.PathLike)) else None
        report = validate(predictions, loader=loader, families=families,
                          video_roots=[video_root] if video_root is not None else [])
        report.raise_on_problems()
        if report.missing_tokens and not allow_missing:
            raise PredictionsFileError(f"{len(report.missing_tokens)} dataset tokens have no prediction (first: "
                                       f"{report.missing_tokens[0]!r}); pass allow_missing=True (--allow-missing) to "
                                       f"score the {len(report.samples)} others and report them", path=source)
        samples = report.samples
        model = {"name": "predictions", "distribution": None, "version": None, "checkpoint": source,
                 "checkpoint_sha256": file_sha256(source) if source else None, "privileged": False,
                 "label": label or (os.path.splitext(os.path.basename(source))[0] if source else "predictions")}
        summary = new_summary(model=model,
                              dataset=_dataset_info(loader, [s.token for s in samples], dataset_options), protocols={},
                              config={"command": "score", "predictions": source, "allow_missing": allow_missing,
                                      "dataset_options": json_options(dataset_options),
                                      "executor": getattr(executor, "name", executor)})
        if report.missing_tokens:
            summary["missing_predictions"] = {"count": len(report.missing_tokens), "tokens": report.missing_tokens}
        return _score_and_finish(summary, loader, samples, report.predictions, families, skipped, out,
                                 executor=executor, workers=workers, address=address)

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
from .schema import Prediction, Sample, load_frame

log = logging.getLogger("vatools.runner")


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
        if len(p.trajectory) < horizon or s.horizon < horizon:
            raise PredictionsFileError(f"{min(len(p.trajectory), s.horizon)} steps, the protocol scores {horizon}",
                                       token=s.token, column="trajectory")
        pred[i] = p.trajectory[:horizon]
        gt[i] = s.trajectory[:horizon]
        valid[i] = s.trajectory_valid[:horizon]
    return pred, gt, valid


def agents_arrays(samples: Sequence[Sample], horizon: int) -> dict:
    """The planning metrics' agent arrays for ``samples``, padded to the largest agent count."""
    A = max((len(s.agents) for s in samples if s.agents is not None), default=0)
    N, S = len(samples), horizon + 1
    out = {"xy": np.zeros((N, A, S, 2)), "yaw": np.zeros((N, A, S)), "size": np.ones((N, A, 2)),
           "category": np.full((N, A), "", dtype=object), "valid": np.zeros((N, A, S), bool)}
    for i, s in enumerate(samples):
        a = s.agents
        if a is None or len(a) == 0:
            continue
        m = len(a)
        out["xy"][i, :m] = np.nan_to_num(a.centers[:S].transpose(1, 0, 2))
        out["yaw"][i, :m] = np.nan_to_num(a.yaw[:S].T)
        out["valid"][i, :m] = a.valid[:S].T
        first = np.argmax(a.valid, axis=0)  # the size at each track's first valid step
        out["size"][i, :m] = a.size[first, np.arange(m)]
        out["category"][i, :m] = a.category
    return out


def planning_conventions(preset: str, loader=None):
    """The named planning preset; the ``vatools`` preset takes the dataset's own ego box when it declares one."""
    import dataclasses

    from vatools.metrics.planning import PlanningConventions

    conv = PlanningConventions.preset(preset)
    ego = getattr(loader, "ego_box", None)
    if preset == "vatools" and ego:
        conv = dataclasses.replace(conv, ego_length_m=ego["length_m"], ego_width_m=ego["width_m"],
                                   ego_offset_m=ego["offset_m"])
    return conv


def score_samples(samples: Sequence[Sample], predictions: Mapping[str, Prediction], *,
                  conventions=None, extra_conventions=()) -> tuple[dict, list[dict], dict]:
    """Metric records, per-sample rows and the protocol record of the open-loop planning metrics."""
    from vatools.metrics.planning import PlanningConventions, open_loop_metrics

    conv = conventions if conventions is not None else PlanningConventions.preset("vatools")
    T = conv.num_steps
    pred, gt, valid = _stack(samples, predictions, T)
    agents = agents_arrays(samples, T)
    result = open_loop_metrics(pred[..., :2], gt[..., :2], valid, agents, conventions=conv,
                               pred_yaw=pred[..., 2], gt_yaw=gt[..., 2])
    summary, per = result.summary, result.per_sample
    metrics = {}
    for key, value in summary.items():
        if not isinstance(value, float):
            continue
        is_l2 = key.startswith("l2")
        # a mean over the horizons counts the samples of its longest horizon
        count_key = f"{key[:-len('_avg')]}_{max(conv.horizons_s):g}s" if key.endswith("_avg") else key
        n = summary["n"][count_key]
        metrics[key] = metric_entry(value, unit="m" if is_l2 else "fraction", higher_is_better=False, n=n,
                                    protocol=conv.name)
    for name, value in summary["reported"].items():
        metrics[name] = metric_entry(value, unit="m" if name.startswith("L2") else "fraction",
                                     higher_is_better=False, n=summary["num_used"], protocol=conv.name)
    protocol = {"name": conv.name, "version": conv.version, "conventions": conv.to_dict(),
                "num_samples": summary["num_samples"], "num_used": summary["num_used"],
                "num_gt_collisions": summary["num_gt_collisions"], "yaw_source": per["yaw_source"],
                "reported_as": summary["reported_as"]}
    extra = []
    for other in extra_conventions:
        r = open_loop_metrics(pred[..., :2], gt[..., :2], valid, agents, conventions=other,
                              pred_yaw=pred[..., 2], gt_yaw=gt[..., 2]).summary
        for name, value in r["reported"].items():
            metrics[f"{other.name}/{name}"] = metric_entry(value, unit="m" if name.startswith("L2") else "fraction",
                                                           higher_is_better=False, n=r["num_used"], protocol=other.name)
        extra.append({"name": other.name, "version": other.version, "conventions": other.to_dict()})
    if extra:
        protocol["also"] = extra
    dt = conv.dt_s
    rows = []
    for i, s in enumerate(samples):
        row = {"token": s.token, "scene": s.scene, "command": s.command,
               "scenario": s.meta.get("scenario"), "valid_steps": int(valid[i].sum()), "used": bool(per["used"][i])}
        for k in range(T):
            t = f"{(k + 1) * dt:g}s"
            row[f"l2_{t}"] = float(per["l2"][i, k])
            row[f"collision_{t}"] = bool(per["box_collision"][i, k])
            row[f"gt_collision_{t}"] = bool(per["gt_box_collision"][i, k])
        row["collision_any"] = bool(per["box_collision"][i].any())
        rows.append(row)
    return metrics, rows, protocol


def score_consistency(samples: Sequence[Sample], predictions: Mapping[str, Prediction], *, backend="opencv",
                      max_samples: int | None = None) -> tuple[dict, dict, dict]:
    """Video-action consistency of predictions that carry a video: VO on [current frame] + predicted frames,
    Sim(2) and origin-anchored errors against the predicted trajectory's camera track.

    Returns metric records, ``{token: per-sample values}`` and ``skipped`` reasons (empty when it ran).
    """
    from vatools.dpvo_bridge.backends import get_backend
    from vatools.dpvo_bridge.consistency import PROTOCOLS, ConsistencyAccumulator
    from vatools.dpvo_bridge.ground_plane import camera_track_on_ground, reference_camera_track

    from .video import load_clip

    todo = [s for s in samples if predictions[s.token].video is not None]
    if not todo:
        return {}, {}, {"consistency": "the model returned no video (use --mode video or joint)"}
    if max_samples is not None and len(todo) > max_samples:
        step = len(todo) / max_samples  # an evenly spaced, deterministic subset
        todo = [todo[int(i * step)] for i in range(max_samples)]
    vo = get_backend(backend) if isinstance(backend, str) else backend
    accs = {name: ConsistencyAccumulator(alignment) for name, alignment in PROTOCOLS.items()}
    per: dict[str, dict] = {}
    skipped_samples = 0
    for s in _progress(todo, desc="consistency", unit="clip"):
        p = predictions[s.token]
        if s.camera is None or not s.history_frames or abs(s.frame_dt_s - p.dt_s) > 1e-9:
            skipped_samples += 1
            continue
        frames = [load_frame(s.history_frames[-1]), *load_clip(p.video)]
        T = min(len(frames) - 1, len(p.trajectory))
        r = vo.estimate(frames[:T + 1], s.camera.K, clip_id=s.token)
        vo_xy = camera_track_on_ground(r.T_wc, s.camera.cam_to_ego)[None, :T]
        ref_xy = reference_camera_track(p.trajectory[:T], s.camera.cam_to_ego)[None]
        row = {"vo_ok": bool(r.ok), "vo_reason": r.reason}
        lever = np.asarray(s.camera.cam_to_ego)[:2, 3]
        for name, acc in accs.items():
            res = acc.update(vo_xy, ref_xy)
            row[name] = float(res.per_sample[0])
            if name == "consistency_sim2":
                row["consistency_scale"] = float(res.s[0])
                # the aligned VO camera track in the ego frame, for plots and 3-D inspection
                row["vo_track_sim2"] = (res.aligned[0] + lever).tolist()
        per[s.token] = row
    metrics = {}
    for name, acc in accs.items():
        metrics[name] = metric_entry(acc.compute(), unit="m", higher_is_better=False, n=acc.count, protocol=name,
                                     excluded=acc.excluded, backend=getattr(vo, "name", str(backend)),
                                     evaluated=len(todo), skipped_samples=skipped_samples)
    return metrics, per, {}


def score_video_quality(samples: Sequence[Sample], predictions: Mapping[str, Prediction], *, device="auto",
                        max_samples: int | None = None, fid_protocol="fid_tf1_bilinear",
                        fvd_protocol="fvd_tfhub_8f") -> tuple[dict, dict, dict]:
    """FID (frames) and FVD (clips) of the predicted future videos against the GT future frames."""
    from vatools.metrics.frechet import GaussianStats, frechet_distance

    from . import registry
    from .video import load_clip
    from .weights import WeightsError

    todo = [s for s in samples if predictions[s.token].video is not None and len(s.future_frames) >= 8]
    if not todo:
        return {}, {}, {"fid": "no video predictions with 8 GT future frames", "fvd": "no video predictions"}
    if max_samples is not None and len(todo) > max_samples:
        step = len(todo) / max_samples
        todo = [todo[int(i * step)] for i in range(max_samples)]
    metrics, skipped = {}, {}
    for name, factory, protocol in (("fid", "fid_inception", fid_protocol), ("fvd", "i3d_tfhub", fvd_protocol)):
        try:
            extractor = registry.features.get(factory)(protocol=protocol, device=device)
        except (WeightsError, ImportError) as exc:
            log.warning("%s skipped: %s", name, exc)
            skipped[name] = str(exc)
            continue
        real, fake = GaussianStats(protocol={"name": protocol}), GaussianStats(protocol={"name": protocol})
        for s in _progress(todo, desc=name, unit="clip"):
            gt = np.stack([load_frame(f) for f in s.future_frames[:8]])
            pred = np.stack(load_clip(predictions[s.token].video)[:8])
            if name == "fid":
                real.update(extractor(gt))
                fake.update(extractor(pred))
            else:
                real.update(extractor(gt[None]))
                fake.update(extractor(pred[None]))
        import warnings

        with warnings.catch_warnings():
            warnings.simplefilter("ignore", RuntimeWarning)  # n <= d is reported in the record instead
            value = frechet_distance(real, fake) if real.n >= 2 else None
        metrics[name] = metric_entry(value, unit=None, higher_is_better=False, n=real.n, protocol=protocol,
                                     weights_sha256=extractor.weights_sha256, rank_deficient=real.n <= real.dim)
    return metrics, {}, skipped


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
             batch_size: int = 64, planning: Sequence[str] | str = "vatools", checkpoint=None, tokens=None,
             vo_backend: str = "opencv", consistency_max_samples: int | None = None, device: str = "auto",
             video_quality: bool = True, video_max_samples: int | None = None,
             model_options: dict | None = None, dataset_options: dict | None = None,
             overwrite: bool = False) -> RunResult:
    """Run ``model`` (a name or an object) on ``dataset`` (a name or a loader) and score it.

    ``planning`` names the planning preset(s): the first is the headline protocol, the others are reported
    beside it as ``<preset>/L2@1s`` …; ``"all"`` scores every preset.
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
                                  "dataset_options": dataset_options,
                                  "consistency_max_samples": consistency_max_samples})
    _add_consistency(summary, metrics, rows, samples, predictions, vo_backend, consistency_max_samples)
    if not video_quality:
        summary["skipped"].update({"fid": "video quality not requested", "fvd": "video quality not requested"})
    elif any(p.video is not None for p in predictions.values()):
        v_metrics, _, v_skipped = score_video_quality(samples, predictions, device=device,
                                                      max_samples=video_max_samples)
        metrics.update(v_metrics)
        summary["skipped"].update(v_skipped)
    _record_failures(summary, loader)
    return _finish(summary, metrics, rows, predictions, out)


def score(predictions: Any, dataset: Any = "synthetic", *, out=None, split=None, root=None,
          planning: Sequence[str] | str = "vatools", allow_missing: bool = False,
          dataset_options: dict | None = None,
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
                                  "dataset_options": dataset_options,
                                  "planning": [c.name for c in (conv, *extra)]})
    if missing:
        summary["missing_predictions"] = {"count": len(missing), "tokens": missing}
    _record_failures(summary, loader)
    return _finish(summary, metrics, rows, predictions, out)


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

"""Scoring: adapt :class:`~vatools.schema.Sample` objects and predictions to the metrics' array inputs.

Each ``score_*`` function takes the samples and ``{token: Prediction}`` and returns ``summary.json`` metric
records (plus per-sample values); the runner only orchestrates them.
"""

from __future__ import annotations

import logging
import sys
from typing import Mapping, Sequence

import numpy as np
from tqdm import tqdm

from .errors import PredictionsFileError
from .results import metric_entry
from .schema import Prediction, Sample, load_frame

log = logging.getLogger("vatools.scoring")


def _progress(iterable, **kw):
    return tqdm(iterable, disable=not sys.stderr.isatty(), file=sys.stderr, **kw)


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


def planning_shard(samples: Sequence[Sample], predictions: Mapping[str, Prediction], conventions: Sequence) -> dict:
    """One shard of open-loop planning: each convention's accumulator state and the per-sample rows."""
    from vatools.metrics.planning import OpenLoopAccumulator

    conv = conventions[0]
    T = conv.num_steps
    pred, gt, valid = _stack(samples, predictions, T)
    agents = agents_arrays(samples, T)
    states, per = [], None
    for c in conventions:
        acc = OpenLoopAccumulator(c)
        p = acc.update(pred[..., :2], gt[..., :2], valid, agents, pred_yaw=pred[..., 2], gt_yaw=gt[..., 2])
        per = p if per is None else per
        states.append(acc.state_dict())
    rows = []
    for i, s in enumerate(samples):
        row = {"token": s.token, "scene": s.scene, "command": s.command,
               "scenario": s.meta.get("scenario"), "valid_steps": int(valid[i].sum()), "used": bool(per["used"][i])}
        for k in range(T):
            t = f"{(k + 1) * conv.dt_s:g}s"
            row[f"l2_{t}"] = float(per["l2"][i, k])
            row[f"collision_{t}"] = bool(per["box_collision"][i, k])
            row[f"gt_collision_{t}"] = bool(per["gt_box_collision"][i, k])
        row["collision_any"] = bool(per["box_collision"][i].any())
        rows.append(row)
    return {"states": states, "rows": rows, "yaw_source": per["yaw_source"]}


def planning_records(shards: Sequence[dict], conventions: Sequence) -> tuple[dict, dict]:
    """Merge planning shards (in any grouping: the sums are exact) into metric records and the protocol record."""
    from vatools.metrics.planning import OpenLoopAccumulator

    accs = []
    for j, c in enumerate(conventions):
        acc = OpenLoopAccumulator(c)
        for shard in shards:
            part = OpenLoopAccumulator(c)
            part.load_state_dict(shard["states"][j])
            acc.merge(part)
        accs.append(acc)
    conv, summary = conventions[0], accs[0].compute()
    metrics = {}
    for key, value in summary.items():
        if not isinstance(value, float):
            continue
        is_l2 = key.startswith("l2")
        # a mean over the horizons counts the samples of its longest horizon
        count_key = f"{key[:-len('_avg')]}_{max(conv.horizons_s):g}s" if key.endswith("_avg") else key
        metrics[key] = metric_entry(value, unit="m" if is_l2 else "fraction", higher_is_better=False,
                                    n=summary["n"][count_key], protocol=conv.name)
    for name, value in summary["reported"].items():
        metrics[name] = metric_entry(value, unit="m" if name.startswith("L2") else "fraction",
                                     higher_is_better=False, n=summary["num_used"], protocol=conv.name)
    protocol = {"name": conv.name, "version": conv.version, "conventions": conv.to_dict(),
                "num_samples": summary["num_samples"], "num_used": summary["num_used"],
                "num_gt_collisions": summary["num_gt_collisions"],
                "yaw_source": shards[0]["yaw_source"] if shards else None, "reported_as": summary["reported_as"]}
    extra = []
    for other, acc in zip(conventions[1:], accs[1:]):
        r = acc.compute()
        for name, value in r["reported"].items():
            metrics[f"{other.name}/{name}"] = metric_entry(value, unit="m" if name.startswith("L2") else "fraction",
                                                           higher_is_better=False, n=r["num_used"], protocol=other.name)
        extra.append({"name": other.name, "version": other.version, "conventions": other.to_dict()})
    if extra:
        protocol["also"] = extra
    return metrics, protocol


def score_samples(samples: Sequence[Sample], predictions: Mapping[str, Prediction], *,
                  conventions=None, extra_conventions=()) -> tuple[dict, list[dict], dict]:
    """Metric records, per-sample rows and the protocol record of the open-loop planning metrics."""
    from vatools.metrics.planning import PlanningConventions

    conv = conventions if conventions is not None else PlanningConventions.preset("vatools")
    convs = [conv, *extra_conventions]
    shard = planning_shard(samples, predictions, convs)
    metrics, protocol = planning_records([shard], convs)
    return metrics, shard["rows"], protocol


def consistency_subset(samples: Sequence[Sample], predictions: Mapping[str, Prediction],
                       max_samples: int | None = None) -> list[Sample]:
    """The samples whose prediction has a video and a trajectory, thinned to an evenly spaced, deterministic
    subset."""
    todo = [s for s in samples if predictions[s.token].video is not None and predictions[s.token].trajectory
            is not None]
    if max_samples is not None and len(todo) > max_samples:
        step = len(todo) / max_samples
        todo = [todo[int(i * step)] for i in range(max_samples)]
    return todo


def consistency_shard(samples: Sequence[Sample], predictions: Mapping[str, Prediction], backend="opencv") -> dict:
    """One shard of video-action consistency: VO on [current frame] + predicted frames, Sim(2) and
    origin-anchored errors against the predicted trajectory's camera track; accumulator states and rows."""
    from vatools.dpvo_bridge.backends import get_backend
    from vatools.dpvo_bridge.consistency import PROTOCOLS, ConsistencyAccumulator
    from vatools.dpvo_bridge.ground_plane import camera_track_on_ground, reference_camera_track

    from .video import load_clip

    vo = get_backend(backend) if isinstance(backend, str) else backend
    accs = {name: ConsistencyAccumulator(alignment) for name, alignment in PROTOCOLS.items()}
    per: dict[str, dict] = {}
    skipped_samples = 0
    for s in _progress(samples, desc="consistency", unit="clip"):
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
    return {"states": {name: acc.state_dict() for name, acc in accs.items()}, "rows": per,
            "skipped_samples": skipped_samples, "backend": getattr(vo, "name", str(backend))}


def consistency_records(shards: Sequence[dict], evaluated: int) -> tuple[dict, dict]:
    """Merge consistency shards (exact sums: any grouping gives the same means) into metric records and rows."""
    from vatools.dpvo_bridge.consistency import PROTOCOLS, ConsistencyAccumulator

    metrics = {}
    for name, alignment in PROTOCOLS.items():
        acc = ConsistencyAccumulator(alignment)
        for shard in shards:
            part = ConsistencyAccumulator(alignment)
            part.load_state_dict(shard["states"][name])
            acc.merge(part)
        metrics[name] = metric_entry(acc.compute(), unit="m", higher_is_better=False, n=acc.count, protocol=name,
                                     excluded=acc.excluded, backend=shards[0]["backend"], evaluated=evaluated,
                                     skipped_samples=sum(sh["skipped_samples"] for sh in shards))
    rows = {t: r for sh in shards for t, r in sh["rows"].items()}
    return metrics, rows


def score_consistency(samples: Sequence[Sample], predictions: Mapping[str, Prediction], *, backend="opencv",
                      max_samples: int | None = None) -> tuple[dict, dict, dict]:
    """Video-action consistency in one process. Returns metric records, ``{token: per-sample values}`` and
    ``skipped`` reasons (empty when it ran)."""
    todo = consistency_subset(samples, predictions, max_samples)
    if not todo:
        return {}, {}, {"consistency": "the model returned no video with a trajectory (use --mode joint)"}
    metrics, rows = consistency_records([consistency_shard(todo, predictions, backend)], len(todo))
    return metrics, rows, {}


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


def pdms_shard(loader, samples: Sequence[Sample], predictions: Mapping[str, Prediction], *,
               protocol: str = "navsim_v1.1") -> dict:
    """One shard of PDMS: per-scene results of the samples the dataset has PDMS scenes for.

    The dataset supplies scenes through ``loader.pdm_scene(token)`` (None for a sample that has none, e.g.
    less than 5 s of future). Plans must be 8 poses at 0.5 s; predictions with another shape are an error.
    """
    from vatools.metrics import pdms

    if not hasattr(loader, "pdm_scene"):
        return {"skipped": f"dataset {getattr(loader, 'name', loader)!r} provides no PDMS scenes "
                           "(map polygons, route and GT objects)"}
    scenes, plans, not_eligible = [], [], []
    for s in samples:
        scene = loader.pdm_scene(s.token)
        if scene is None:
            not_eligible.append(s.token)
            continue
        p = predictions[s.token]
        if p.trajectory is None:
            return {"skipped": "the model returned no trajectory"}
        if abs(p.dt_s - pdms.AGENT_FRAME_DT_S) > 1e-9 or len(p.trajectory) < 8:
            raise PredictionsFileError(f"PDMS needs 8 poses at 0.5 s, got {len(p.trajectory)} at {p.dt_s} s",
                                       token=s.token, column="trajectory")
        scenes.append(scene)
        plans.append(p.trajectory[:8])
    results = []
    chunk = 256
    for i in _progress(range(0, len(scenes), chunk), desc="pdms", unit="chunk"):
        results += pdms.score_scenes(scenes[i:i + chunk], plans[i:i + chunk], protocol=protocol)
    return {"results": results, "not_eligible": not_eligible}


def pdms_records(shards: Sequence[dict], *, protocol: str = "navsim_v1.1") -> tuple[dict, dict, dict, list]:
    """Merge PDMS shards (in dataset order): metric records (``pdms`` and its sub-scores), per-sample values,
    ``skipped`` reasons and the :class:`~vatools.metrics.pdms.PDMSResult` list (for NAVSIM's CSV)."""
    from vatools.metrics import pdms

    for shard in shards:
        if "skipped" in shard:
            return {}, {}, {"pdms": shard["skipped"]}, []
    results = [r for shard in shards for r in shard["results"]]
    not_eligible = sum(len(shard["not_eligible"]) for shard in shards)
    if not results:
        return {}, {}, {"pdms": "no sample has a PDMS scene (NAVSIM scenes need 5 s of future)"}, []
    agg = pdms.aggregate(results)
    metrics = {"pdms": metric_entry(agg["metrics"]["score"], unit=None, higher_is_better=True, n=agg["n_scored"],
                                    protocol=protocol, not_eligible=not_eligible)}
    for name in pdms.RESULT_COLUMNS[:-1]:
        metrics[f"pdms/{name}"] = metric_entry(agg["metrics"][name], unit=None, higher_is_better=True,
                                               n=agg["n_scored"], protocol=protocol)
    per = {r.token: {"pdms": r.score, **{f"pdms_{c}": getattr(r, c) for c in pdms.RESULT_COLUMNS[:-1]},
                     "pdms_gate": r.gate, "pdms_collision_track": r.collision_track,
                     "pdms_collision_type": r.collision_type, "pdms_comfort_failed": ",".join(r.comfort_failed)}
           for r in results}
    return metrics, per, {}, results


def score_pdms(loader, samples: Sequence[Sample], predictions: Mapping[str, Prediction], *,
               protocol: str = "navsim_v1.1") -> tuple[dict, dict, dict, list]:
    """PDMS of the predicted trajectories in one process: :func:`pdms_shard` then :func:`pdms_records`."""
    return pdms_records([pdms_shard(loader, samples, predictions, protocol=protocol)], protocol=protocol)

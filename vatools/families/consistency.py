"""The video-action consistency family: does a generated video show the motion its trajectory describes?

Per sample with a predicted video and trajectory: visual odometry on [current frame] + the predicted frames,
the camera track on the current frame's ground plane, aligned to the predicted trajectory's camera track
under each consistency protocol (``consistency_sim2``: Sim(2); ``consistency_origin``: heading-fixed,
origin-anchored scale), mean L2 in metres (:mod:`vatools.dpvo_bridge.consistency`). VO is the costly part,
so clips are split into shards on the run's executor.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import numpy as np

from vatools.dpvo_bridge.consistency import PROTOCOLS, ConsistencyAccumulator
from vatools.metrics import protocols
from vatools.results import metric_entry
from vatools.schema import load_frame

from .base import Column, FamilyResult, MetricFamily, ScoringContext, TableLayout, metric_info, video_file_problems


@dataclass(frozen=True)
class ConsistencyOptions:
    """Options of the consistency family.

    ``backend``: visual odometry (``opencv``, ``dpvo``, ``files``); ``backend_options``: its keyword
    options (``files`` needs ``directory``); ``max_samples``: score an evenly spaced subset of this many
    clips.
    """

    backend: str = "opencv"
    backend_options: tuple = ()
    max_samples: int | None = None

    def __post_init__(self):
        object.__setattr__(self, "backend_options", tuple(sorted(dict(self.backend_options).items())))


def evenly_spaced(items: Sequence, max_items: int | None) -> list:
    """An evenly spaced, deterministic subset of at most ``max_items`` items (all when None)."""
    items = list(items)
    if max_items is None or len(items) <= max_items:
        return items
    step = len(items) / max_items
    return [items[int(i * step)] for i in range(max_items)]


class ConsistencyFamily(MetricFamily):
    """Video-action consistency of a model's generated future videos against its own trajectories."""

    name = "consistency"
    requires = frozenset({"trajectory", "video"})
    Options = ConsistencyOptions
    layouts = (TableLayout("consistency", "Video-action consistency: Sim(2)-aligned Avg. L2 (m) of VO on the "
                           "generated video vs the predicted trajectory",
                           (Column("consistency_sim2", "Sim(2)", 1, 3),), style="per_dataset"),)

    def select(self, context: ScoringContext, samples: Sequence, predictions: Mapping):
        """The samples whose prediction has a video and a trajectory, evenly thinned to ``max_samples``."""
        todo = [s for s in samples if predictions[s.token].video is not None
                and predictions[s.token].trajectory is not None]
        if not todo:
            return "the model returned no video with a trajectory (use --mode joint)"
        return evenly_spaced(todo, self.options.max_samples)

    def check(self, context: ScoringContext, samples: Sequence, predictions: Mapping) -> list:
        """Every predicted video file exists."""
        return [p for s in samples for p in video_file_problems(predictions[s.token])]

    def backend(self):
        """The visual-odometry backend of the options."""
        from vatools.dpvo_bridge.backends import get_backend

        return get_backend(self.options.backend, **dict(self.options.backend_options))

    def shard(self, context: ScoringContext, samples: Sequence, predictions: Mapping) -> dict:
        """VO, ground-plane tracks and the consistency accumulators of ``samples``."""
        from vatools.dpvo_bridge.ground_plane import camera_track_on_ground, reference_camera_track
        from vatools.progress import progress
        from vatools.video import load_clip

        vo = self.backend()
        accs = {name: ConsistencyAccumulator(alignment) for name, alignment in PROTOCOLS.items()}
        rows: dict[str, dict] = {}
        skipped_samples = 0
        for s in progress(samples, desc="consistency", unit="clip"):
            p = predictions[s.token]
            if s.camera is None or not s.history_frames or abs(s.frame_dt_s - p.dt_s) > 1e-9:
                skipped_samples += 1
                continue
            frames = [load_frame(s.history_frames[-1]), *load_clip(p.video, len(p.trajectory))]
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
            rows[s.token] = row
        return {"states": {name: acc.state_dict() for name, acc in accs.items()}, "rows": rows,
                "evaluated": len(samples), "skipped_samples": skipped_samples, "backend": getattr(vo, "name", "?")}

    def merge(self, states: Sequence[dict]) -> FamilyResult:
        """Consistency records of every protocol, per-token rows and the protocol record."""
        metrics = {}
        evaluated = sum(state["evaluated"] for state in states)
        for name, alignment in PROTOCOLS.items():
            acc = ConsistencyAccumulator(alignment)
            for state in states:
                part = ConsistencyAccumulator(alignment)
                part.load_state_dict(state["states"][name])
                acc.merge(part)
            unit, hib = metric_info(acc, name)
            metrics[name] = metric_entry(acc.compute(), unit=unit, higher_is_better=hib, n=acc.count,
                                         protocol=protocols.identity(protocols.load("consistency", name)),
                                         excluded=acc.excluded, backend=states[0]["backend"], evaluated=evaluated,
                                         skipped_samples=sum(state["skipped_samples"] for state in states))
        rows = {t: r for state in states for t, r in state["rows"].items()}
        headline, *others = PROTOCOLS
        record = protocols.load("consistency", headline)
        protocol = {**protocols.identity(record),
                    "also": [protocols.identity(protocols.load("consistency", n)) for n in others],
                    "backend": states[0]["backend"], "ground_plane": record["ground_plane"]}
        return FamilyResult(metrics=metrics, rows=rows, protocols={"consistency": protocol})


def score_consistency(loader, samples: Sequence, predictions: Mapping, *, backend: str = "opencv",
                      backend_options: Mapping | None = None, max_samples: int | None = None) -> FamilyResult:
    """The consistency family on ``samples`` in this process (the same selection and code as a run)."""
    family = ConsistencyFamily({"backend": backend, "backend_options": tuple((backend_options or {}).items()),
                                "max_samples": max_samples})
    context = ScoringContext(loader)
    chosen = family.select(context, samples, predictions)
    if isinstance(chosen, str):
        return FamilyResult(skipped={"consistency": chosen})
    return family.merge([family.shard(context, chosen, predictions)])


def _video_in(directory, token: str):
    """A per-token clip in ``directory``: ``<token>.mp4`` or a ``<token>/`` folder of frames (None if absent)."""
    from pathlib import Path

    for candidate in (Path(directory) / f"{token}.mp4", Path(directory) / token):
        if candidate.exists():
            return str(candidate)
    return None


def consistency_table_rows(loader, *, model_predictions: Mapping | None = None, model_label: str = "model",
                           gt_video_dir=None, pred_video_dir=None, **options) -> tuple[dict, dict]:
    """Rows of the paper's consistency table: the GT reference and, optionally, a model.

    The GT reference is VO on the GT future video against the GT trajectory; the model row (given
    ``model_predictions``) its video against its trajectory. Videos may come from per-token files in
    ``gt_video_dir`` / ``pred_video_dir``. Returns ``(rows, skipped)`` for
    :func:`vatools.dpvo_bridge.consistency.consistency_table`; ``options`` go to :func:`score_consistency`.
    """
    from dataclasses import replace

    from vatools.baselines import GroundTruthModel

    samples = list(loader)   # the family's own selection decides, as in a run (no extra filter here)
    gt = {p.token: p for p in GroundTruthModel().predict(samples, mode="joint")}
    if gt_video_dir is not None:
        gt = {t: replace(p, video=_video_in(gt_video_dir, t)) for t, p in gt.items()}
    groups = [("GT reference", gt)]
    if model_predictions is not None:
        preds = dict(model_predictions)
        if pred_video_dir is not None:
            preds = {t: replace(p, video=_video_in(pred_video_dir, t)) for t, p in preds.items()}
        groups.append((model_label, preds))
    rows, skipped = {}, {}
    for label, preds in groups:
        todo = [s for s in samples if s.token in preds]
        r = score_consistency(loader, todo, preds, **options)
        if r.skipped:
            skipped[label] = r.skipped["consistency"]
        rows[label] = {loader.name: {"sim2": r.metrics.get("consistency_sim2", {}).get("value"),
                                     "origin": r.metrics.get("consistency_origin", {}).get("value")}}
    return rows, skipped

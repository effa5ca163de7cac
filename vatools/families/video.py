"""The video-quality family: FID, KID and FVD of predicted futures against the GT futures.

FID and KID compare the predicted future frames, FVD the predicted future clips, each against the GT
future of the same samples.

Per sample with a predicted video and at least ``frames`` GT future frames: the first ``frames`` GT frames
and the first ``frames`` predicted frames. FID and KID use the FID extractor's features of every frame
(``fid_protocol``), FVD the FVD extractor's feature of each clip (``fvd_protocol``; its frame count must fit
``frames``). KID is the unbiased polynomial-kernel MMD² over ``kid_subsets`` subsets of
``min(kid_subset_size, n)`` frames (both recorded). With few samples (n <= d) the Fréchet distances are
biased; their records say ``rank_deficient``. Feature extraction loads the networks once, in the calling
process.
"""

from __future__ import annotations

import warnings
from collections.abc import Mapping, Sequence
from dataclasses import dataclass

from vatools.metrics import protocols
from vatools.metrics.frechet import GaussianStats, frechet_distance, kid
from vatools.results import metric_entry
from vatools.schema import load_frame

from .base import Column, FamilyResult, MetricFamily, ScoringContext, TableLayout, metric_info, video_file_problems
from .consistency import evenly_spaced


@dataclass(frozen=True)
class VideoOptions:
    """Options of the video-quality family.

    Feature protocols and extractors (registered ``vatools.features`` names), the frames compared per
    sample, KID's subsets, the device and an evenly spaced subset size.
    """

    fid_protocol: str = protocols.default("fid")
    fvd_protocol: str = "fvd_tfhub_8f"
    fid_features: str = "fid_inception"
    fvd_features: str = "i3d_tfhub"
    frames: int = 8
    kid_subsets: int = 100
    kid_subset_size: int = 1000
    device: str = "auto"
    max_samples: int | None = None

    def __post_init__(self):
        protocols.load("fid", self.fid_protocol)
        protocols.load("fvd", self.fvd_protocol)


class VideoFamily(MetricFamily):
    """FID, KID and FVD of generated future videos against the GT future videos."""

    name = "video"
    requires = frozenset({"video"})
    Options = VideoOptions
    metric_names = ("fid", "fvd", "kid")
    layouts = (TableLayout("video", "Future-video quality", (Column("fid", "FID", 1, 1), Column("fvd", "FVD", 1, 1),
                                                             Column("kid", "KID", 1, 4))),)
    in_process = True
    max_shards = 1

    def select(self, context: ScoringContext, samples: Sequence, predictions: Mapping):
        """The samples with a predicted video and enough GT future frames, evenly thinned."""
        n = self.options.frames
        todo = [s for s in samples if predictions[s.token].video is not None and len(s.future_frames) >= n]
        if not todo:
            return f"no video predictions with {n} GT future frames"
        return evenly_spaced(todo, self.options.max_samples)

    def check(self, context: ScoringContext, samples: Sequence, predictions: Mapping) -> list:
        """Every predicted video file exists."""
        return [p for s in samples for p in video_file_problems(predictions[s.token])]

    def _extractors(self):
        from vatools import registry
        from vatools.weights import WeightsError

        o = self.options
        out, skipped = {}, {}
        for metric, factory, protocol in (("fid", o.fid_features, o.fid_protocol),
                                          ("fvd", o.fvd_features, o.fvd_protocol)):
            try:
                out[metric] = registry.features.get(factory)(protocol=protocol, device=o.device)
            except (WeightsError, ImportError) as exc:
                skipped[metric] = str(exc)
        if "fid" in skipped:
            skipped["kid"] = skipped["fid"]
        return out, skipped

    def shard(self, context: ScoringContext, samples: Sequence, predictions: Mapping) -> dict:
        """GT and generated feature statistics of ``samples`` for FID (with KID's rows) and FVD."""
        from vatools.video import load_clip
        from vatools.video_stats import feature_statistics

        frames = self.options.frames
        extractors, skipped = self._extractors()
        state: dict = {"skipped": skipped, "stats": {}, "skipped_samples": {}}
        for metric, extractor in extractors.items():
            kind = "frames" if metric == "fid" else "clips"
            gt = [(s.token, lambda s=s: [load_frame(f) for f in s.future_frames[:frames]]) for s in samples]
            fake = [(s.token, lambda s=s: load_clip(predictions[s.token].video, frames)) for s in samples]
            real = feature_statistics(gt, extractor, kind=kind, frames=frames, keep_features=metric == "fid",
                                      desc=f"{metric} GT")
            gen = feature_statistics(fake, extractor, kind=kind, frames=frames, keep_features=metric == "fid",
                                     desc=f"{metric} generated")
            state["stats"][metric] = {"real": real.stats.state_dict(), "fake": gen.stats.state_dict()}
            state["skipped_samples"][metric] = real.skipped + gen.skipped
        return state

    def merge(self, states: Sequence[dict]) -> FamilyResult:
        """FID, KID and FVD records, their protocol records and the reasons of those skipped."""
        skipped = dict(states[0]["skipped"]) if states else {}
        metrics, protocol_records = {}, {}
        for metric in ("fid", "fvd"):
            if metric in skipped:
                continue
            real, fake = self._merged(states, metric, "real"), self._merged(states, metric, "fake")
            bad = [item for state in states for item in state["skipped_samples"][metric]]
            with warnings.catch_warnings():
                warnings.simplefilter("ignore", RuntimeWarning)  # n <= d is reported in the record instead
                raw = frechet_distance(real, fake, clip=False) if min(real.n, fake.n) >= 2 else None
            value = None if raw is None else max(raw, 0.0)
            extra = {"raw_value": raw} if raw is not None and raw < 0 else {}   # round-off below 0, clipped
            unit, hib = metric_info(real, metric)
            identity = {k: real.protocol[k] for k in ("name", "version")}
            protocol_records[metric] = {**identity, "weights_sha256": real.protocol.get("weights_sha256")}
            metrics[metric] = metric_entry(value, unit=unit, higher_is_better=hib, n=real.n, protocol=identity,
                                           weights_sha256=real.protocol.get("weights_sha256"),
                                           rank_deficient=real.n <= real.dim, skipped_samples=len(bad), **extra)
            if metric == "fid":
                metrics["kid"] = self._kid(real, fake, identity)
                if metrics["kid"]["value"] is None:
                    skipped["kid"] = f"KID needs at least 2 frames per set, have {min(real.n, fake.n)}"
        return FamilyResult(metrics=metrics, protocols=protocol_records, skipped=skipped)

    @staticmethod
    def _merged(states, metric: str, which: str) -> GaussianStats:
        total = GaussianStats(keep_features=metric == "fid")
        for state in states:
            part = GaussianStats()
            part.load_state_dict(state["stats"][metric][which])
            total.merge(part)
        return total

    def _kid(self, real: GaussianStats, fake: GaussianStats, identity: dict) -> dict:
        size = min(self.options.kid_subset_size, real.n, fake.n)
        unit, hib = metric_info(real, "kid")
        if size < 2:
            return metric_entry(None, unit=unit, higher_is_better=hib, n=real.n, protocol=identity)
        mean, std = kid(real, fake, subsets=self.options.kid_subsets, subset_size=size)
        return metric_entry(mean, unit=unit, higher_is_better=hib, n=real.n, protocol=identity, std=std,
                            subset_size=size, subsets=self.options.kid_subsets, features=identity["name"])

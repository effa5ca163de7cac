"""The NAVSIM PDMS family: per-scene PDMS of the predicted 8-pose plans where the dataset supplies scenes.

The dataset provides scenes through ``loader.pdm_scene(token)`` (:class:`~vatools.loaders.base.SupportsPDMScenes`:
a raw record or a :class:`~vatools.metrics.pdms.PDMScene`, None for a sample without one, e.g. less than 5 s
of future). Plans must be 8 poses at 0.5 s in the anchor's ego frame; other shapes are an error naming the
token. The scores are means of per-scene values over the scored scenes (NAVSIM's average); NAVSIM's CSV
goes to ``tables/pdms_navsim.csv``.

Under a v2 protocol the metrics are ``epdms`` and ``epdms/<sub-score>``; EC is injected once every shard is
scored (a frame's predecessor may be scored in another shard). ``navsim_v1.x`` and ``navsim_v2_one_stage``
are scored here; the two-stage ``navsim_v2`` needs the split's synthetic follow-up scenes and mapping
(:func:`vatools.metrics.pdms.aggregate_two_stage`), which no loader provides yet, and is refused.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass

from vatools.errors import ConfigError, PredictionsFileError
from vatools.io import Problem
from vatools.loaders.base import SupportsPDMScenes
from vatools.metrics import pdms, protocols
from vatools.metrics.pdms.navsim_csv import navsim_csv
from vatools.results import metric_entry

from .base import Column, FamilyResult, MetricFamily, ScoringContext, TableLayout, metric_info

#: v1 columns in the v1 papers' order, then v2's in NAVSIM main's order; a table shows those its runs have
V2_TITLES = {"no_at_fault_collisions": "NC", "drivable_area_compliance": "DAC", "driving_direction_compliance": "DDC",
             "traffic_light_compliance": "TLC", "ego_progress": "EP", "time_to_collision_within_bound": "TTC",
             "lane_keeping": "LK", "history_comfort": "HC", "two_frame_extended_comfort": "EC"}
NAVSIM_COLUMNS = (Column("pdms/no_at_fault_collisions", "NC", 100, 1, optional=True),
                  Column("pdms/drivable_area_compliance", "DAC", 100, 1, optional=True),
                  Column("pdms/time_to_collision_within_bound", "TTC", 100, 1, optional=True),
                  Column("pdms/comfort", "C", 100, 1, optional=True),
                  Column("pdms/ego_progress", "EP", 100, 1, optional=True),
                  Column("pdms", "PDMS", 100, 1, optional=True),
                  *(Column(f"epdms/{k}", t, 100, 1, optional=True) for k, t in V2_TITLES.items()),
                  Column("epdms", "EPDMS", 100, 1, optional=True))
CSV_PATH = "tables/pdms_navsim.csv"


def plan_problems(token: str, prediction) -> list[Problem]:
    """Why ``prediction`` is not a NAVSIM plan: 8 (x, y, yaw) poses at 0.5 s (empty when it is one)."""
    t, hint = prediction.trajectory, " (score with --pdms none to skip PDMS)"
    if abs(prediction.dt_s - pdms.AGENT_FRAME_DT_S) > 1e-9 or len(t) < 8:
        return [Problem(f"PDMS needs 8 poses at 0.5 s, got {len(t)} at {prediction.dt_s} s{hint}", token=token,
                        column="trajectory")]
    if t.shape[1] != 3:
        return [Problem(f"PDMS needs headings: (x, y, yaw) poses, got (x, y) points{hint}", token=token,
                        column="trajectory")]
    return []


@dataclass(frozen=True)
class PdmsOptions:
    """``protocol``: a PDMS protocol name (``protocols/pdms/``)."""

    protocol: str = protocols.default("pdms")

    def __post_init__(self):
        record = protocols.load("pdms", self.protocol)
        if record.get("aggregation") == "two_stage":
            raise ConfigError(f"PDMS protocol {self.protocol!r} is two-stage (navhard): it needs the split's "
                              "synthetic follow-up scenes and reactive_all_mapping, which no dataset loader "
                              "provides; score navtest with navsim_v2_one_stage, or aggregate per-frame results "
                              "with vatools.metrics.pdms.aggregate_two_stage")


class PdmsFamily(MetricFamily):
    """NAVSIM PDM Score and its sub-scores (:mod:`vatools.metrics.pdms`)."""

    name = "pdms"
    requires = frozenset({"trajectory"})
    Options = PdmsOptions
    layouts = (TableLayout("navsim", "NAVSIM PDM Score and its sub-scores (x100)", NAVSIM_COLUMNS),)

    def select(self, context: ScoringContext, samples: Sequence, predictions: Mapping):
        """The samples to score, or why the dataset cannot be scored (no PDMS scenes)."""
        if not isinstance(context.loader, SupportsPDMScenes):
            return (f"dataset {context.dataset_name!r} provides no PDMS scenes (map polygons, route and GT "
                    "objects)")
        return super().select(context, samples, predictions)

    def check(self, context: ScoringContext, samples: Sequence, predictions: Mapping) -> list:
        """Plans of the samples that have a PDMS scene must be 8 (x, y, yaw) poses at 0.5 s."""
        # a loader that can say whether a scene exists without reading it (has_pdm_scene) is not read twice
        has = getattr(context.loader, "has_pdm_scene", None) or (lambda t: context.loader.pdm_scene(t) is not None)
        return [p for s in samples if has(s.token) for p in plan_problems(s.token, predictions[s.token])]

    def shard(self, context: ScoringContext, samples: Sequence, predictions: Mapping) -> dict:
        """Per-scene PDMS of ``samples`` that have a scene; the others are counted as not eligible.

        Scenes are read and scored :data:`~vatools.metrics.pdms.batch.BATCH` at a time, so a shard holds one
        batch of scenes (maps, boxes) in memory, never the whole split.
        """
        v2 = self._record().get("navsim_version", 1) == 2
        results, previous, not_eligible = [], [], []
        scenes, plans = [], []

        def flush():
            # v2 keeps each agent's 41 simulated states until EC is injected across batches and shards (merge)
            results.extend(pdms.score_scenes(scenes, plans, protocol=self.options.protocol, keep_states=v2))
            previous.extend(s.previous_token for s in scenes)
            scenes.clear()
            plans.clear()

        for s in samples:
            record = context.loader.pdm_scene(s.token)
            if record is None:
                not_eligible.append(s.token)
                continue
            p = predictions[s.token]
            problems = plan_problems(s.token, p)
            if problems:
                raise PredictionsFileError(problems[0].message, token=s.token, column="trajectory")
            scenes.append(pdms.PDMScene.coerce(record))
            plans.append(p.trajectory[:8])
            if len(scenes) == pdms.batch.BATCH:
                flush()
        flush()
        acc = pdms.PDMSAccumulator(self.options.protocol)
        acc.update(results)
        return {"state": acc.state_dict(), "results": results, "not_eligible": not_eligible, "previous": previous}

    def _record(self) -> dict:
        return protocols.load("pdms", self.options.protocol)

    def merge(self, states: Sequence[dict]) -> FamilyResult:
        """PDMS and sub-score records (means over scored scenes), per-token rows and NAVSIM's CSV."""
        results = [r for state in states for r in state["results"]]
        not_eligible = sum(len(state["not_eligible"]) for state in states)
        if not results:
            return FamilyResult(skipped={"pdms": "no sample has a PDMS scene (NAVSIM scenes need 5 s of future)"})
        record = self._record()
        acc = pdms.PDMSAccumulator(self.options.protocol)
        v2 = record.get("navsim_version", 1) == 2
        if v2:
            # EC pairs frames across shards: inject it on all results, then aggregate them
            pdms.inject_extended_comfort(results, [p for state in states for p in state["previous"]], record)
            for r in results:
                r.states = None
            acc.update(results)
        else:
            for state in states:
                part = pdms.PDMSAccumulator(self.options.protocol)
                part.load_state_dict(state["state"])
                acc.merge(part)
        agg = acc.compute()
        if agg["n_failed"]:
            detail = "; ".join(f"{r.token}: {r.error}" for r in results if not r.valid)[:500]
            raise PredictionsFileError(f"PDMS failed on {agg['n_failed']} scenes: {detail}")
        identity = protocols.identity(record)
        key = "epdms" if v2 else "pdms"
        columns = pdms.result_columns(record)[:-1]
        unit, hib = metric_info(acc, key)
        metrics = {key: metric_entry(agg["metrics"]["score"], unit=unit, higher_is_better=hib, n=agg["n_scored"],
                                     protocol=identity, not_eligible=not_eligible)}
        for name in columns:
            metrics[f"{key}/{name}"] = metric_entry(agg["metrics"][name], unit=unit, higher_is_better=hib,
                                                    n=acc.counts[name], protocol=identity)
        rows = {}
        for r in results:
            row = {key: r.score, **{f"{key}_{c}": getattr(r, c) for c in columns}, f"{key}_gate": r.gate,
                   f"{key}_collision_track": r.collision_track, f"{key}_collision_type": r.collision_type,
                   f"{key}_comfort_failed": ",".join(r.comfort_failed)}
            if v2:
                row[f"{key}_forgiven"] = None if r.forgiven is None else ",".join(r.forgiven)
            rows[r.token] = row
        protocol = {**identity, "reference": "PDM-Closed (vatools re-implementation)", "csv": CSV_PATH}
        return FamilyResult(metrics=metrics, rows=rows, protocols={"pdms": protocol},
                            files={CSV_PATH: navsim_csv(results, "v2_one_stage" if v2 else "v1")})

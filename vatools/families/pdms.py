"""The NAVSIM PDMS family: per-scene PDMS of the predicted 8-pose plans where the dataset supplies scenes.

The dataset provides scenes through ``loader.pdm_scene(token)`` (:class:`~vatools.loaders.base.SupportsPDMScenes`:
a raw record or a :class:`~vatools.metrics.pdms.PDMScene`, None for a sample without one, e.g. less than 5 s
of future). Plans must be 8 poses at 0.5 s in the anchor's ego frame; other shapes are an error naming the
token. The scores are means of per-scene values over the scored scenes (NAVSIM's average); NAVSIM's CSV
goes to ``tables/pdms_navsim.csv``.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass

from vatools.errors import PredictionsFileError
from vatools.io import Problem
from vatools.loaders.base import SupportsPDMScenes
from vatools.metrics import pdms, protocols
from vatools.metrics.pdms.navsim_csv import navsim_csv
from vatools.results import metric_entry

from .base import Column, FamilyResult, MetricFamily, ScoringContext, TableLayout, metric_info

NAVSIM_COLUMNS = (Column("pdms/no_at_fault_collisions", "NC", 100, 1),
                  Column("pdms/drivable_area_compliance", "DAC", 100, 1),
                  Column("pdms/time_to_collision_within_bound", "TTC", 100, 1), Column("pdms/comfort", "C", 100, 1),
                  Column("pdms/ego_progress", "EP", 100, 1), Column("pdms", "PDMS", 100, 1))
CSV_PATH = "tables/pdms_navsim.csv"
#: scenes simulated per batch (the simulation is vectorised over a batch)
CHUNK = 256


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
        protocols.load("pdms", self.protocol)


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
        return [p for s in samples if context.loader.pdm_scene(s.token) is not None
                for p in plan_problems(s.token, predictions[s.token])]

    def shard(self, context: ScoringContext, samples: Sequence, predictions: Mapping) -> dict:
        """Per-scene PDMS of ``samples`` that have a scene; the others are counted as not eligible."""
        scenes, plans, not_eligible = [], [], []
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
        results = []
        for i in range(0, len(scenes), CHUNK):
            results += pdms.score_scenes(scenes[i:i + CHUNK], plans[i:i + CHUNK], protocol=self.options.protocol)
        acc = pdms.PDMSAccumulator(self.options.protocol)
        acc.update(results)
        return {"state": acc.state_dict(), "results": results, "not_eligible": not_eligible}

    def merge(self, states: Sequence[dict]) -> FamilyResult:
        """PDMS and sub-score records (means over scored scenes), per-token rows and NAVSIM's CSV."""
        results = [r for state in states for r in state["results"]]
        not_eligible = sum(len(state["not_eligible"]) for state in states)
        if not results:
            return FamilyResult(skipped={"pdms": "no sample has a PDMS scene (NAVSIM scenes need 5 s of future)"})
        acc = pdms.PDMSAccumulator(self.options.protocol)
        for state in states:
            part = pdms.PDMSAccumulator(self.options.protocol)
            part.load_state_dict(state["state"])
            acc.merge(part)
        agg = acc.compute()
        if agg["n_failed"]:
            detail = "; ".join(f"{r.token}: {r.error}" for r in results if not r.valid)[:500]
            raise PredictionsFileError(f"PDMS failed on {agg['n_failed']} scenes: {detail}")
        record = protocols.load("pdms", self.options.protocol)
        identity = protocols.identity(record)
        unit, hib = metric_info(acc, "pdms")
        metrics = {"pdms": metric_entry(agg["metrics"]["score"], unit=unit, higher_is_better=hib, n=agg["n_scored"],
                                        protocol=identity, not_eligible=not_eligible)}
        for name in pdms.RESULT_COLUMNS[:-1]:
            metrics[f"pdms/{name}"] = metric_entry(agg["metrics"][name], unit=unit, higher_is_better=hib,
                                                   n=agg["n_scored"], protocol=identity)
        rows = {r.token: {"pdms": r.score, **{f"pdms_{c}": getattr(r, c) for c in pdms.RESULT_COLUMNS[:-1]},
                          "pdms_gate": r.gate, "pdms_collision_track": r.collision_track,
                          "pdms_collision_type": r.collision_type, "pdms_comfort_failed": ",".join(r.comfort_failed)}
                for r in results}
        protocol = {**identity, "reference": "PDM-Closed (vatools re-implementation)", "csv": CSV_PATH}
        return FamilyResult(metrics=metrics, rows=rows, protocols={"pdms": protocol},
                            files={CSV_PATH: navsim_csv(results)})

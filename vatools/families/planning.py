"""The open-loop planning family: L2 and collision rate under one or more :class:`PlanningConventions`.

Adapts :class:`~vatools.schema.Sample` objects to :func:`vatools.metrics.planning.per_sample_metrics`' arrays
(ego frame of the anchor, metres, radians): predicted and GT ``(N, T, 3)`` trajectories, ``(N, T)`` GT
validity and the agents' ``(N, A, T+1, ...)`` boxes, padded to the largest agent count. The first preset is
the headline protocol (``L2@1s`` …, ``l2_at_1s`` …); the others are reported as ``<preset>/L2@1s`` ….
"""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import numpy as np

from vatools.errors import DatasetError, PredictionsFileError
from vatools.io import Problem
from vatools.loaders.base import DeclaresEgoBox
from vatools.metrics import protocols
from vatools.metrics.planning import OpenLoopAccumulator, PlanningConventions, update_accumulators
from vatools.results import metric_entry

from .base import Column, FamilyResult, MetricFamily, ScoringContext, TableLayout, metric_info

PLANNING_COLUMNS = (Column("L2@1s", "L2 1s"), Column("L2@2s", "L2 2s"), Column("L2@3s", "L2 3s"),
                    Column("L2@avg", "L2 Avg."), Column("Col@1s", "Col. 1s", 100), Column("Col@2s", "Col. 2s", 100),
                    Column("Col@3s", "Col. 3s", 100), Column("Col@avg", "Col. Avg.", 100))


@dataclass(frozen=True)
class PlanningOptions:
    """``presets``: planning protocol names, the first is the headline; ``("all",)`` = every preset."""

    presets: tuple = ("vatools",)

    def __post_init__(self):
        presets = (self.presets,) if isinstance(self.presets, str) else tuple(self.presets)
        if presets == ("all",):
            presets = protocols.names("planning")
        for name in presets:
            protocols.load("planning", name)   # unknown names fail here, with a suggestion
        object.__setattr__(self, "presets", presets)


def planning_conventions(preset: str, loader=None) -> PlanningConventions:
    """The named preset; the ``vatools`` preset takes the dataset's own ego box when it declares one."""
    conv = PlanningConventions.preset(preset)
    if preset == "vatools" and isinstance(loader, DeclaresEgoBox) and loader.ego_box:
        ego = loader.ego_box
        conv = dataclasses.replace(conv, ego_length_m=ego["length_m"], ego_width_m=ego["width_m"],
                                   ego_offset_m=ego["offset_m"])
    return conv


def prediction_problems(sample, prediction, conv: PlanningConventions) -> list[Problem]:
    """Why ``prediction`` cannot be scored against ``sample`` under ``conv`` (empty when it can)."""
    p, T = prediction, conv.num_steps
    if abs(sample.trajectory_dt_s - conv.dt_s) > 1e-9:   # e.g. 0.6 s steps would be read as 0.5 s ones
        return [Problem(f"the dataset's GT steps are {sample.trajectory_dt_s:g} s; protocol {conv.name!r} scores "
                        f"{conv.dt_s:g} s steps", token=sample.token, column="trajectory_dt_s")]
    if p.trajectory is None:
        return [Problem("no trajectory", token=sample.token, column="trajectory")]
    out = []
    if abs(p.dt_s - sample.trajectory_dt_s) > 1e-9:
        out.append(Problem(f"dt_s {p.dt_s} differs from the dataset's {sample.trajectory_dt_s}", token=sample.token,
                           column="dt_s"))
    if len(p.trajectory) < T or sample.horizon < T:
        out.append(Problem(f"{min(len(p.trajectory), sample.horizon)} steps, protocol {conv.name!r} scores {T} "
                           f"(to {max(conv.horizons_s):g} s)", token=sample.token, column="trajectory"))
    return out


def stack_predictions(samples: Sequence, predictions: Mapping, conv: PlanningConventions, gt_steps: int = 0):
    """Ego-frame arrays for the metrics: pred, gt, validity, GT times, and whether all predictions have yaw.

    pred is ``(N, T, 3)``; gt ``(N, S, 3)``, validity and times ``(N, S)`` with ``S = max(T, gt_steps)``: GT
    steps past the protocol's (a timestamp protocol's lookahead) are included where a sample has them and
    invalid where it does not. A (x, y)-only prediction has NaN yaw; the flag is False when any prediction is
    one.
    """
    horizon = conv.num_steps
    S = max(horizon, gt_steps)
    pred = np.zeros((len(samples), horizon, 3))
    gt = np.zeros((len(samples), S, 3))
    valid = np.zeros((len(samples), S), bool)
    times = np.broadcast_to(conv.dt_s * np.arange(1, S + 1), (len(samples), S)).copy()
    with_yaw = True
    for i, s in enumerate(samples):
        p = predictions[s.token]
        problems = prediction_problems(s, p, conv)
        if problems and problems[0].column == "trajectory_dt_s":
            raise DatasetError(problems[0].message, token=s.token, field="trajectory_dt_s")
        if problems:
            raise PredictionsFileError(problems[0].message, token=s.token, column=problems[0].column)
        traj = p.trajectory[:horizon]
        pred[i, :, :traj.shape[1]] = traj
        if traj.shape[1] == 2:
            pred[i, :, 2] = np.nan
            with_yaw = False
        m = min(S, s.horizon)
        gt[i, :m] = s.trajectory[:m]
        valid[i, :m] = s.trajectory_valid[:m]
        times[i, :m] = s.trajectory_times_s()[:m]
    return pred, gt, valid, times, with_yaw


def agents_arrays(samples: Sequence, horizon: int) -> dict:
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


def _record(value, key: str, n: int, conv: PlanningConventions) -> dict:
    unit, hib = metric_info(OpenLoopAccumulator, key)
    return metric_entry(value, unit=unit, higher_is_better=hib, n=n, protocol=_identity(conv))


def _identity(conv: PlanningConventions) -> dict:
    return {"name": conv.name, "version": conv.version}


class PlanningFamily(MetricFamily):
    """Open-loop L2 and collision (:mod:`vatools.metrics.planning`), every preset of ``Options.presets``."""

    name = "planning"
    requires = frozenset({"trajectory"})
    Options = PlanningOptions
    layouts = (TableLayout("planning", "Open-loop planning: L2 (m) and collision rate (%)", PLANNING_COLUMNS),
               TableLayout("conventions", "One model under every planning convention it was scored with: L2 (m) "
                           "and collision rate (%)", PLANNING_COLUMNS, style="conventions"))

    def prepare(self, context: ScoringContext) -> None:
        """Resolve the presets, the ``vatools`` one with the dataset's ego box."""
        self.conventions = [planning_conventions(n, context.loader) for n in self.options.presets]

    def check(self, context: ScoringContext, samples: Sequence, predictions: Mapping) -> list:
        """Step length and step count of every prediction against the dataset and each preset."""
        seen, out = set(), []
        for s in samples:
            for c in self.conventions:
                for problem in prediction_problems(s, predictions[s.token], c):
                    if (problem.token, problem.column) not in seen:
                        seen.add((problem.token, problem.column))
                        out.append(problem)
        return out

    def shard(self, context: ScoringContext, samples: Sequence, predictions: Mapping) -> dict:
        """Every preset's accumulator state and the per-token rows of ``samples``."""
        longest = max(self.conventions, key=lambda c: c.num_steps)   # arrays long enough for every preset
        gt_steps = max(c.num_steps + c.gt_lookahead_steps for c in self.conventions)
        pred, gt, valid, times, with_yaw = stack_predictions(samples, predictions, longest, gt_steps)
        agents = agents_arrays(samples, longest.num_steps)
        accs = [OpenLoopAccumulator(c) for c in self.conventions]
        # (x, y)-only predictions: headings from the waypoints, as the conventions derive them
        per = update_accumulators(accs, pred[..., :2], gt[..., :2], valid, agents,
                                  pred_yaw=pred[..., 2] if with_yaw else None, gt_yaw=gt[..., 2],
                                  gt_times_s=times)[0]
        states = [acc.state_dict() for acc in accs]
        conv, rows = self.conventions[0], {}
        T = conv.num_steps   # the rows show the headline preset
        for i, s in enumerate(samples):
            row = {"command": s.command, "scenario": s.meta.get("scenario"), "valid_steps": int(valid[i, :T].sum()),
                   "used": bool(per["used"][i])}
            for k in range(T):
                t = f"{(k + 1) * conv.dt_s:g}s"
                row[f"l2_{t}"] = float(per["l2"][i, k])
                row[f"collision_{t}"] = bool(per["box_collision"][i, k])
                row[f"gt_collision_{t}"] = bool(per["gt_box_collision"][i, k])
            row["collision_any"] = bool(per["box_collision"][i].any())
            rows[s.token] = row
        return {"states": states, "rows": rows, "yaw_source": per["yaw_source"]}

    def merge(self, states: Sequence[dict]) -> FamilyResult:
        """Headline and secondary-preset records, per-token rows and the protocol record."""
        accs = []
        for j, c in enumerate(self.conventions):
            acc = OpenLoopAccumulator(c)
            for state in states:
                part = OpenLoopAccumulator(c)
                part.load_state_dict(state["states"][j])
                acc.merge(part)
            accs.append(acc)
        conv, summary = self.conventions[0], accs[0].compute()
        metrics = {}
        for key, value in summary.items():
            if not isinstance(value, float):
                continue
            # a mean over the horizons counts the samples of its longest horizon
            count_key = f"{key[:-len('_avg')]}_{max(conv.horizons_s):g}s" if key.endswith("_avg") else key
            metrics[key] = _record(value, key, summary["n"][count_key], conv)
        for name, value in summary["reported"].items():
            metrics[name] = _record(value, name, summary["num_used"], conv)
        protocol = {**_identity(conv), "conventions": conv.to_dict(), "num_samples": summary["num_samples"],
                    "num_used": summary["num_used"], "num_gt_collisions": summary["num_gt_collisions"],
                    "yaw_source": states[0]["yaw_source"] if states else None, "reported_as": summary["reported_as"]}
        extra = []
        for other, acc in zip(self.conventions[1:], accs[1:], strict=True):
            r = acc.compute()
            for name, value in r["reported"].items():
                metrics[f"{other.name}/{name}"] = _record(value, name, r["num_used"], other)
            extra.append({**_identity(other), "conventions": other.to_dict()})
        if extra:
            protocol["also"] = extra
        rows = {t: r for state in states for t, r in state["rows"].items()}
        return FamilyResult(metrics=metrics, rows=rows, protocols={"planning": protocol})

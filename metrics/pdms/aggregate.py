"""Across-scene PDMS aggregation: NAVSIM's mean of per-scene values over valid scenes, and its accumulator.

:class:`PDMSAccumulator` keeps, per column of the protocol's result columns (:data:`~.scene.RESULT_COLUMNS`,
or v2's :data:`~.scene.V2_RESULT_COLUMNS`), the exact sum of the valid scenes' values
(:mod:`vatools.metrics.exact_sum`) and their count (NaN skipped, as pandas' ``mean``: v2's EC is NaN for a
frame without a scored predecessor), plus the failed tokens, so shards merge to the same means in any order.
Its means are correctly rounded; NAVSIM's pandas mean may differ in the last bit (the CSV writer,
:mod:`.navsim_csv`, reproduces pandas' value instead).

:func:`aggregate_two_stage` is NAVSIM v2's two-stage (navhard) aggregation over the split's mappings.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Sequence

import numpy as np

from .. import exact_sum
from .. import protocols as protocol_files
from ..errors import MetricError
from .scene import RESULT_COLUMNS, V2_RESULT_COLUMNS, PDMSResult, result_columns


class PDMSAccumulator:
    """Streaming PDMS aggregation: ``update(results)``, ``merge``, ``compute``, ``state_dict``.

    Example:
        >>> acc = PDMSAccumulator("navsim_v1.1")
        >>> acc.update([PDMSResult("a", score=1.0, no_at_fault_collisions=1.0, drivable_area_compliance=1.0,
        ...                        ego_progress=1.0, time_to_collision_within_bound=1.0, comfort=1.0,
        ...                        driving_direction_compliance=1.0),
        ...             PDMSResult("b", valid=False, error="no map")])
        >>> acc.compute()["metrics"]["score"], acc.count, acc.failed
        (1.0, 1, ['b'])
    """

    name = "pdms"
    unit = None
    higher_is_better = True
    #: (unit, higher_is_better) by metric-key prefix: the score and every sub-score
    METRIC_INFO = {"pdms": (None, True), "epdms": (None, True)}

    def __init__(self, protocol: str = "navsim_v1.1"):
        self.protocol = protocol
        self.columns = result_columns(protocol_files.load("pdms", protocol))
        self.reset()

    def reset(self) -> None:
        """Forget every update."""
        self.sums = {c: 0 for c in self.columns}
        self.counts = {c: 0 for c in self.columns}
        self.count = 0
        self.failed: list[str] = []

    def update(self, results: Iterable[PDMSResult]) -> None:
        """Add per-scene results (failed ones are counted, never averaged; NaN cells are skipped)."""
        valid = []
        for r in results:
            if r.valid:
                valid.append(r)
            else:
                self.failed.append(r.token)
        for c in self.columns:
            values = [v for v in (getattr(r, c) for r in valid) if not math.isnan(v)]
            self.sums[c] += exact_sum.scaled(values)
            self.counts[c] += len(values)
        self.count += len(valid)

    def merge(self, other: PDMSAccumulator) -> PDMSAccumulator:
        """Add ``other``'s sums, counts and failures (same protocol only); returns ``self``."""
        if other.protocol != self.protocol:
            from ..errors import ProtocolMismatchError
            raise ProtocolMismatchError(f"cannot merge PDMS of protocol {other.protocol!r} into {self.protocol!r}")
        for c in self.columns:
            self.sums[c] += other.sums[c]
            self.counts[c] += other.counts[c]
        self.count += other.count
        self.failed += other.failed
        return self

    def compute(self) -> dict:
        """``{metrics: means per column, n_scored, n_failed, failed_tokens}``."""
        return {"metrics": {c: exact_sum.mean(self.sums[c], self.counts[c]) for c in self.columns},
                "n_scored": self.count, "n_failed": len(self.failed), "failed_tokens": sorted(self.failed)}

    def state_dict(self) -> dict:
        """The exact sums, count, failures and protocol, as JSON-safe values."""
        return {"protocol": self.protocol, "sums": dict(self.sums), "counts": dict(self.counts),
                "count": self.count, "failed": list(self.failed)}

    def load_state_dict(self, state: dict) -> None:
        """Restore :meth:`state_dict` (a state without per-column counts has no NaN cells)."""
        self.protocol = state["protocol"]
        self.columns = result_columns(protocol_files.load("pdms", self.protocol))
        self.sums = {c: int(state["sums"][c]) for c in self.columns}
        self.count = int(state["count"])
        self.counts = {c: int(state.get("counts", {}).get(c, self.count)) for c in self.columns}
        self.failed = list(state["failed"])


def aggregate(results: Sequence[PDMSResult], *, allow_missing: bool = False,
              expected: Iterable[str] | None = None,
              protocol: str = "navsim_v1.1") -> dict:
    """NAVSIM's dataset average: the mean of each per-scene column over valid scenes.

    Failed scenes (``valid=False``) and ``expected`` tokens without a result are an error unless
    ``allow_missing``, in which case they are excluded from the means (as NAVSIM does) and listed.
    """
    by_token = {r.token: r for r in results}
    missing = sorted(set(expected) - set(by_token)) if expected is not None else []
    acc = PDMSAccumulator(protocol)
    acc.update(results)
    out = acc.compute()
    if (out["n_failed"] or missing) and not allow_missing:
        detail = "; ".join(f"{r.token}: {r.error}" for r in results if not r.valid)[:500]
        raise MetricError(f"PDMS: {out['n_failed']} failed and {len(missing)} missing scenes "
                          f"(pass allow_missing to exclude them as NAVSIM does). {detail}")
    return {**out, "n_missing": len(missing), "missing_tokens": missing,
            "all_valid": not out["n_failed"] and not missing}


def column_means(rows: Sequence[dict], names: Sequence[str] = RESULT_COLUMNS) -> dict:
    """NAVSIM's average row (pandas' ``mean``): per column, the mean of the non-NaN values in row order."""
    out = {}
    for name in names:
        values = np.array([r[name] for r in rows], np.float64)
        values = values[~np.isnan(values)]
        out[name] = float(values.mean()) if len(values) else math.nan
    return out


def _weighted_means(rows: Sequence[dict], weights: Sequence[float], columns: Sequence[str]) -> dict:
    """NAVSIM's ``calculate_weighted_average_score``: ``sum(w * v) / sum(w)`` per column (NaN if no rows)."""
    if not rows:
        return {c: math.nan for c in columns}
    w = np.asarray(weights, np.float64)
    values = np.array([[r[c] for c in columns] for r in rows], np.float64)
    total = w.sum()
    if total == 0:
        return {c: math.nan for c in columns}
    return dict(zip(columns, ((values * w[:, None]).sum(axis=0) / total).tolist(), strict=True))


def _stage_two_weights(first: dict | None, followers: Sequence[dict], sigma_sq: float) -> list[float]:
    """Gaussian weights of the stage-two frames by the distance of their start to the stage-one plan's end."""
    end = (first or {}).get("plan_endpoint") or (math.nan, math.nan)
    d2 = np.array([(end[0] - (f.get("start_point") or (math.nan,) * 2)[0]) ** 2
                   + (end[1] - (f.get("start_point") or (math.nan,) * 2)[1]) ** 2 for f in followers])
    w = np.exp(-d2 / (2 * sigma_sq))
    total = w.sum()
    if np.isclose(total, 0.0) or np.isnan(total):
        return [1.0 / len(followers)] * len(followers)
    return (w / total).tolist()


def aggregate_two_stage(results: Iterable[PDMSResult], mapping: Iterable, *, sigma_sq: float = 0.1) -> dict:
    """NAVSIM v2's two-stage EPDMS (``run_pdm_score.py``: ``calculate_individual_mapping_scores``).

    ``mapping`` is the split's ``reactive_all_mapping``: ``(original token, previous token, [(now, previous)
    synthetic pairs])``. Each stage-two frame gets the weight ``exp(-d^2 / (2 sigma^2))``, ``d`` the distance
    from the stage-one frame's plan endpoint to the synthetic frame's start, normalised per group (uniform
    when the weights vanish or are NaN). Per mapping, the "now" group (the original frame and the pairs'
    first tokens) and the "previous" group each give stage-one value x weighted stage-two value; their mean
    is the mapping's score. Returns ``{combined, stage_one, stage_two}``, each the column means (NaN skipped)
    over the mappings (stage one and two over both groups of each), plus ``n_mappings`` and ``missing``
    (tokens of the mapping without a result: left out of their group, as NAVSIM's ``isin`` selection does; a
    group left empty is NaN and so skipped in the means). Failed frames (``valid=False``) stay in with NaN
    cells, which makes their group NaN, as in NAVSIM.
    """
    columns = V2_RESULT_COLUMNS
    # failed frames stay in with NaN cells (and NaN weights), as in NAVSIM's score table
    rows = {r.token: {**{c: getattr(r, c) if r.valid else math.nan for c in columns},
                      "plan_endpoint": r.plan_endpoint, "start_point": r.start_point} for r in results}
    combined, first_stage, second_stage, missing = [], [], [], set()
    count = 0
    for entry in mapping:
        try:
            original, previous, pairs = entry
        except (TypeError, ValueError):
            raise MetricError(f"two-stage mapping entries are (original, previous, [(now, previous), ...]), "
                              f"got {entry!r}") from None
        count += 1
        groups = []
        for first_token, followers in ((original, [p[0] for p in pairs]), (previous, [p[1] for p in pairs])):
            missing |= {t for t in [first_token, *followers] if t not in rows}
            first = rows.get(first_token)
            stage_one = _weighted_means([first] if first else [], [1.0], columns)
            present = [rows[t] for t in followers if t in rows]
            weights = _stage_two_weights(first, present, sigma_sq) if present else []
            stage_two = _weighted_means(present, weights, columns)
            first_stage.append(stage_one)
            second_stage.append(stage_two)
            groups.append({c: stage_one[c] * stage_two[c] for c in columns})
        combined.append({c: (groups[0][c] + groups[1][c]) / 2 for c in columns})

    return {"combined": column_means(combined, columns), "stage_one": column_means(first_stage, columns),
            "stage_two": column_means(second_stage, columns), "n_mappings": count, "missing": sorted(missing)}

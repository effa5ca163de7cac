"""Across-scene PDMS aggregation: NAVSIM's mean of per-scene values over valid scenes, and its accumulator.

:class:`PDMSAccumulator` keeps, per column of :data:`~.scene.RESULT_COLUMNS`, the exact sum of the valid scenes'
values (:mod:`vatools.metrics.exact_sum`) and their count, plus the failed tokens, so shards merge to the
same means in any order. Its means are correctly rounded; NAVSIM's pandas mean may differ in the last bit
(the CSV writer, :mod:`.navsim_csv`, reproduces pandas' value instead).
"""

from __future__ import annotations

from collections.abc import Iterable, Sequence

from .. import exact_sum
from ..errors import MetricError
from .scene import RESULT_COLUMNS, PDMSResult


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
    METRIC_INFO = {"pdms": (None, True)}

    def __init__(self, protocol: str = "navsim_v1.1"):
        self.protocol = protocol
        self.reset()

    def reset(self) -> None:
        """Forget every update."""
        self.sums = {c: 0 for c in RESULT_COLUMNS}
        self.count = 0
        self.failed: list[str] = []

    def update(self, results: Iterable[PDMSResult]) -> None:
        """Add per-scene results (failed ones are counted, never averaged)."""
        valid = []
        for r in results:
            if r.valid:
                valid.append(r)
            else:
                self.failed.append(r.token)
        for c in RESULT_COLUMNS:
            self.sums[c] += exact_sum.scaled([getattr(r, c) for r in valid])
        self.count += len(valid)

    def merge(self, other: PDMSAccumulator) -> PDMSAccumulator:
        """Add ``other``'s sums, counts and failures (same protocol only); returns ``self``."""
        if other.protocol != self.protocol:
            from ..errors import ProtocolMismatchError
            raise ProtocolMismatchError(f"cannot merge PDMS of protocol {other.protocol!r} into {self.protocol!r}")
        for c in RESULT_COLUMNS:
            self.sums[c] += other.sums[c]
        self.count += other.count
        self.failed += other.failed
        return self

    def compute(self) -> dict:
        """``{metrics: means per column, n_scored, n_failed, failed_tokens}``."""
        return {"metrics": {c: exact_sum.mean(self.sums[c], self.count) for c in RESULT_COLUMNS},
                "n_scored": self.count, "n_failed": len(self.failed), "failed_tokens": sorted(self.failed)}

    def state_dict(self) -> dict:
        """The exact sums, count, failures and protocol, as JSON-safe values."""
        return {"protocol": self.protocol, "sums": dict(self.sums), "count": self.count, "failed": list(self.failed)}

    def load_state_dict(self, state: dict) -> None:
        """Restore :meth:`state_dict`."""
        self.protocol = state["protocol"]
        self.sums = {c: int(state["sums"][c]) for c in RESULT_COLUMNS}
        self.count = int(state["count"])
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

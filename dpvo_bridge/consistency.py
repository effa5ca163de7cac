"""Video-action consistency: does a video show the ego motion a trajectory describes?

Protocol (UNIVERSE paper): run visual odometry on a video, express the reconstructed camera track on the
ground plane of the current frame (:mod:`vatools.dpvo_bridge.ground_plane`), align it to the reference
track with a 2-D similarity (Umeyama Sim(2): VO scale and heading are unknown), and report the mean L2
over the horizon. Rows of the paper's table: the GT reference (VO on the GT video vs the GT trajectory)
and each model (VO on the generated video vs the predicted trajectory).

Inputs: ``vo_xy``, ``ref_xy`` ``(N, T, 2)`` ground-plane points of the future frames k = 1..T, both
re-anchored at the current frame (x forward, y left; VO in its own units, the reference in metres);
``valid (N, T)`` optional. Exactly the given points are aligned (the shared origin is not added).

Sim(2) alone cannot tell a straight line, or a video played backwards, from the truth (a rotation by π
maps the reversed track onto the forward one; so does a rotation about the shared origin), so the
origin-anchored figure of protocol ``consistency_origin`` is a heading-fixed, scale-only fit about the
origin, ``s = max(0, Σ x·y / Σ x·x)`` (``scale_only``): the VO track's axes are the ego axes (see
``ground_plane``), so reversed or mirrored motion keeps its error. Samples whose reference has no spread
(ego stationary) are flagged and excluded from means.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import numpy as np

from vatools.metrics import exact_sum, protocols
from vatools.metrics.errors import MetricError

from .align import AlignFlag, Alignment, apply, fit, rotation_angle

#: protocol name -> alignment (``protocols/consistency/<name>.json``), the default first
PROTOCOLS = {name: protocols.load("consistency", name)["alignment"] for name in protocols.names("consistency")}


@dataclass
class ConsistencyResult:
    """Per-sample Avg. L2 ``(N,)`` (NaN where excluded), the per-point errors ``(N, T)`` and the fit."""

    per_sample: np.ndarray
    errors: np.ndarray
    s: np.ndarray
    theta: np.ndarray
    t: np.ndarray
    flags: np.ndarray
    aligned: np.ndarray
    alignment: str

    @property
    def included(self) -> np.ndarray:
        """Which samples have a finite error (the others were excluded)."""
        return np.isfinite(self.per_sample)

    @property
    def mean(self) -> float:
        """The mean over the included samples (NaN when none is)."""
        return float(np.nanmean(self.per_sample)) if self.included.any() else float("nan")


def consistency_error(vo_xy, ref_xy, alignment="sim2", valid=None) -> ConsistencyResult:
    """Align ``vo_xy`` to ``ref_xy`` per sample and return the mean L2 over the valid points.

    Example:
        >>> import numpy as np
        >>> ref = np.array([[[1.0, 0.0], [2.0, 0.1], [3.0, 0.3], [4.0, 0.6]]])
        >>> r = consistency_error(0.25 * ref, ref)            # VO in its own scale: Sim(2) forgives it
        >>> round(float(r.per_sample[0]), 9), round(float(r.s[0]), 6)
        (0.0, 4.0)
        >>> # reversed motion: the origin-anchored fit gives s = 0, the error is the mean distance from the origin
        >>> round(float(consistency_error(-ref, ref, "scale_only").per_sample[0]), 3)
        2.516
    """
    vo = np.asarray(vo_xy, np.float64)
    ref = np.asarray(ref_xy, np.float64)
    if vo.ndim == 2:
        vo, ref = vo[None], ref[None]
        valid = None if valid is None else np.asarray(valid)[None]
    if vo.shape != ref.shape or vo.ndim != 3 or vo.shape[-1] != 2:
        raise MetricError(f"vo_xy {vo.shape} and ref_xy {ref.shape} must both be (N, T, 2)")
    w = np.ones(vo.shape[:2]) if valid is None else np.asarray(valid, bool).astype(np.float64)
    if w.shape != vo.shape[:2]:
        raise MetricError(f"valid {w.shape} must have shape {vo.shape[:2]}")
    a = Alignment.parse(alignment)
    r = fit(vo, ref, a, weights=w)
    aligned = apply(np.where(w[..., None] > 0, vo, 0.0), r.s, r.R, r.t)
    err = np.where(w > 0, np.sqrt(((aligned - np.where(w[..., None] > 0, ref, 0.0)) ** 2).sum(-1)), np.nan)
    excluded = (r.flags & (AlignFlag.TOO_FEW_POINTS | AlignFlag.REFERENCE_DEGENERATE)) != 0
    with np.errstate(invalid="ignore"):
        per = np.where(excluded, np.nan, np.nanmean(np.where(w > 0, err, np.nan), axis=1))
    return ConsistencyResult(per_sample=per, errors=err, s=r.s, theta=rotation_angle(r.R), t=r.t, flags=r.flags,
                             aligned=aligned, alignment=a.value)


class ConsistencyAccumulator:
    """Streaming mean of per-sample consistency errors.

    State: the exact sum (units of 2**-1074, see :mod:`vatools.metrics.exact_sum`), the count and the
    excluded count, so merged shards give identical means.
    """

    name = "consistency"
    unit = "m"
    higher_is_better = False
    #: (unit, higher_is_better) by metric-key prefix
    METRIC_INFO = {"consistency": ("m", False)}

    def __init__(self, alignment="sim2"):
        self.alignment = Alignment.parse(alignment).value
        self.reset()

    def reset(self) -> None:
        """Forget every update."""
        self.sum = 0
        self.count = 0
        self.excluded = 0

    def update(self, vo_xy, ref_xy, valid=None) -> ConsistencyResult:
        """Add a batch of tracks; returns its per-sample result."""
        r = consistency_error(vo_xy, ref_xy, self.alignment, valid)
        ok = r.included
        self.sum += exact_sum.scaled(r.per_sample[ok])
        self.count += int(ok.sum())
        self.excluded += int((~ok).sum())
        return r

    def merge(self, other: ConsistencyAccumulator) -> ConsistencyAccumulator:
        """Add ``other``'s sums and counts (same alignment only); returns ``self``."""
        if other.alignment != self.alignment:
            raise MetricError("cannot merge consistency accumulators of different alignments")
        self.sum += other.sum
        self.count += other.count
        self.excluded += other.excluded
        return self

    def compute(self) -> float:
        """The mean consistency error over every included sample (NaN when none is)."""
        return exact_sum.mean(self.sum, self.count)

    def state_dict(self) -> dict:
        """The exact sum, counts and alignment, as JSON-safe values."""
        return {"alignment": self.alignment, "sum": self.sum, "count": self.count, "excluded": self.excluded}

    def load_state_dict(self, state: dict) -> None:
        """Restore :meth:`state_dict`."""
        self.alignment = state["alignment"]
        self.sum, self.count, self.excluded = int(state["sum"]), int(state["count"]), int(state["excluded"])


def consistency_table(runs: Mapping[str, Mapping[str, Mapping[str, float]]], *,
                      datasets: Sequence[str] | None = None, digits: int = 3) -> str:
    """The paper's table in Markdown: one row per run, one column per dataset plus Avg.

    Args:
        runs: ``{row label: {dataset: {"sim2": value, "origin": value}}}``; the GT-reference row first.
        datasets: column order (default: first-seen order).
        digits: decimals shown.

    Each cell shows the Sim(2) figure with the origin-anchored one beside it: ``0.123 / 0.456``.
    """
    if datasets is None:
        datasets = list(dict.fromkeys(d for per in runs.values() for d in per))

    def fmt(v):
        return "–" if v is None or not np.isfinite(v) else f"{v:.{digits}f}"

    header = ["", *datasets, "Avg."]
    lines = ["| " + " | ".join(header) + " |", "|" + "|".join("---" for _ in header) + "|"]
    for label, per in runs.items():
        cells = []
        for figure in ("sim2", "origin"):
            values = [per.get(d, {}).get(figure) for d in datasets]
            finite = [v for v in values if v is not None and np.isfinite(v)]
            values.append(float(np.mean(finite)) if len(finite) == len(values) and finite else None)
            cells.append(values)
        lines.append("| " + " | ".join([label, *[f"{fmt(a)} / {fmt(b)}" for a, b in zip(*cells, strict=True)]]) + " |")
    lines.append("")
    lines.append("Avg. L2 (m) after Sim(2) Umeyama alignment / after the origin-anchored, heading-fixed scale fit.")
    return "\n".join(lines)

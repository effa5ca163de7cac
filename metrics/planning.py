"""Open-loop planning metrics: per-step L2 displacement.

Inputs are ego-frame arrays (x forward, y left, metres): ``pred_xy``, ``gt_xy`` ``(N, T, 2)`` at times
``dt_s * k`` for k = 1..T, and ``gt_valid (N, T)``. Invalid steps are never scored: per-sample values are
NaN there and every mean counts only valid entries (``n`` is reported beside each value).
"""

from __future__ import annotations

import numpy as np


def _check_xy(name, arr, shape=None):
    arr = np.asarray(arr, dtype=np.float64)
    if arr.ndim != 3 or arr.shape[-1] != 2:
        raise ValueError(f"{name}: expected shape (N, T, 2), got {arr.shape}")
    if shape is not None and arr.shape != shape:
        raise ValueError(f"{name}: shape {arr.shape} does not match {shape}")
    return arr


def l2_per_step(pred_xy, gt_xy, gt_valid=None) -> np.ndarray:
    """Euclidean distance ``(N, T)`` between predicted and GT positions; NaN where ``gt_valid`` is False."""
    gt = _check_xy("gt_xy", gt_xy)
    pred = _check_xy("pred_xy", pred_xy, gt.shape)
    if not np.isfinite(pred).all():
        n, k, _ = np.argwhere(~np.isfinite(pred))[0]
        raise ValueError(f"pred_xy: non-finite value at sample {n}, step {k}")
    valid = np.ones(gt.shape[:2], bool) if gt_valid is None else np.asarray(gt_valid, bool)
    if valid.shape != gt.shape[:2]:
        raise ValueError(f"gt_valid: shape {valid.shape} does not match {gt.shape[:2]}")
    d = np.sqrt(((pred - gt) ** 2).sum(-1))
    return np.where(valid, d, np.nan)


class L2Accumulator:
    """Streaming per-step mean L2: state is per-step sums and counts (float64), merged by addition."""

    name = "l2"
    unit = "m"
    higher_is_better = False

    def __init__(self, horizon: int):
        self.horizon = int(horizon)
        self.reset()

    def reset(self) -> None:
        self.sum = np.zeros(self.horizon)
        self.count = np.zeros(self.horizon, dtype=np.int64)

    def update(self, pred_xy, gt_xy, gt_valid=None) -> np.ndarray:
        d = l2_per_step(pred_xy, gt_xy, gt_valid)
        if d.shape[1] != self.horizon:
            raise ValueError(f"expected {self.horizon} steps, got {d.shape[1]}")
        ok = np.isfinite(d)
        self.sum += np.where(ok, d, 0.0).sum(0)
        self.count += ok.sum(0)
        return d

    def merge(self, other: "L2Accumulator") -> "L2Accumulator":
        if other.horizon != self.horizon:
            raise ValueError("cannot merge accumulators of different horizons")
        self.sum += other.sum
        self.count += other.count
        return self

    def compute(self) -> np.ndarray:
        """Mean L2 per step ``(T,)``; NaN for a step no sample reaches."""
        with np.errstate(invalid="ignore", divide="ignore"):
            return np.where(self.count > 0, self.sum / np.maximum(self.count, 1), np.nan)

    def state_dict(self) -> dict:
        return {"horizon": self.horizon, "sum": self.sum.copy(), "count": self.count.copy()}

    def load_state_dict(self, state: dict) -> None:
        self.horizon = int(state["horizon"])
        self.sum = np.asarray(state["sum"], np.float64).copy()
        self.count = np.asarray(state["count"], np.int64).copy()

"""Least-squares similarity alignment of point sets (Umeyama, IEEE PAMI 13(4), 1991), batched.

Conventions: ``src`` (the estimate, e.g. a visual-odometry track) and ``dst`` (the reference) are
``(..., T, D)`` arrays with D = 2 or 3; the leading axes are a batch. The fitted transform maps the source
onto the destination, ``dst ≈ s · R @ src + t``, minimising ``Σ_i w_i ‖s R src_i + t − dst_i‖²`` with a
proper rotation (det R = +1: a mirrored estimate is never forgiven by a reflection).

- D = 2: closed form. Centre both sets, ``a = Σ w x̃·ỹ``, ``b = Σ w x̃ × ỹ``; ``θ = atan2(b, a)``,
  ``s = hypot(a, b) / Σ w ‖x̃‖²``, ``t = ȳ − s R x̄``.
- D = 3: SVD of the weighted cross-covariance ``Σ w ỹ x̃ᵀ = U D Vᵀ``, ``R = U S Vᵀ`` with
  ``S = diag(1, 1, sign(det U det V))``, ``s = tr(D S) / Σ w ‖x̃‖²``.

Degenerate inputs have a defined outcome, reported in ``flags`` (an :class:`AlignFlag` bit set per batch
element) instead of an exception; tolerances are relative to the data's own magnitude:

- fewer valid points than the alignment needs: s, R, t are NaN, ``TOO_FEW_POINTS``;
- no spread in the estimate (VO saw no motion): ``s = 0, R = I, t = mean(dst)`` (the limit of the
  least-squares problem), ``ESTIMATE_DEGENERATE``;
- no spread in the reference (ego stationary): the fit is computed but the metric says nothing,
  ``REFERENCE_DEGENERATE`` (consumers exclude such samples).

Non-finite values at weighted points and shape mismatches raise :class:`AlignmentError` (a ValueError)
naming the batch index.
"""

from __future__ import annotations

import enum
from typing import NamedTuple

import numpy as np

from vatools.metrics.errors import MetricError

REL_TOL = 1e-12


class AlignmentError(MetricError):
    """Inputs that cannot be aligned at all (shape mismatch, non-finite values, no points)."""


class AlignFlag(enum.IntFlag):
    """Why an alignment is degenerate, per sample (bit flags; 0 = a regular fit)."""
    OK = 0
    TOO_FEW_POINTS = 1
    ESTIMATE_DEGENERATE = 2
    REFERENCE_DEGENERATE = 4


class Alignment(enum.StrEnum):
    """What an alignment may change.

    ``none``: identity. ``translation``: t only. ``se``: R, t (Umeyama without scale). ``sim``: s, R, t.
    ``scale_only``: ``s = max(0, Σ w x·y / Σ w x·x)`` about the origin, R = I, t = 0 (heading and origin
    fixed: catches reversed or mirrored motion). ``origin_sim``: s and R about the origin, t = 0 (both
    tracks start at the ego origin; rotation and scale are fitted without re-centring).
    """

    NONE = "none"
    TRANSLATION = "translation"
    SE = "se"
    SIM = "sim"
    SCALE_ONLY = "scale_only"
    ORIGIN_SIM = "origin_sim"

    @classmethod
    def parse(cls, value) -> Alignment:
        """An :class:`Alignment` from itself, its value, or the ``sim2``/``sim3`` shorthands."""
        if isinstance(value, Alignment):
            return value
        aliases = {"sim2": "sim", "sim3": "sim", "se2": "se", "se3": "se", "umeyama": "sim"}
        try:
            return cls(aliases.get(str(value), str(value)))
        except ValueError:
            raise MetricError(f"unknown alignment {value!r}; expected one of {[a.value for a in cls]} "
                             "(or sim2/sim3/se2/se3)") from None


MIN_POINTS = {Alignment.NONE: 0, Alignment.TRANSLATION: 1, Alignment.SE: 2, Alignment.SIM: 2,
              Alignment.SCALE_ONLY: 1, Alignment.ORIGIN_SIM: 1}


class UmeyamaResult(NamedTuple):
    """``s (...)``, ``R (..., D, D)``, ``t (..., D)`` and ``flags (...)`` (int, :class:`AlignFlag` bits)."""

    s: np.ndarray
    R: np.ndarray
    t: np.ndarray
    flags: np.ndarray


def _prepare(src, dst, weights):
    src = np.asarray(src, np.float64)
    dst = np.asarray(dst, np.float64)
    if src.shape != dst.shape:
        raise AlignmentError(f"src {src.shape} and dst {dst.shape} must have the same shape (..., T, D)")
    if src.ndim < 2 or src.shape[-1] not in (2, 3):
        raise AlignmentError(f"expected (..., T, D) with D = 2 or 3, got {src.shape}")
    if src.shape[-2] == 0:
        raise AlignmentError("no points to align (T = 0)")
    if weights is None:
        w = np.ones(src.shape[:-1])
    else:
        w = np.asarray(weights, np.float64)
        if w.shape != src.shape[:-1]:
            raise AlignmentError(f"weights {w.shape} must have shape {src.shape[:-1]}")
        if (w < 0).any() or not np.isfinite(w).all():
            raise AlignmentError("weights must be finite and non-negative")
    used = w > 0
    bad = ~(np.isfinite(src).all(-1) & np.isfinite(dst).all(-1)) & used
    if bad.any():
        idx = np.argwhere(bad)[0]
        batch = tuple(int(i) for i in idx[:-1])
        raise AlignmentError(f"non-finite value at batch index {batch}, point {int(idx[-1])}; mask it with "
                             "weights=0 or valid=False")
    # zero out unused points so that NaN filler never reaches a sum
    src = np.where(used[..., None], src, 0.0)
    dst = np.where(used[..., None], dst, 0.0)
    return src, dst, w, used


def _spread_degenerate(centred, w, raw, used):
    """Whether the weighted spread is zero relative to the data's magnitude."""
    spread = (w * (centred ** 2).sum(-1)).sum(-1)
    scale = np.where(used, np.abs(raw).max(-1), 0.0).max(-1)
    n = used.sum(-1)
    return spread <= n * (REL_TOL * scale) ** 2, spread


def umeyama(src, dst, *, with_scale: bool = True, weights=None) -> UmeyamaResult:
    """Fit ``dst ≈ s R src + t`` for ``(..., T, D)`` point sets (see the module docstring).

    Example:
        >>> import numpy as np
        >>> src = np.array([[0.0, 0.0], [1.0, 0.0], [1.0, 2.0]])
        >>> dst = 2.0 * src @ np.array([[0.0, 1.0], [-1.0, 0.0]]) + [5.0, -1.0]   # rotated by 90 degrees
        >>> r = umeyama(src, dst)
        >>> round(float(r.s), 9), np.round(r.R, 9).tolist(), np.round(r.t, 9).tolist()
        (2.0, [[0.0, -1.0], [1.0, 0.0]], [5.0, -1.0])
    """
    return _fit(src, dst, Alignment.SIM if with_scale else Alignment.SE, weights)


def _rotation_2d(theta):
    c, s = np.cos(theta), np.sin(theta)
    return np.stack([np.stack([c, -s], -1), np.stack([s, c], -1)], -2)


def _fit(src, dst, alignment: Alignment, weights) -> UmeyamaResult:
    src, dst, w, used = _prepare(src, dst, weights)
    D = src.shape[-1]
    batch = src.shape[:-2]
    n = used.sum(-1)
    W = w.sum(-1)
    flags = np.zeros(batch, np.int64)
    eye = np.broadcast_to(np.eye(D), (*batch, D, D)).copy()
    s = np.ones(batch)
    t = np.zeros((*batch, D))
    R = eye
    too_few = n < MIN_POINTS[alignment]
    flags |= np.where(too_few, int(AlignFlag.TOO_FEW_POINTS), 0)
    with np.errstate(invalid="ignore", divide="ignore"):
        W_safe = np.where(W > 0, W, 1.0)
        mu_x = (w[..., None] * src).sum(-2) / W_safe[..., None]
        mu_y = (w[..., None] * dst).sum(-2) / W_safe[..., None]
        anchored = alignment in (Alignment.SCALE_ONLY, Alignment.ORIGIN_SIM)
        xc = src if anchored else src - mu_x[..., None, :]
        yc = dst if anchored else dst - mu_y[..., None, :]
        xc = np.where(used[..., None], xc, 0.0)
        yc = np.where(used[..., None], yc, 0.0)
        est_deg, sx = _spread_degenerate(xc, w, src, used)
        ref_deg, _ = _spread_degenerate(yc, w, dst, used)
        if alignment == Alignment.NONE:
            pass
        elif alignment == Alignment.TRANSLATION:
            t = mu_y - mu_x
        elif alignment == Alignment.SCALE_ONLY:
            s = np.maximum(0.0, (w[..., None] * xc * yc).sum((-1, -2)) / np.where(sx > 0, sx, 1.0))
        else:
            if D == 2:
                a = (w * (xc * yc).sum(-1)).sum(-1)
                b = (w * (xc[..., 0] * yc[..., 1] - xc[..., 1] * yc[..., 0])).sum(-1)
                R = _rotation_2d(np.arctan2(b, a))
                trace = np.hypot(a, b)
            else:
                cov = np.einsum("...t,...ti,...tj->...ij", w, yc, xc)
                U, d, Vt = np.linalg.svd(cov)
                sign = np.sign(np.linalg.det(U) * np.linalg.det(Vt))
                sign = np.where(sign == 0, 1.0, sign)
                S = np.ones((*batch, D))
                S[..., -1] = sign
                R = np.einsum("...ij,...j,...jk->...ik", U, S, Vt)
                trace = (d * S).sum(-1)
            if alignment in (Alignment.SIM, Alignment.ORIGIN_SIM):
                s = trace / np.where(sx > 0, sx, 1.0)
            if alignment in (Alignment.SE, Alignment.SIM):
                t = mu_y - s[..., None] * np.einsum("...ij,...j->...i", R, mu_x)
        if alignment in (Alignment.SIM, Alignment.ORIGIN_SIM, Alignment.SCALE_ONLY):
            # no motion in the estimate: the infimum of the objective is at s -> 0, t = mean(dst)
            s = np.where(est_deg, 0.0, s)
            R = np.where(est_deg[..., None, None], eye, R)
            t = np.where(est_deg[..., None], mu_y if alignment == Alignment.SIM else 0.0, t)
        flags |= np.where(est_deg & ~too_few, int(AlignFlag.ESTIMATE_DEGENERATE), 0)
        flags |= np.where(ref_deg & ~too_few, int(AlignFlag.REFERENCE_DEGENERATE), 0)
    s = np.where(too_few, np.nan, s)
    R = np.where(too_few[..., None, None], np.nan, R)
    t = np.where(too_few[..., None], np.nan, t)
    return UmeyamaResult(s, R, t, flags)


def fit(src, dst, alignment="sim", *, weights=None) -> UmeyamaResult:
    """Fit the transform of ``alignment`` (an :class:`Alignment` or its name, ``sim2``/``sim3`` accepted)."""
    return _fit(src, dst, Alignment.parse(alignment), weights)


def apply(points, s, R, t) -> np.ndarray:
    """``s R p + t`` for ``(..., T, D)`` points and per-batch ``s (...)``, ``R (..., D, D)``, ``t (..., D)``."""
    p = np.asarray(points, np.float64)
    return np.asarray(s)[..., None, None] * np.einsum("...ij,...tj->...ti", R, p) + np.asarray(t)[..., None, :]


def rotation_angle(R) -> np.ndarray:
    """Angle (radians) of ``(..., 2, 2)`` rotations."""
    R = np.asarray(R)
    return np.arctan2(R[..., 1, 0], R[..., 0, 0])

"""Least-squares similarity alignment of point sets (Umeyama, IEEE PAMI 13(4), 1991), batched.

Conventions: ``src`` (the estimate, e.g. a visual-odometry track) and ``dst`` (the reference) are
``(..., T, D)`` arrays with D = 2 or 3; the leading axes are a batch. The fitted transform maps the source
onto the destination, ``dst ≈ s · R @ src + t``, minimising ``Σ_i w_i ‖s R src_i + t − dst_i‖²`` with a
proper rotation (det R = +1: a mirrored estimate is never forgiven by a reflection).

- D = 2: closed form. Centre both sets, ``a = Σ w x̃·ỹ``, ``b = Σ w x̃ × ỹ``; ``θ = atan2(b, a)``,
  ``s = hypot(a, b) / Σ w ‖x̃‖²``, ``t = ȳ − s R x̄``.
- D = 3: SVD of the weighted cross-covariance ``C = Σ w ỹ x̃ᵀ = U D Vᵀ``, ``R = U S Vᵀ`` with
  ``S = diag(1, 1, sign(det U det V))``, ``s = tr(D S) / Σ w ‖x̃‖²``. R is computed for the whole batch at
  once (:func:`proper_rotation_3d`): in closed form from C, ``cof C`` and ``C CᵀC`` and a Newton step; where C
  is nearly degenerate (collinear points, near-reflections), by LAPACK's SVD if a pass has only a few such
  matrices and by one-sided Jacobi on ``C V`` from eigenvectors of ``CᵀC`` if it has many.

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
    """Checked float64 inputs, the weights, the used-point mask and whether every point is used.

    Without weights the finiteness check is left to the fit's passes (:func:`_fit`), which see it for free in
    the largest norms they compute anyway; with weights non-finite values at unused points are allowed and
    zeroed here.
    """
    src = np.asarray(src, np.float64)
    dst = np.asarray(dst, np.float64)
    if src.shape != dst.shape:
        raise AlignmentError(f"src {src.shape} and dst {dst.shape} must have the same shape (..., T, D)")
    if src.ndim < 2 or src.shape[-1] not in (2, 3):
        raise AlignmentError(f"expected (..., T, D) with D = 2 or 3, got {src.shape}")
    if src.shape[-2] == 0:
        raise AlignmentError("no points to align (T = 0)")
    if weights is None:
        return src, dst, None, None, True
    w = np.asarray(weights, np.float64)
    if w.shape != src.shape[:-1]:
        raise AlignmentError(f"weights {w.shape} must have shape {src.shape[:-1]}")
    if (w < 0).any() or not np.isfinite(w).all():
        raise AlignmentError("weights must be finite and non-negative")
    used = w > 0
    all_used = bool(used.all())
    if np.isfinite(src).all() and np.isfinite(dst).all():   # the common case: one pass, no copies
        return src, dst, w, used, all_used
    _check_finite(src, dst, used)
    # zero out unused points so that NaN filler never reaches a sum
    src = np.where(used[..., None], src, 0.0)
    dst = np.where(used[..., None], dst, 0.0)
    return src, dst, w, used, all_used


def _check_finite(src, dst, used=None, batch=None, offset=0):
    """Raise naming the first non-finite value at a used point of ``(..., T, D)`` inputs.

    ``batch`` and ``offset`` place a pass ``(n, T, D)`` of a flattened batch back in the caller's batch shape.
    """
    bad = ~(np.isfinite(src).all(-1) & np.isfinite(dst).all(-1))
    if used is not None:
        bad &= used
    if bad.any():
        idx = np.argwhere(bad)[0]
        where = idx[:-1] if batch is None else np.unravel_index(offset + idx[0], batch)
        raise AlignmentError(f"non-finite value at batch index {tuple(int(i) for i in where)}, point "
                             f"{int(idx[-1])}; mask it with weights=0 or valid=False")


class _NotFinite(Exception):
    """A pass's largest norm is not finite: a non-finite input, or a finite one whose square overflows."""


# The fit works on component-major arrays: points ``(D, T, n)`` and weights ``(T, n)`` for a flattened batch of
# n. Every sum then runs over a leading axis of contiguous (n,) rows; numpy reduces short trailing axes, and
# multiplies stacks of tiny matrices, many times slower.

def _component_major(x):
    """``(..., T, D)`` -> contiguous ``(D, T, n)``."""
    return np.ascontiguousarray(x.reshape(-1, *x.shape[-2:]).transpose(2, 1, 0))


def _point_major(a, part):
    """Rows ``part`` of ``(n, T)`` weights or masks as a contiguous ``(T, n_part)`` array (``None`` stays)."""
    return None if a is None else np.ascontiguousarray(a[part].T)


def _wsum(w, x):
    """``Σ_t w_t x_t``: ``(T, n)`` weights, ``(D, T, n)`` points -> ``(D, n)``; ``w=None``: unweighted."""
    return x.sum(1) if w is None else np.einsum("tn,dtn->dn", w, x)


def _wdot(w, x, y):
    """``Σ_t w_t x_t · y_t``: ``(D, T, n)`` pairs -> ``(n,)``; ``w=None``: unweighted."""
    xy = np.einsum("dtn,dtn->tn", x, y)
    return xy.sum(0) if w is None else np.einsum("tn,tn->n", w, xy)


def _largest_norm2(raw, used):
    """The largest squared norm ``max_t ‖x_t‖²`` among the used points: ``(D, T, n)`` -> ``(n,)``."""
    norm2 = np.einsum("dtn,dtn->tn", raw, raw)
    return (norm2 if used is None else np.where(used, norm2, 0.0)).max(0)


def _no_spread(spread, count, largest_norm2):
    """Whether a spread ``Σ w ‖x̃‖²`` is 0 relative to the data's magnitude (the largest norm among the used points).

    At or below ``count (1e-12 · max ‖x‖)²`` it is round-off of the centring, not motion.
    """
    return spread <= count * REL_TOL ** 2 * largest_norm2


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


# 3-vectors below are lists of three contiguous (n,) component arrays: numpy reduces tiny trailing axes slowly

def _dot(u, v):
    return u[0] * v[0] + u[1] * v[1] + u[2] * v[2]


def _cross(u, v):
    return [u[1] * v[2] - u[2] * v[1], u[2] * v[0] - u[0] * v[2], u[0] * v[1] - u[1] * v[0]]


def _normalise(v, fallback):
    """``v / ‖v‖``, or ``fallback()`` (a unit 3-vector, computed only when needed) where ``v`` vanishes."""
    n = np.sqrt(_dot(v, v))
    ok = n > 0
    if ok.all():
        inv = 1.0 / n
        return [vi * inv for vi in v]
    inv = 1.0 / np.where(ok, n, 1.0)
    return [np.where(ok, vi * inv, fi) for vi, fi in zip(v, fallback(), strict=True)]


def _any_orthogonal(u):
    """A unit vector orthogonal to unit ``u``: the axis least aligned with it, made orthogonal."""
    k = np.argmin(np.abs(np.stack(u)), 0)
    e = [(k == i).astype(np.float64) for i in range(3)]
    ue = _dot(u, e)
    return _normalise([ei - ue * ui for ei, ui in zip(e, u, strict=True)], lambda: e)


def _jacobi_rotation(app, aqq, apq):
    """``cos, sin, tan`` of the Jacobi rotation for a symmetric 2×2 block ``[[app, apq], [apq, aqq]]``.

    ``t = 2 apq sign(d) / (|d| + √(d² + 4 apq²))`` with ``d = aqq − app`` (the smaller angle, which cannot
    overflow or divide by 0): ``(c x − s y, s x + c y)`` diagonalise the block, to ``app − t apq`` and
    ``aqq + t apq``. For two columns (norms² α, β, dot product γ) the same rotation makes them orthogonal.
    """
    d = aqq - app
    apq2 = apq + apq
    t = apq2 * np.copysign(1.0, d) / (np.abs(d) + np.sqrt(d * d + apq2 * apq2) + np.finfo(np.float64).tiny)
    cs = 1.0 / np.sqrt(t * t + 1.0)
    return cs, t * cs, t


def _extreme_eigenvalues(K):
    """``(tr K / 3, λ1, λ3)``: the mean, largest and smallest eigenvalue of symmetric 3×3 entries ``K[i][j]``.

    The trigonometric solution of the characteristic cubic. The isolated eigenvalue (the one farther from the
    middle one) has absolute error ~ε‖K‖; one of a close pair loses up to half the digits (``arccos`` near ±1).
    """
    k00, k11, k22, k01, k02, k12 = K[0][0], K[1][1], K[2][2], K[0][1], K[0][2], K[1][2]
    q = (k00 + k11 + k22) / 3.0
    a, b, c = k00 - q, k11 - q, k22 - q
    off = k01 * k01 + k02 * k02 + k12 * k12
    p = np.sqrt((a * a + b * b + c * c + 2.0 * off) / 6.0)
    det = a * (b * c - k12 * k12) - k01 * (k01 * c - k12 * k02) + k02 * (k01 * k12 - b * k02)
    p3 = p * p * p
    r = np.clip(0.5 * det / np.where(p3 > 0, p3, 1.0), -1.0, 1.0)      # p = 0: K = qI
    # λ1, λ3 = q + 2p cos(φ), q + 2p cos(φ + 2π/3) with φ = arccos(r) / 3 in [0, π/3]; the second from the
    # first by the angle sum, one cosine (numpy's is slow) and a square root
    cos = np.cos(np.arccos(r) / 3.0)
    sin = np.sqrt((1.0 - cos) * (1.0 + cos))
    return q, q + (p + p) * cos, q - p * (cos + np.sqrt(3.0) * sin)


def _eigen_start(K):
    """Three orthonormal eigenvectors of ``K = CᵀC``, by decreasing eigenvalue, to start the one-sided Jacobi.

    ``K`` holds symmetric 3×3 entries ``K[i][j]`` of ``(n,)`` arrays, positive semi-definite and of order 1
    (``C`` is scaled to a largest entry of 1). One eigenvector ``v`` comes in closed form: the extreme
    eigenvalues from the trigonometric solution of the characteristic cubic (absolute error ~ε), the one
    farther from the middle eigenvalue chosen, and ``v`` the largest cross product of two rows of ``K − λI``
    (error ~ε / relative gap). A branch-free orthonormal completion of ``v`` (Duff et al., JCGT 6(1), 2017),
    turned by one Jacobi rotation that diagonalises its 2×2 block of ``K``, gives the other two. That is as
    accurate as ``K``'s eigenvectors get (three sweeps of two-sided Jacobi give the same, unsorted, in about
    1.2× the time); where eigenvalues cluster, the one-sided Jacobi sweeps once more.
    """
    k00, k11, k22, k01, k02, k12 = K[0][0], K[1][1], K[2][2], K[0][1], K[0][2], K[1][2]
    q, lam1, lam3 = _extreme_eigenvalues(K)
    lam2 = 3.0 * q - lam1 - lam3
    top = lam1 - lam2 >= lam2 - lam3              # v belongs to the largest eigenvalue, else to the smallest
    lam = np.where(top, lam1, lam3)
    r0 = [k00 - lam, k01, k02]
    r1 = [k01, k11 - lam, k12]
    r2 = [k02, k12, k22 - lam]
    best = _cross(r0, r1)
    best_n = _dot(best, best)
    for cand in (_cross(r0, r2), _cross(r1, r2)):
        cn = _dot(cand, cand)
        better = cn > best_n
        best = [np.where(better, x, y) for x, y in zip(cand, best, strict=True)]
        best_n = np.where(better, cn, best_n)
    zero = np.zeros(q.shape)
    v = _normalise(best, lambda: [zero + 1.0, zero, zero])       # K = qI: any v; e_x gives R = I for C = 0
    sz = np.copysign(1.0, v[2])
    h = -1.0 / (sz + v[2])
    g = v[0] * v[1] * h
    w1 = [1.0 + sz * v[0] * v[0] * h, sz * g, -sz * v[0]]
    w2 = [g, sz + v[1] * v[1] * h, -v[1]]
    # one Jacobi rotation diagonalises K's 2×2 block on the completion
    Kw1 = [k00 * w1[0] + k01 * w1[1] + k02 * w1[2], k01 * w1[0] + k11 * w1[1] + k12 * w1[2],
           k02 * w1[0] + k12 * w1[1] + k22 * w1[2]]
    Kw2 = [k00 * w2[0] + k01 * w2[1] + k02 * w2[2], k01 * w2[0] + k11 * w2[1] + k12 * w2[2],
           k02 * w2[0] + k12 * w2[1] + k22 * w2[2]]
    app, aqq, apq = _dot(w1, Kw1), _dot(w2, Kw2), _dot(w1, Kw2)
    cs, sn, _ = _jacobi_rotation(app, aqq, apq)
    # the rotation keeps the block's diagonal order: (c w1 − s w2, s w1 + c w2) has the larger quotient second
    # where aqq − app is positive (or +0); taken in decreasing order (the smaller one's sign flipped otherwise)
    second_larger = ~np.signbit(aqq - app)
    f1, f2 = np.where(second_larger, sn, cs), np.where(second_larger, cs, -sn)
    big = [f1 * x + f2 * y for x, y in zip(w1, w2, strict=True)]
    small = [f2 * x - f1 * y for x, y in zip(w1, w2, strict=True)]
    return [[np.where(top, x, y) for x, y in zip(v, big, strict=True)],
            [np.where(top, x, y) for x, y in zip(big, small, strict=True)],
            [np.where(top, x, y) for x, y in zip(small, v, strict=True)]]


def _sort_decreasing(keys, *columns):
    """Sort ``keys`` (three ``(n,)`` arrays) and the 3-vectors of each list in ``columns`` by decreasing key, per lane.

    Bubble passes of adjacent swaps, in place (stable: equal keys keep their order); a pass that swaps no lane
    costs one comparison.
    """
    for p, q in ((0, 1), (1, 2), (0, 1)):
        swap = keys[p] < keys[q]
        if swap.any():
            for M in columns:
                M[p], M[q] = ([np.where(swap, y, x) for x, y in zip(M[p], M[q], strict=True)],
                              [np.where(swap, x, y) for x, y in zip(M[p], M[q], strict=True)])
            keys[p], keys[q] = np.where(swap, keys[q], keys[p]), np.where(swap, keys[p], keys[q])


def proper_rotation_3d(C) -> tuple[np.ndarray, np.ndarray]:
    """The rotation ``R`` maximising ``tr(Rᵀ C)`` over SO(3) and that maximum, for ``(..., 3, 3)`` matrices.

    Equal to Umeyama's ``R = U S Vᵀ`` and ``tr(D S)`` for ``C = U D Vᵀ``: within 7e-14 of a 40-digit SVD on the
    benchmark's random and road-like matrices (LAPACK: 8e-14), and to ε of it on matrices with graded rows or
    columns; where singular values coincide — collinear points — any maximiser is as good, and this may pick
    another one than LAPACK. Matrices with ``σ2 + σ3'`` clear of 0 take the closed form of
    :func:`_rotation_in_closed_form`; the others (collinear points, ``C`` near a reflection)
    :func:`_rotation_by_svd` where a pass has few of them, else :func:`_rotation_by_jacobi`. Any finite scale of
    C works: it is scaled to a largest entry of 1 first.
    """
    C = np.asarray(C, np.float64)
    batch = C.shape[:-2]
    R, trace = _proper_rotation_entries(np.moveaxis(C.reshape(-1, 3, 3), 0, -1).copy())
    return np.moveaxis(R, -1, 0).reshape(*batch, 3, 3), trace.reshape(batch)


def _proper_rotation_entries(c):
    """:func:`proper_rotation_3d` for ``(3, 3, n)`` contiguous entries: ``R (3, 3, n)`` and the trace ``(n,)``."""
    # the rotation does not depend on C's scale: scaled to a largest entry of 1, no product over- or underflows
    scale = np.abs(c.reshape(9, -1)).max(0)
    c = c / np.where(scale > 0, scale, 1.0)         # a division: 1 / scale overflows for subnormal scales
    R, trace, regular = _rotation_in_closed_form(c)
    if not regular.all():
        rest = np.flatnonzero(~regular)
        few = len(rest) <= FEW_FOR_LAPACK
        R[..., rest], trace[rest] = (_rotation_by_svd if few else _rotation_by_jacobi)(np.take(c, rest, -1))
    return R, trace * scale


FEW_FOR_LAPACK = 128
"""Up to this many nearly degenerate matrices in a pass take LAPACK's SVD, one call of ~3 µs each, rather than
the batched Jacobi, whose ~600 numpy operations cost ~0.6 ms however few lanes they carry."""


def _rotation_by_svd(c):
    """The SVD recipe itself, ``R = U S Vᵀ`` and ``tr(D S)`` as evo computes them, for ``(3, 3, k)`` entries.

    For the closed form's few degenerate lanes: any maximiser is as good where singular values coincide, and
    ``C = 0`` gives ``R = I`` as in :func:`_rotation_by_jacobi`. A non-finite C (inputs whose products overflow)
    gives NaN, as the Jacobi does, instead of LAPACK's error.
    """
    finite = np.isfinite(c).all((0, 1))
    U, d, Vt = np.linalg.svd(np.moveaxis(np.where(finite, c, 0.0), -1, 0))
    sign = np.where(np.linalg.det(U) * np.linalg.det(Vt) < 0, -1.0, 1.0)
    U[..., 2] *= sign[:, None]
    R = np.where((d[:, :1] > 0)[..., None], U @ Vt, np.eye(3))
    trace = np.where(finite, d[:, 0] + d[:, 1] + sign * d[:, 2], np.nan)
    return np.where(finite, np.moveaxis(R, 0, -1), np.nan), trace


CLOSED_FORM_GAP = 1e-6
"""The closed form serves a matrix where ``(σ1 + σ2)(σ1 + σ3')(σ2 + σ3') > 1e-6 ‖C‖³`` (all but nearly
collinear points and near-reflections); there it is within ~1e-10 of the maximiser, close enough for one Newton
step (taken where :data:`NEWTON_GAP` asks for it) to reach it."""


def _rotation_in_closed_form(c):
    """``R (3, 3, n)``, ``tr(Rᵀ C) (n,)`` and where they hold ``(n,)``, for entries ``c (3, 3, n)`` of order 1.

    With proper ``U, V`` and signed singular values ``C = U diag(σ1, σ2, σ3') Vᵀ`` (``σ3' = sign(det C) σ3``)
    the maximiser is ``R = U Vᵀ`` and the maximum ``λ = σ1 + σ2 + σ3'``. Every signed singular value σ is a
    root of ``(x − σ1)(x − σ2)(x − σ3')(x + λ) = x⁴ − (λ² − e) x² + δ x − λ d``, with ``d = det C``,
    ``e = σ1σ2 + σ1σ3' + σ2σ3' = (λ² − ‖C‖²) / 2`` and ``δ = λe − d = (σ1 + σ2)(σ1 + σ3')(σ2 + σ3')``; so
    ``(λ² − e) σ + λ d / σ − σ³ = δ``, and as ``cof C = U diag(d / σ) Vᵀ`` and ``C CᵀC = U diag(σ³) Vᵀ``,

        ``δ R = (λ² − e) C + λ cof C − C CᵀC``.

    λ comes from invariants that keep their digits: ``‖C‖²``, ``d``, ``‖cof C‖² = Σ σi² σj²`` and the isolated
    eigenvalue of ``CᵀC`` (:func:`_extreme_eigenvalues`). Two rows of that sum, Gram-Schmidt and their cross
    product give a rotation within ~ε / (δ / ‖C‖³) of the maximiser; where that is more than a few ε
    (:data:`NEWTON_GAP`) one Newton step (:func:`_newton_step`) brings it to the accuracy of ``C``'s own terms.
    The mask is False where ``δ ≤ 1e-6 ‖C‖³`` (:data:`CLOSED_FORM_GAP`) or the Newton step does not hold.
    """
    with np.errstate(invalid="ignore", divide="ignore"):     # C = 0 and rank-deficient lanes: masked out
        K = np.einsum("kin,kjn->ijn", c, c)
        t = K[0, 0] + K[1, 1] + K[2, 2]
        q, mu1, mu3 = _extreme_eigenvalues(K)
        rows = [[c[i, 0], c[i, 1], c[i, 2]] for i in range(3)]
        cof = np.array([_cross(rows[1], rows[2]), _cross(rows[2], rows[0]), _cross(rows[0], rows[1])])
        d = _dot(rows[0], cof[0])
        e2 = np.einsum("ijn,ijn->n", cof, cof)
        # μ1 isolated: σ1 = √μ1, σ2² + σ3² = (e2 − d² / μ1) / μ1 and (σ2 + σ3')² = σ2² + σ3² + 2d / σ1
        s1 = np.sqrt(mu1)
        lam_first = s1 + np.sqrt(np.maximum((e2 - d * d / mu1) / mu1 + 2.0 * d / s1, 0.0))
        # μ3 isolated: μ1 + μ2 = ‖C‖² − μ3, σ1σ2 = √(e2 − μ3 (μ1 + μ2)), σ3' = d / (σ1σ2)
        pair = t - mu3
        s12 = np.sqrt(np.maximum(e2 - mu3 * pair, 0.0))
        lam_last = np.sqrt(pair + s12 + s12) + d / s12
        lam = np.where(mu1 + mu3 >= q + q, lam_first, lam_last)       # μ1 − μ2 ≥ μ2 − μ3: μ1 is the isolated one
        lam2 = lam * lam
        delta = (0.5 * lam * (lam2 - t) - d) / (t * np.sqrt(t))       # δ / ‖C‖³
        regular = delta > CLOSED_FORM_GAP
        lam2_e = 0.5 * (lam2 + t)                                         # λ² − e
        # rows 0 and 1 of δ R (δ > 0: normalising drops it), made orthonormal; row 2 their cross product
        g0, g1 = lam2_e * c[:2] + lam * cof[:2] - np.einsum("ikn,kjn->ijn", c[:2], K)
        g0 = [x * (1.0 / np.sqrt(_dot(g0, g0))) for x in g0]
        g01 = _dot(g0, g1)
        g1 = [y - g01 * x for x, y in zip(g0, g1, strict=True)]
        g1 = [x * (1.0 / np.sqrt(_dot(g1, g1))) for x in g1]
    R = np.array([g0, g1, _cross(g0, g1)])
    refine = np.flatnonzero(regular & (delta < NEWTON_GAP))
    if len(refine) > 0.75 * len(delta):     # the gathers would cost more than the step saves: all lanes take it
        R, trace, converged = _newton_step(R, c)
        return R, trace, regular & converged
    trace = np.einsum("ijn,ijn->n", R, c)
    if len(refine):                          # np.take keeps the lanes contiguous (c[..., refine] would not)
        R[..., refine], trace[refine], converged = _newton_step(np.take(R, refine, -1), np.take(c, refine, -1))
        regular[refine] &= converged
    return R, trace, regular


NEWTON_GAP = 0.02
"""Below ``δ / ‖C‖³ = 0.02`` the closed form's round-off (~ε ‖C‖³ / δ, up to 7e-14 measured below it) is
refined by a Newton step; above it the closed form alone is within ~1e-14 of a 40-digit SVD (measured on
random, road-like and graded matrices)."""


def _newton_step(R0, c):
    """One Newton step on SO(3) from rotations ``R0`` towards the maximiser of ``tr(Rᵀ C)``, ``(3, 3, n)`` each.

    ``R = R0 (I + [ω]×)`` with ``M = R0ᵀ C``, gradient ``w = (M21 − M12, M02 − M20, M10 − M01)`` and Hessian
    ``H = tr(M) I − (M + Mᵀ) / 2`` (eigenvalues ``σi + σj`` at the maximum), ``ω = H⁻¹ w``: from within ~1e-8
    of the maximiser it reaches the accuracy of ``C``'s own terms. Returns R, ``tr(Rᵀ C)`` and where the step
    holds (H positive definite and ``‖ω‖² ≤ ε``, so that R is orthogonal to ε).
    """
    # M = R0ᵀ C combines C's rows and keeps the digits of its columns: a matrix whose smallest row is smaller
    # than its smallest column takes the step transposed, R(Cᵀ) = R(C)ᵀ, so that graded rows keep theirs
    flip = np.einsum("ijn,ijn->in", c, c).min(0) < np.einsum("ijn,ijn->jn", c, c).min(0)
    c = np.where(flip, c.transpose(1, 0, 2), c)
    R0 = np.where(flip, R0.transpose(1, 0, 2), R0)
    M = np.einsum("kin,kjn->ijn", R0, c)
    w = (M[2, 1] - M[1, 2], M[0, 2] - M[2, 0], M[1, 0] - M[0, 1])
    trM = M[0, 0] + M[1, 1] + M[2, 2]
    h00, h11, h22 = trM - M[0, 0], trM - M[1, 1], trM - M[2, 2]
    h01, h02, h12 = -0.5 * (M[0, 1] + M[1, 0]), -0.5 * (M[0, 2] + M[2, 0]), -0.5 * (M[1, 2] + M[2, 1])
    adj = [[h11 * h22 - h12 * h12, h02 * h12 - h01 * h22, h01 * h12 - h02 * h11]]
    adj += [[adj[0][1], h00 * h22 - h02 * h02, h01 * h02 - h00 * h12]]
    adj += [[adj[0][2], adj[1][2], h00 * h11 - h01 * h01]]
    det = h00 * adj[0][0] + h01 * adj[0][1] + h02 * adj[0][2]
    with np.errstate(invalid="ignore", divide="ignore"):
        omega = [_dot(a, w) / det for a in adj]
    converged = (h00 > 0) & (adj[2][2] > 0) & (det > 0) & (_dot(omega, omega) <= np.finfo(np.float64).eps)
    # R0 (I + [ω]×): column j gains ω × e_j in R0's frame; orthogonal to |ω|² ≤ ε
    R = np.empty_like(R0)
    R[:, 0] = R0[:, 0] + omega[2] * R0[:, 1] - omega[1] * R0[:, 2]
    R[:, 1] = R0[:, 1] + omega[0] * R0[:, 2] - omega[2] * R0[:, 0]
    R[:, 2] = R0[:, 2] + omega[1] * R0[:, 0] - omega[0] * R0[:, 1]
    return np.where(flip, R.transpose(1, 0, 2), R), trM + _dot(omega, w), converged


def _rotation_by_jacobi(c):
    """:func:`proper_rotation_3d` for any ``(3, 3, n)`` entries of order 1, the closed form's degenerate lanes included.

    V holds the eigenvectors of ``CᵀC`` sorted by eigenvalue (:func:`_eigen_start`); ``B = C V`` has orthogonal
    columns ``d_i u_i`` (made orthogonal to ε by one-sided Jacobi); U comes from Gram-Schmidt on the two largest
    and ``u3 = u1 × u2``, so U is proper and ``u3 · b3 = ±d3`` carries the sign S. Vanishing columns
    (rank-deficient C) get any orthogonal completion; C = 0 gives R = I.
    """
    K = [[None] * 3 for _ in range(3)]
    for i in range(3):
        for j in range(i, 3):
            K[i][j] = K[j][i] = c[0, i] * c[0, j] + c[1, i] * c[1, j] + c[2, i] * c[2, j]
    vec = _eigen_start(K)
    # CᵀC squares C's condition number; one-sided Jacobi on B = C V (rotating pairs of columns of B, and of V
    # with them, until the columns are orthogonal) brings V to the accuracy of C's own terms. From eigenvectors
    # of K one sweep usually suffices; sweeps go on until every pair was orthogonal to 8ε (the round-off of the
    # dot product itself) before its rotation.
    B = [[c[r, 0] * v[0] + c[r, 1] * v[1] + c[r, 2] * v[2] for r in range(3)] for v in vec]
    eps = np.finfo(np.float64).eps
    for _ in range(6):
        orthogonal = True
        lam = [_dot(b, b) for b in B]      # the column norms, kept up to date through the sweep's rotations
        for p, q in ((0, 1), (0, 2), (1, 2)):
            alpha, beta, gamma = lam[p], lam[q], _dot(B[p], B[q])
            # orthogonal to round-off (|γ| ≤ 8ε √(αβ), squared), or one column is round-off itself (rank-deficient
            # C: any angle will do), which is tested only where the first test fails somewhere
            near = gamma * gamma <= 64 * eps * eps * (alpha * beta)
            pair_orthogonal = bool(near.all()) or bool(
                (near | (np.minimum(alpha, beta) <= 64 * eps * eps * np.maximum(alpha, beta))).all())
            orthogonal &= pair_orthogonal
            if pair_orthogonal:     # the rotation would move round-off only
                continue
            cs, sn, t = _jacobi_rotation(alpha, beta, gamma)
            for M in (B, vec):
                mp, mq = M[p], M[q]
                M[p] = [cs * x - sn * y for x, y in zip(mp, mq, strict=True)]
                M[q] = [sn * x + cs * y for x, y in zip(mp, mq, strict=True)]
            tg = t * gamma                 # the rotated columns' norms: α - tγ and β + tγ
            lam[p], lam[q] = alpha - tg, beta + tg
        if orthogonal:                     # a sweep without rotations: lam holds the columns' exact norms
            break
    else:
        lam = [_dot(b, b) for b in B]
    _sort_decreasing(lam, vec, B)       # the start's order, unless a rotation swapped two columns somewhere
    (v1, v2, v3), (b1, b2, b3) = vec, B
    u1 = _normalise(b1, lambda: [np.ones(c.shape[-1]), np.zeros(c.shape[-1]), np.zeros(c.shape[-1])])
    u1b2 = _dot(u1, b2)
    r2 = [b2[i] - u1b2 * u1[i] for i in range(3)]
    # b2 no more than round-off of b1 (rank-1 C): the residual's direction is noise, possibly along u1
    noise = lam[1] <= 64 * eps * eps * lam[0]
    if noise.any():
        r2 = [np.where(noise, a, x) for a, x in zip(_any_orthogonal(u1), r2, strict=True)]
    u2 = _normalise(r2, lambda: _any_orthogonal(u1))
    u3 = _cross(u1, u2)
    proper = np.sign(_dot(v1, _cross(v2, v3)))             # det V = ±1: use -v3 where V is a reflection
    proper[proper == 0] = 1.0
    u3p = [proper * x for x in u3]
    R = np.empty((3, 3, c.shape[-1]))
    for i in range(3):
        for j in range(3):
            R[i, j] = u1[i] * v1[j] + u2[i] * v2[j] + u3p[i] * v3[j]
    return R, _dot(u1, b1) + _dot(u2, b2) + _dot(u3p, b3)


CHUNK = 4096
"""Most trajectories per pass of the fit: a pass's arrays then stay in cache (10,000 x 8 Sim(3) back to back:
medians of 7.8-9.4 ms in three passes, against 10.8-13.8 ms in one; passes of 2,000 or 5,000 are no faster,
far smaller ones pay numpy's per-call cost more often)."""


def _fit(src, dst, alignment: Alignment, weights) -> UmeyamaResult:
    src, dst, w, used, all_used = _prepare(src, dst, weights)
    batch, (T, D) = src.shape[:-2], src.shape[-2:]
    src, dst = src.reshape(-1, T, D), dst.reshape(-1, T, D)
    w = None if w is None else w.reshape(-1, T)                # None selects the unweighted (faster) sums
    used = None if used is None else used.reshape(-1, T)
    n = src.shape[0]
    s, R, t, flags = np.empty(n), np.empty((n, D, D)), np.empty((n, D)), np.empty(n, np.int64)
    passes = max(1, -(-n // CHUNK))                  # ceil: equal passes of at most CHUNK
    size = max(1, -(-n // passes))
    for lo in range(0, n, size):
        part = slice(lo, lo + size)
        columns = (_point_major(w, part), _point_major(used, part), all_used, alignment)
        try:
            ps, pR, pt, pflags = _fit_columns(src[part], dst[part], *columns, check_finite=w is None)
        except _NotFinite:
            _check_finite(src[part], dst[part], batch=batch, offset=lo)
            # all finite: values beyond 1e154, whose squares overflow
            ps, pR, pt, pflags = _fit_columns(src[part], dst[part], *columns, check_finite=False)
        s[part], R[part], t[part], flags[part] = ps, np.moveaxis(pR, -1, 0), pt.T, pflags
    return UmeyamaResult(s.reshape(batch), R.reshape(*batch, D, D), t.reshape(*batch, D), flags.reshape(batch))


def _fit_columns(src, dst, w, used, all_used, alignment, check_finite):
    """The fit for a pass of points ``src, dst (n, T, D)``, with weights and used mask ``(T, n)``.

    The points are copied to component-major ``(D, T, n)`` arrays and centred in place. With ``check_finite``
    it raises :class:`_NotFinite` where the largest norm of a used point is not finite (NaN and infinity
    propagate into it: no extra pass over the points).

    Returns ``s (n,)``, ``R (D, D, n)``, ``t (D, n)`` and the flags ``(n,)``.
    """
    x, y = _component_major(src), _component_major(dst)
    D, T, n = x.shape
    count = used.sum(0) if used is not None else np.full(n, T)
    W = w.sum(0) if w is not None else count.astype(np.float64)
    eye = np.eye(D)[..., None]
    s = np.ones(n)
    t = np.zeros((D, n))
    R = np.broadcast_to(eye, (D, D, n))
    too_few = count < MIN_POINTS[alignment]
    flags = np.where(too_few, int(AlignFlag.TOO_FEW_POINTS), 0)
    with np.errstate(invalid="ignore", divide="ignore"):
        W_safe = np.where(W > 0, W, 1.0)
        mu_x = _wsum(w, x) / W_safe
        mu_y = _wsum(w, y) / W_safe
        largest_x, largest_y = _largest_norm2(x, used), _largest_norm2(y, used)
        if check_finite and not (np.isfinite(largest_x).all() and np.isfinite(largest_y).all()):
            raise _NotFinite
        if alignment not in (Alignment.SCALE_ONLY, Alignment.ORIGIN_SIM):    # the anchored fits keep the origin
            x -= mu_x[:, None]
            y -= mu_y[:, None]
            if not all_used:     # unused points stay 0: every sum below is weighted, so they add nothing
                x *= used
                y *= used
        sx = _wdot(w, x, x)
        est_deg = _no_spread(sx, count, largest_x)
        ref_deg = _no_spread(_wdot(w, y, y), count, largest_y)
        if alignment == Alignment.NONE:
            pass
        elif alignment == Alignment.TRANSLATION:
            t = mu_y - mu_x
        elif alignment == Alignment.SCALE_ONLY:
            s = np.maximum(0.0, _wdot(w, x, y) / np.where(sx > 0, sx, 1.0))
        else:
            wy = y if w is None else y * w
            if D == 2:
                a = _wdot(None, wy, x)
                b = np.einsum("tn,tn->n", x[0], wy[1]) - np.einsum("tn,tn->n", x[1], wy[0])
                theta = np.arctan2(b, a)
                cos, sin = np.cos(theta), np.sin(theta)
                R = np.stack([np.stack([cos, -sin]), np.stack([sin, cos])])
                trace = np.hypot(a, b)
            else:
                C = np.einsum("itn,jtn->ijn", wy, x)     # C = Σ w ỹ x̃ᵀ
                del x, y, wy                               # the rotation's arrays then stay in cache
                R, trace = _proper_rotation_entries(C)
            if alignment in (Alignment.SIM, Alignment.ORIGIN_SIM):
                s = trace / np.where(sx > 0, sx, 1.0)
            if alignment in (Alignment.SE, Alignment.SIM):
                t = mu_y - s * np.einsum("ijn,jn->in", R, mu_x)
        if alignment in (Alignment.SIM, Alignment.ORIGIN_SIM, Alignment.SCALE_ONLY) and est_deg.any():
            # no motion in the estimate: the infimum of the objective is at s -> 0, t = mean(dst)
            s = np.where(est_deg, 0.0, s)
            R = np.where(est_deg, eye, R)
            t = np.where(est_deg, mu_y if alignment == Alignment.SIM else 0.0, t)
        flags |= np.where(est_deg & ~too_few, int(AlignFlag.ESTIMATE_DEGENERATE), 0)
        flags |= np.where(ref_deg & ~too_few, int(AlignFlag.REFERENCE_DEGENERATE), 0)
    if too_few.any():
        s = np.where(too_few, np.nan, s)
        R = np.where(too_few, np.nan, R)
        t = np.where(too_few, np.nan, t)
    return s, R, t, flags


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

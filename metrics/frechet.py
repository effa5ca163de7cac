"""Mergeable Gaussian feature statistics, the Fréchet distance (FID/FVD) and the kernel inception distance.

``GaussianStats`` keeps float64 sufficient statistics: the count ``n``, the mean and the centred second
moment ``M2 = Σ (x - mean)(x - mean)ᵀ``. Batches and shards merge with the pairwise (Chan et al.) update
``M2 = M2_a + M2_b + δ δᵀ n_a n_b / n`` (δ = mean_b - mean_a), which stays accurate where raw sums of
squares cancel. The covariance is ``M2 / (n - 1)`` (unbiased, as numpy's ``np.cov`` and pytorch-fid).

Interchange: pytorch-fid and clean-fid save ``mu`` and ``sigma`` only. :meth:`GaussianStats.load` reads such
a file as *foreign* statistics (``foreign=True``: mean and covariance, no count, no protocol), which compare
but never merge; :meth:`GaussianStats.save` with ``format="pytorch-fid"`` writes one.

Fréchet distance between N(μ1, Σ1) and N(μ2, Σ2):
``‖μ1 - μ2‖² + tr Σ1 + tr Σ2 - 2 tr (Σ1^½ Σ2 Σ1^½)^½``. The trace term is the nuclear norm ‖F2ᵀ F1‖_*
for any factors ``Σi = Fi Fiᵀ``: the eigenvalues of ``Σ1^½ Σ2 Σ1^½`` are those of ``Σ1 Σ2 = F1 F1ᵀ F2 F2ᵀ``,
which are those of ``(F2ᵀ F1)ᵀ (F2ᵀ F1)``, the squared singular values of ``F2ᵀ F1``. No complex ``sqrtm``, no
``eps`` retry, no square root of a matrix (see :func:`trace_sqrt_product`).

Threads: every heavy step is one LAPACK/BLAS call on the whole matrix, run on the BLAS library's thread pool
(the OpenBLAS that scipy's and numpy's wheels each bundle: ``OPENBLAS_NUM_THREADS``, else one thread per core;
the trace term's products and decompositions use scipy's); nothing here spawns threads.
"""

from __future__ import annotations

import json
import math
import os
import warnings

import numpy as np
import scipy.linalg

from .errors import MetricError, ProtocolMismatchError


class GaussianStats:
    """Streaming mean and covariance of feature vectors (float64); ``update``, ``merge``, ``save``/``load``.

    Args:
        dim: the feature dimension (default: fixed by the first ``update``).
        protocol: what the features are: ``name`` and ``version`` of the FID/FVD protocol and the feature
            network's ``weights_sha256`` (the identity :meth:`merge`, :func:`frechet_distance` and :func:`kid`
            compare), plus free-form metadata saved with the statistics (dataset, split, …).
        keep_features: also keep every feature row (what :func:`kid` needs; memory grows with n).
    """

    name = "gaussian_stats"
    #: (unit, higher_is_better) of the distances computed from these statistics
    METRIC_INFO = {"fid": (None, False), "fvd": (None, False), "kid": (None, False)}

    def __init__(self, dim: int | None = None, *, protocol: dict | None = None, keep_features: bool = False):
        self.n = 0
        self.dim = dim
        self.mean: np.ndarray = np.zeros(dim or 0)
        self.m2: np.ndarray = np.zeros((dim or 0, dim or 0))
        self.protocol = dict(protocol or {})
        self.keep_features = bool(keep_features)
        self._rows: list[np.ndarray] = []
        #: mean and covariance read from another tool's file: no count (``n`` is 0), so nothing merges
        self.foreign = False

    def _init(self, dim: int) -> None:
        self.dim = dim
        self.mean = np.zeros(dim)
        self.m2 = np.zeros((dim, dim))

    @property
    def identity(self) -> tuple:
        """``(name, version, weights_sha256)`` of the protocol; statistics combine only with equal identities."""
        return tuple(self.protocol.get(k) for k in IDENTITY_KEYS)

    @property
    def features(self) -> np.ndarray:
        """``(n, d)`` feature rows (only with ``keep_features``)."""
        if not self.keep_features:
            raise MetricError("these statistics keep no feature rows (create them with keep_features=True)")
        return np.concatenate(self._rows) if self._rows else np.zeros((0, self.dim or 0))

    def update(self, features) -> GaussianStats:
        """Add a batch ``(B, d)`` of features."""
        x = np.asarray(features, np.float64)
        if x.ndim != 2:
            raise MetricError(f"features: expected (B, d), got {x.shape}")
        if not np.isfinite(x).all():
            raise MetricError("features: non-finite values")
        if self.dim is None:
            self._init(x.shape[1])
        if x.shape[1] != self.dim:
            raise MetricError(f"features: dimension {x.shape[1]}, the statistics have {self.dim}")
        if len(x) == 0:
            return self
        if self.keep_features:
            self._rows.append(x.copy())
        other = GaussianStats(self.dim)
        other.n = len(x)
        other.mean = x.mean(0)
        xc = x - other.mean
        other.m2 = xc.T @ xc
        return self._merge_moments(other)

    def _merge_moments(self, other: GaussianStats) -> GaussianStats:
        if other.n == 0:
            return self
        if self.n == 0:
            self.n, self.mean, self.m2 = other.n, other.mean.copy(), other.m2.copy()
            return self
        n = self.n + other.n
        delta = other.mean - self.mean
        self.mean = self.mean + delta * (other.n / n)
        self.m2 = self.m2 + other.m2 + np.outer(delta, delta) * (self.n * other.n / n)
        self.n = n
        return self

    def merge(self, other: GaussianStats) -> GaussianStats:
        """Merge ``other`` into these statistics in place; returns ``self``.

        Raises:
            ProtocolMismatchError: the two carry different protocols (an empty, unlabelled ``GaussianStats()``
                takes the other's).
            MetricError: either side is foreign (a ``mu``/``sigma`` file has no count to weight a merge).
        """
        if self.foreign or other.foreign:
            raise MetricError("cannot merge statistics read from a mu/sigma file (pytorch-fid, clean-fid): they "
                              "carry no sample count")
        if other.n == 0 and other.dim is None and not other.protocol:
            return self
        if self.n == 0 and self.dim is None and not self.protocol:
            self.protocol = dict(other.protocol)
        check_same_protocol(self, other, "merge")
        if other.dim is None:
            return self
        if self.dim is None:
            self._init(other.dim)
        if other.dim != self.dim:
            raise MetricError(f"cannot merge statistics of dimension {other.dim} into {self.dim}")
        if self.keep_features:
            self._rows.append(other.features)
        return self._merge_moments(other)

    @property
    def cov(self) -> np.ndarray:
        """The unbiased covariance ``M2 / (n - 1)`` (the stored covariance of foreign statistics)."""
        if self.foreign:
            return self.m2
        if self.n < 2:
            raise MetricError(f"a covariance needs at least 2 samples, have {self.n}")
        return self.m2 / (self.n - 1)

    def state_dict(self) -> dict:
        """``n``, ``dim``, ``mean``, ``m2``, the protocol (and the feature rows when kept)."""
        state = {"n": self.n, "dim": self.dim, "mean": self.mean, "m2": self.m2, "protocol": dict(self.protocol),
                 "keep_features": self.keep_features}
        if self.keep_features:
            state["features"] = self.features
        return state

    def load_state_dict(self, state: dict) -> None:
        """Restore :meth:`state_dict` (arrays or the nested lists JSON turns them into)."""
        dim = state.get("dim")
        self.n, self.dim = 0, dim
        self.protocol = dict(state.get("protocol") or {})
        self.keep_features = bool(state.get("keep_features", False))
        self._rows = []
        self._init(dim or 0)
        self.dim = dim
        self.n = int(state["n"])
        if dim is not None:
            self.mean = np.asarray(state["mean"], np.float64).reshape(dim)
            self.m2 = np.asarray(state["m2"], np.float64).reshape(dim, dim)
        if self.keep_features and self.n and dim is not None:
            self._rows = [np.asarray(state["features"], np.float64).reshape(self.n, dim)]

    def save(self, path, *, format: str = "vatools") -> None:
        """Write the statistics to an ``.npz`` file, atomically.

        ``format="vatools"``: ``n``, ``mean``, ``m2`` and the protocol metadata (JSON), mergeable and checked on
        use. ``"pytorch-fid"``: ``mu`` and ``sigma`` only, what pytorch-fid's and clean-fid's
        ``calculate_frechet_distance`` read (count and protocol are lost). Foreign statistics always save so.
        """
        import io
        import tempfile

        if self.dim is None:
            raise MetricError("empty statistics: nothing to save")
        if format not in ("vatools", "pytorch-fid"):
            raise MetricError(f"unknown statistics format {format!r}; expected 'vatools' or 'pytorch-fid'")
        buf = io.BytesIO()
        if format == "pytorch-fid" or self.foreign:
            np.savez(buf, mu=self.mean, sigma=self.cov)
        else:
            np.savez(buf, n=np.int64(self.n), mean=self.mean, m2=self.m2,
                     protocol=np.frombuffer(json.dumps(self.protocol, sort_keys=True).encode(), np.uint8))
        path = os.fspath(path)
        fd, tmp = tempfile.mkstemp(dir=os.path.dirname(os.path.abspath(path)), suffix=".tmp")
        with os.fdopen(fd, "wb") as f:
            f.write(buf.getvalue())
        os.replace(tmp, path)

    @classmethod
    def load(cls, path) -> GaussianStats:
        """Statistics saved by :meth:`save`, or a pytorch-fid / clean-fid ``mu``/``sigma`` file.

        The latter are read as foreign statistics (see the module docstring). Numpy arrays only, no pickle.
        """
        with np.load(path, allow_pickle=False) as z:
            if {"mu", "sigma"} <= set(z.files) and "n" not in z.files:
                return cls._foreign(path, z["mu"], z["sigma"])
            missing = {"n", "mean", "m2"} - set(z.files)
            if missing:
                raise MetricError(f"{path}: neither a vatools statistics file (missing {sorted(missing)}) nor a "
                                  f"pytorch-fid/clean-fid one (mu, sigma); it holds {sorted(z.files)}")
            mean, m2 = z["mean"], z["m2"]
            if mean.ndim != 1 or m2.shape != (mean.size, mean.size) or z["n"].shape != ():
                raise MetricError(f"{path}: inconsistent statistics (mean {mean.shape}, m2 {m2.shape})")
            if not (np.isfinite(mean).all() and np.isfinite(m2).all()) or int(z["n"]) < 0:
                raise MetricError(f"{path}: the statistics hold non-finite values or a negative count")
            out = cls(int(mean.shape[0]))
            out.n, out.mean, out.m2 = int(z["n"]), mean.astype(np.float64), m2.astype(np.float64)
            if "protocol" in z.files:
                out.protocol = json.loads(z["protocol"].tobytes().decode())
        return out


    @classmethod
    def _foreign(cls, path, mu, sigma) -> GaussianStats:
        mu = np.asarray(mu, np.float64).reshape(-1)
        sigma = np.asarray(sigma, np.float64)
        if sigma.shape != (mu.size, mu.size):
            raise MetricError(f"{path}: sigma {sigma.shape} does not match mu {mu.shape}")
        if not (np.isfinite(mu).all() and np.isfinite(sigma).all()):
            raise MetricError(f"{path}: mu or sigma holds non-finite values")
        out = cls(mu.size)
        out.mean, out.m2, out.foreign = mu, sigma, True
        return out


#: the protocol keys that identify what statistics describe
IDENTITY_KEYS = ("name", "version", "weights_sha256")


def describe_protocol(protocol: dict) -> str:
    """``fid_clean v1, weights 1a2b3c4d5e6f…`` (or ``no protocol``) for messages."""
    if not any(protocol.get(k) is not None for k in IDENTITY_KEYS):
        return "no protocol"
    sha = protocol.get("weights_sha256")
    return (f"{protocol.get('name')} v{protocol.get('version')}"
            + (f", weights {sha[:12]}…" if sha else ", weights unknown"))


def check_same_protocol(a: GaussianStats, b: GaussianStats, action: str) -> None:
    """Raise :class:`ProtocolMismatchError` naming both when ``a`` and ``b`` describe different features."""
    if a.identity != b.identity:
        raise ProtocolMismatchError(f"cannot {action} statistics of {describe_protocol(a.protocol)} with "
                                    f"statistics of {describe_protocol(b.protocol)}; compute both under one "
                                    "protocol and one set of weights")


def _factor(sigma: np.ndarray) -> tuple[np.ndarray, bool]:
    """A factor ``U`` with ``Uᵀ U = sigma``, and whether it is the (upper-triangular) Cholesky factor.

    Only the lower triangle of ``sigma`` is read (what LAPACK's Cholesky and symmetric eigensolvers do), so an
    input symmetric up to round-off needs no symmetrising copy. A positive definite covariance gets its
    Cholesky factor, from the Fortran-ordered view of its C-ordered transpose (its lower triangle is that
    view's upper one: no transposing copy, half the time of ``scipy.linalg.cholesky``). A singular one
    (n <= d samples, constant features) has none; it gets ``(V_r diag(√w_r))ᵀ`` over the eigenvalues above the
    round-off floor ``d · ε · max w`` (``r × d``): the eigenvalues below it are indistinguishable from 0, and
    keeping their noisy square roots (each ~1e-8 of the scale) is what biases the usual closed forms.
    """
    u, info = scipy.linalg.lapack.dpotrf(np.ascontiguousarray(sigma).T, lower=0, clean=1)
    if info == 0:
        return u, True
    w, v = np.linalg.eigh(sigma, UPLO="L")
    keep = w > len(w) * np.finfo(np.float64).eps * max(w[-1], 0.0)
    return (v[:, keep] * np.sqrt(w[keep])).T, False


TRACE_RTOL = 1e-9
"""The default error bound, relative to the trace term, below which its eigenvalue paths are accepted (the
distance's error is at most twice the trace term's)."""


def _roots_with_bounds(lam: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``√λ`` for the ascending eigenvalues of a Gram matrix and a bound on each root's error.

    The computed eigenvalues lie within ``δ = ε ‖G‖`` of the true ones (LAPACK Users' Guide's approximate
    error bound for symmetric eigenvalues), so each root lies within ``max(√(λ+δ) - √λ, √λ - √(λ-δ)⁺)``.
    """
    lam = np.clip(lam, 0.0, None)
    root = np.sqrt(lam)
    delta = np.finfo(np.float64).eps * float(lam[-1])
    # the differences of roots written without cancellation: √(λ±δ) - √λ = ±δ / (√(λ±δ) + √λ)
    with np.errstate(divide="ignore", invalid="ignore"):
        down = np.where(lam > delta, delta / (root + np.sqrt(np.clip(lam - delta, 0.0, None))), root)
    return root, np.maximum(delta / (np.sqrt(lam + delta) + root), down)


def trace_sqrt_product(sigma1, sigma2, *, rtol: float = TRACE_RTOL) -> float:
    """``tr (Σ1^½ Σ2 Σ1^½)^½`` for symmetric positive semi-definite ``Σ1``, ``Σ2``: the nuclear norm ‖F2ᵀ F1‖_*.

    ``Σi = Uiᵀ Ui`` with ``Ui`` the Cholesky factor (an eigen-factor for a singular matrix, see
    :func:`_factor`), so ``Fi = Uiᵀ``. The singular values ``σ`` of ``M = U1 U2ᵀ``, the transpose of ``F2ᵀ F1``,
    come from one symmetric tridiagonal reduction while their error bound stays below ``rtol`` of the sum:

    1. ``λ = σ²``, the eigenvalues of ``MᵀM`` (values only, the cheapest dense decomposition): each within
       ``ε ‖MᵀM‖``, so the small ``σ`` are noise once the product's condition number nears ~1e5-1e8 (see
       :func:`_roots_with_bounds`);
    2. then the fewest small ``σ`` that bring the bound below ``rtol`` are recomputed from ``M`` itself, as the
       singular values of ``M Q`` for the invariant subspace ``Q`` of those eigenvalues (eigenvectors of the
       same reduction): accurate to the square of the subspace's residual (see :func:`_refined_smallest`);
    3. otherwise the singular values of ``M``, each accurate to ``ε ‖M‖``.

    Like LAPACK's, the bounds are those of the computed products; the products' own round-off is not in them
    (the tests hold the result to 50-digit and singular-value references at 1e-12). On d = 2048 (see
    ``benchmarks/frechet_bench.py``) path 1 takes 0.75-1.1 s, path 2 about a tenth of a second more and
    path 3 about 1.4 s more.
    """
    if not rtol >= 0.0:
        raise MetricError(f"rtol must be a non-negative number, got {rtol!r}")
    # far from unit scale, scaled by even powers of two (exact): products and Grams stay within the float range
    (s1, e1), (s2, e2) = (_unit_scaled(np.asarray(s, np.float64)) for s in (sigma1, sigma2))
    return float(np.ldexp(_trace_sqrt_product_unit(s1, s2, rtol), (e1 + e2) // 2))


def _unit_scaled(sigma: np.ndarray) -> tuple[np.ndarray, int]:
    """``sigma / 2^e`` and ``e``: even, bringing the largest diagonal entry near 1 where it lies beyond 2^±100.

    Elsewhere ``e = 0`` and no copy is made (a scaled copy would cost a tenth of the whole computation).
    """
    top = float(np.max(np.diagonal(sigma))) if sigma.size else 0.0
    if not (top > 0 and math.isfinite(top)) or abs(math.log2(top)) <= 100:
        return sigma, 0
    e = 2 * round(math.log2(top) / 2)
    return np.ldexp(sigma, -e), e


def _trace_sqrt_product_unit(s1: np.ndarray, s2: np.ndarray, rtol: float) -> float:
    """:func:`trace_sqrt_product` of covariances scaled near unit diagonals."""
    (u1, tri1), (u2, tri2) = _factor(s1), _factor(s2)
    if u1.shape[0] == 0 or u2.shape[0] == 0:
        return 0.0
    blas, lapack = scipy.linalg.blas, scipy.linalg.lapack
    if tri1 and tri2:   # both Cholesky: a triangular product, half the flops
        m = blas.dtrmm(1.0, u2, u1, side=1, lower=0, trans_a=1)
    else:
        m = u1 @ u2.T
        m = m if m.shape[0] >= m.shape[1] else m.T   # the same singular values; the Gram of the smaller side
    n = m.shape[1]
    lwork = int(lapack.dsytrd_lwork(n, lower=1)[0])
    reflectors, diag, off, tau, _ = lapack.dsytrd(blas.dsyrk(1.0, m, trans=1, lower=1), lower=1, lwork=lwork,
                                                  overwrite_a=1)
    lam = scipy.linalg.eigvalsh_tridiagonal(diag, off, lapack_driver="sterf", check_finite=False)
    root, bound = _roots_with_bounds(lam)
    total = float(root.sum())
    if bound.sum() <= rtol * total:
        return total
    refined = _refined_smallest(m, (reflectors, diag, off, tau), lam, root, bound, rtol)
    if refined is not None:
        return refined
    return float(scipy.linalg.svdvals(m, check_finite=False).sum())


def _refined_smallest(m: np.ndarray, reduction: tuple, lam: np.ndarray, root: np.ndarray, bound: np.ndarray,
                      rtol: float) -> float | None:
    """The sum of ``M``'s singular values with the ``k`` smallest recomputed by Rayleigh-Ritz on ``M`` itself.

    ``reduction`` is ``dsytrd``'s (lower) tridiagonal reduction of ``G = MᵀM``, ``lam`` its ascending
    eigenvalues, their roots and the roots' bounds. ``k`` is the widest eigenvalue gap just beyond the fewest small
    roots whose recomputation leaves the others' bounds within 0.9 of the budget ``rtol · Σσ``.

    With ``Q`` an orthonormal basis of those ``k`` eigenvectors, ``B = M Q`` and ``R = Mᵀ B - Q BᵀB``, the
    squared singular values of ``B`` (the Ritz values of ``MᵀM`` on ``Q``) lie within ``‖R‖² / δ`` of its
    ``k`` smallest eigenvalues, ``δ`` their distance from the rest of the spectrum (the quadratic residual
    bound for symmetric matrices). The residual is that of the exact ``MᵀM``, ~ε‖G‖, not the Gram's
    round-off, so the bound is typically 1e-4 of the budget. ``None`` where it does not fit, or where ``k``
    would reach half the size (the singular values of ``M`` then cost no more).
    """
    n, eps = len(lam), np.finfo(np.float64).eps
    budget = rtol * root.sum()
    tail = np.append(np.cumsum(bound[::-1])[::-1], 0.0)          # tail[k]: the bound of roots k, k+1, …
    fewest = int(np.argmax(tail <= 0.9 * budget))
    if fewest == 0 or fewest >= n // 2:
        return None
    # a split a little further if the spectrum has a wider gap there (the Ritz bound falls with the gap)
    widest = min(n // 2, fewest + fewest // 4 + 8)
    k = fewest + int(np.argmax(lam[fewest:widest + 1] - lam[fewest - 1:widest]))
    blas, (reflectors, diag, off, tau) = scipy.linalg.blas, reduction
    try:
        _, z = scipy.linalg.eigh_tridiagonal(diag, off, select="i", select_range=(0, k - 1),
                                             check_finite=False, lapack_driver="stebz")
    except np.linalg.LinAlgError:
        return None
    # back to G's basis: Q = diag(1, Q') with Q' the QR-style reflectors below the subdiagonal (LAPACK dormtr);
    # a workspace below k·nb + the block reflector's 65·64 would drop dormqr to its unblocked, 5× slower loop
    z[1:], _, info = scipy.linalg.lapack.dormqr("L", "N", _below_subdiagonal(reflectors), tau, z[1:],
                                                lwork=64 * k + 65 * 64)
    if info != 0:
        return None
    # the eigenvectors are orthogonal to round-off: one Cholesky QR step makes them orthonormal
    q = blas.dtrsm(1.0, scipy.linalg.cholesky(blas.dsyrk(1.0, z, trans=1), check_finite=False), z, side=1)
    b = blas.dgemm(1.0, m, q)
    # R = MᵀB - Q BᵀB; its Frobenius norm bounds the spectral one (scipy's BLAS throughout: numpy's own thread
    # pool, idle until here, would wake up cold)
    ritz = blas.dgemm(1.0, b, b, trans_a=1)
    residual = float(np.linalg.norm(blas.dgemm(1.0, m, b, trans_a=1) - blas.dgemm(1.0, q, ritz)))
    sigma = scipy.linalg.svd(b, compute_uv=False, check_finite=False, lapack_driver="gesvd")   # descending
    gap = lam[k] - eps * lam[-1] - residual - float(sigma[0]) ** 2    # δ: the rest lies above λ_k - ε‖G‖ - ‖R‖
    if not gap > 0:
        return None
    shift = residual * residual / gap                               # the bound on each σ² of B
    with np.errstate(divide="ignore", invalid="ignore"):
        sigma_bound = np.minimum(np.sqrt(shift), shift / sigma) + eps * float(sigma[0])
    total = float(sigma.sum() + root[k:].sum())
    if sigma_bound.sum() + tail[k] > rtol * total:
        return None
    return total


def _below_subdiagonal(reflectors: np.ndarray) -> np.ndarray:
    """``reflectors[1:, :-1]`` as a Fortran-ordered array, moved within ``reflectors``' own memory (overwritten).

    LAPACK takes the block only as a contiguous array; a fresh 8 (n-1)² byte copy costs 10-90 ms at n = 2048
    in page faults alone, the in-place move of its columns (each to a lower address) about 5 ms.
    """
    n = reflectors.shape[0]
    flat = reflectors.ravel(order="F")      # a view: the reduction's matrix is Fortran-ordered
    for j in range(n - 1):
        flat[j * (n - 1):(j + 1) * (n - 1)] = flat[j * n + 1:(j + 1) * n]
    return flat[:(n - 1) ** 2].reshape((n - 1, n - 1), order="F")


def frechet_distance_from_moments(mu1, sigma1, mu2, sigma2, *, clip: bool = True,
                                  rtol: float = TRACE_RTOL) -> float:
    """Fréchet distance between two Gaussians given by mean vectors and covariance matrices.

    A distance is never negative: round-off below 0 (a few 1e-12 of the traces, more with rank-deficient
    covariances) is clipped to 0 unless ``clip=False`` asks for the raw value. ``rtol`` bounds the trace
    term's error relative to itself (see :func:`trace_sqrt_product`).
    """
    mu1, mu2 = np.asarray(mu1, np.float64), np.asarray(mu2, np.float64)
    s1, s2 = np.asarray(sigma1, np.float64), np.asarray(sigma2, np.float64)
    if mu1.shape != mu2.shape or s1.shape != s2.shape or s1.shape != (mu1.size, mu1.size):
        raise MetricError(f"shape mismatch: mu {mu1.shape}/{mu2.shape}, sigma {s1.shape}/{s2.shape}")
    for name, value in (("mu1", mu1), ("sigma1", s1), ("mu2", mu2), ("sigma2", s2)):
        if not np.isfinite(value).all():
            raise MetricError(f"{name} holds non-finite values: statistics of broken features")
    diff = mu1 - mu2
    raw = float(diff @ diff + np.trace(s1) + np.trace(s2) - 2.0 * trace_sqrt_product(s1, s2, rtol=rtol))
    return max(raw, 0.0) if clip else raw


def frechet_distance(a: GaussianStats, b: GaussianStats, *, clip: bool = True, rtol: float = TRACE_RTOL) -> float:
    """Fréchet distance between two :class:`GaussianStats` (warns when n <= d: rank-deficient covariance).

    Example:
        >>> import numpy as np
        >>> x = np.random.default_rng(0).normal(size=(500, 3))
        >>> a, b = GaussianStats().update(x), GaussianStats().update(x + [1.0, 0.0, 0.0])
        >>> round(frechet_distance(a, b), 6)                  # a shifted mean: |mu_a - mu_b|^2 = 1
        1.0

    Raises:
        ProtocolMismatchError: ``a`` and ``b`` carry different protocols or weights.
    """
    check_same_protocol(a, b, "compare")
    if a.n == b.n and np.array_equal(a.mean, b.mean) and np.array_equal(a.m2, b.m2):
        return 0.0   # identical statistics: exactly 0, not the round-off of the square roots
    for name, s in (("a", a), ("b", b)):
        if s.dim is not None and not s.foreign and s.n <= s.dim:
            warnings.warn(f"statistics {name} have n = {s.n} <= d = {s.dim}: the covariance is rank-deficient and "
                          "the distance is biased (use more samples)", RuntimeWarning, stacklevel=2)
    return frechet_distance_from_moments(a.mean, a.cov, b.mean, b.cov, clip=clip, rtol=rtol)


def kid(features_a, features_b, *, subsets: int = 100, subset_size: int = 1000, seed: int = 0) -> tuple[float, float]:
    """Kernel inception distance: unbiased MMD² with the kernel ``(x·y / d + 1)³``, mean and std over subsets.

    ``features_a``/``features_b`` are ``(n, d)`` arrays or :class:`GaussianStats` created with
    ``keep_features=True`` (whose protocols must match). ``subset_size`` larger than either set is refused:
    subsets would repeat the whole set and the std would be meaningless.
    """
    if isinstance(features_a, GaussianStats) or isinstance(features_b, GaussianStats):
        if not (isinstance(features_a, GaussianStats) and isinstance(features_b, GaussianStats)):
            raise MetricError("kid: pass two feature arrays or two GaussianStats, not one of each")
        check_same_protocol(features_a, features_b, "compare")
        features_a, features_b = features_a.features, features_b.features
    x = np.asarray(features_a, np.float64)
    y = np.asarray(features_b, np.float64)
    if x.ndim != 2 or y.ndim != 2 or x.shape[1] != y.shape[1]:
        raise MetricError(f"features must be (n, d) with the same d, got {x.shape} and {y.shape}")
    m = int(subset_size)
    if m < 2:
        raise MetricError(f"KID needs subsets of at least 2 samples, got subset_size {subset_size}")
    if m > len(x) or m > len(y):
        raise MetricError(f"KID subset_size {m} exceeds the sets ({len(x)} and {len(y)} samples); use "
                          f"subset_size <= {min(len(x), len(y))}")
    d = x.shape[1]
    rng = np.random.default_rng(seed)
    values = []
    for _ in range(subsets):
        xs = x[rng.choice(len(x), m, replace=False)]
        ys = y[rng.choice(len(y), m, replace=False)]
        kxx = (xs @ xs.T / d + 1) ** 3
        kyy = (ys @ ys.T / d + 1) ** 3
        kxy = (xs @ ys.T / d + 1) ** 3
        mmd = ((kxx.sum() - np.trace(kxx)) + (kyy.sum() - np.trace(kyy))) / (m * (m - 1)) - 2 * kxy.mean()
        values.append(mmd)
    return float(np.mean(values)), float(np.std(values))

"""Mergeable Gaussian feature statistics, the Fréchet distance (FID/FVD) and the kernel inception distance.

``GaussianStats`` keeps float64 sufficient statistics: the count ``n``, the mean and the centred second
moment ``M2 = Σ (x - mean)(x - mean)ᵀ``. Batches and shards merge with the pairwise (Chan et al.) update
``M2 = M2_a + M2_b + δ δᵀ n_a n_b / n`` (δ = mean_b - mean_a), which stays accurate where raw sums of
squares cancel. The covariance is ``M2 / (n - 1)`` (unbiased, as numpy's ``np.cov`` and pytorch-fid).

Fréchet distance between N(μ1, Σ1) and N(μ2, Σ2):
``‖μ1 - μ2‖² + tr Σ1 + tr Σ2 - 2 tr (Σ1^½ Σ2 Σ1^½)^½``. The trace term is computed with symmetric
eigendecompositions only (``Σ1^½`` by ``eigh``, then the eigenvalues of the symmetric PSD matrix
``Σ1^½ Σ2 Σ1^½``), clipping round-off negatives at 0 — no complex ``sqrtm``, no ``eps`` retry.
"""

from __future__ import annotations

import json
import os
import warnings

import numpy as np


class GaussianStats:
    """Streaming mean and covariance of feature vectors (float64); ``update``, ``merge``, ``save``/``load``.

    Args:
        protocol: free-form metadata saved with the statistics (protocol name, weights hash, …).
    """

    def __init__(self, dim: int | None = None, *, protocol: dict | None = None):
        self.n = 0
        self.dim = dim
        self.mean = None if dim is None else np.zeros(dim)
        self.m2 = None if dim is None else np.zeros((dim, dim))
        self.protocol = dict(protocol or {})

    def _init(self, dim: int) -> None:
        self.dim = dim
        self.mean = np.zeros(dim)
        self.m2 = np.zeros((dim, dim))

    def update(self, features) -> "GaussianStats":
        """Add a batch ``(B, d)`` of features."""
        x = np.asarray(features, np.float64)
        if x.ndim != 2:
            raise ValueError(f"features: expected (B, d), got {x.shape}")
        if not np.isfinite(x).all():
            raise ValueError("features: non-finite values")
        if self.dim is None:
            self._init(x.shape[1])
        if x.shape[1] != self.dim:
            raise ValueError(f"features: dimension {x.shape[1]}, the statistics have {self.dim}")
        if len(x) == 0:
            return self
        other = GaussianStats(self.dim)
        other.n = len(x)
        other.mean = x.mean(0)
        xc = x - other.mean
        other.m2 = xc.T @ xc
        return self._merge_moments(other)

    def _merge_moments(self, other: "GaussianStats") -> "GaussianStats":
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

    def merge(self, other: "GaussianStats") -> "GaussianStats":
        """Merge ``other`` into these statistics in place; returns ``self``."""
        if other.dim is None:
            return self
        if self.dim is None:
            self._init(other.dim)
        if other.dim != self.dim:
            raise ValueError(f"cannot merge statistics of dimension {other.dim} into {self.dim}")
        return self._merge_moments(other)

    @property
    def cov(self) -> np.ndarray:
        if self.n < 2:
            raise ValueError(f"a covariance needs at least 2 samples, have {self.n}")
        return self.m2 / (self.n - 1)

    def state_dict(self) -> dict:
        return {"n": self.n, "mean": self.mean, "m2": self.m2, "protocol": self.protocol}

    def save(self, path) -> None:
        """Write ``n``, ``mean``, ``m2`` and the protocol metadata (JSON) to an ``.npz`` file, atomically."""
        import io
        import tempfile

        if self.dim is None:
            raise ValueError("empty statistics: nothing to save")
        buf = io.BytesIO()
        np.savez(buf, n=np.int64(self.n), mean=self.mean, m2=self.m2,
                 protocol=np.frombuffer(json.dumps(self.protocol, sort_keys=True).encode(), np.uint8))
        path = os.fspath(path)
        fd, tmp = tempfile.mkstemp(dir=os.path.dirname(os.path.abspath(path)), suffix=".tmp")
        with os.fdopen(fd, "wb") as f:
            f.write(buf.getvalue())
        os.replace(tmp, path)

    @classmethod
    def load(cls, path) -> "GaussianStats":
        with np.load(path, allow_pickle=False) as z:
            missing = {"n", "mean", "m2"} - set(z.files)
            if missing:
                raise ValueError(f"{path}: not a vatools statistics file (missing {sorted(missing)})")
            out = cls(int(z["mean"].shape[0]))
            out.n, out.mean, out.m2 = int(z["n"]), z["mean"].astype(np.float64), z["m2"].astype(np.float64)
            if "protocol" in z.files:
                out.protocol = json.loads(z["protocol"].tobytes().decode())
        return out


def _sqrt_psd(sigma: np.ndarray) -> np.ndarray:
    w, v = np.linalg.eigh((sigma + sigma.T) / 2)
    return (v * np.sqrt(np.clip(w, 0.0, None))) @ v.T


def frechet_distance_from_moments(mu1, sigma1, mu2, sigma2) -> float:
    """Fréchet distance between two Gaussians given by mean vectors and covariance matrices."""
    mu1, mu2 = np.asarray(mu1, np.float64), np.asarray(mu2, np.float64)
    s1, s2 = np.asarray(sigma1, np.float64), np.asarray(sigma2, np.float64)
    if mu1.shape != mu2.shape or s1.shape != s2.shape or s1.shape != (mu1.size, mu1.size):
        raise ValueError(f"shape mismatch: mu {mu1.shape}/{mu2.shape}, sigma {s1.shape}/{s2.shape}")
    root1 = _sqrt_psd(s1)
    inner = root1 @ s2 @ root1
    eig = np.linalg.eigvalsh((inner + inner.T) / 2)
    tr_sqrt = np.sqrt(np.clip(eig, 0.0, None)).sum()
    diff = mu1 - mu2
    return float(diff @ diff + np.trace(s1) + np.trace(s2) - 2.0 * tr_sqrt)


def frechet_distance(a: GaussianStats, b: GaussianStats) -> float:
    """Fréchet distance between two :class:`GaussianStats` (warns when n <= d: rank-deficient covariance)."""
    for name, s in (("a", a), ("b", b)):
        if s.dim is not None and s.n <= s.dim:
            warnings.warn(f"statistics {name} have n = {s.n} <= d = {s.dim}: the covariance is rank-deficient and "
                          "the distance is biased (use more samples)", RuntimeWarning, stacklevel=2)
    return frechet_distance_from_moments(a.mean, a.cov, b.mean, b.cov)


def kid(features_a, features_b, *, subsets: int = 100, subset_size: int = 1000, seed: int = 0) -> tuple[float, float]:
    """Kernel inception distance: unbiased MMD² with the kernel ``(x·y / d + 1)³``, mean and std over subsets."""
    x = np.asarray(features_a, np.float64)
    y = np.asarray(features_b, np.float64)
    if x.ndim != 2 or y.ndim != 2 or x.shape[1] != y.shape[1]:
        raise ValueError(f"features must be (n, d) with the same d, got {x.shape} and {y.shape}")
    m = min(subset_size, len(x), len(y))
    if m < 2:
        raise ValueError("KID needs at least 2 samples per set")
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

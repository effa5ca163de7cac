"""Our Fréchet distance vs the scipy sqrtm formula (pytorch-fid's), d = 2048, n = 5,000 per set, one run.

    python benchmarks/frechet_bench.py [--n 5000] [--d 2048]

Prints both times, the speed ratio and the relative difference of the values (target: >= 5x, <= 1e-6).
"""

import argparse
import time

import numpy as np
import scipy.linalg

from vatools.metrics.frechet import frechet_distance_from_moments


def scipy_formula(mu1, s1, mu2, s2):
    diff = mu1 - mu2
    covmean = scipy.linalg.sqrtm(s1 @ s2)
    if not np.isfinite(covmean).all():
        offset = np.eye(len(s1)) * 1e-6
        covmean = scipy.linalg.sqrtm((s1 + offset) @ (s2 + offset))
    return float(diff @ diff + np.trace(s1) + np.trace(s2) - 2 * np.trace(covmean.real))


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--n", type=int, default=5000)
    ap.add_argument("--d", type=int, default=2048)
    args = ap.parse_args()
    rng = np.random.default_rng(0)
    # features with a realistic, decaying spectrum (ReLU-pooled CNN features are strongly correlated)
    basis = rng.normal(size=(args.d, args.d)) / np.sqrt(args.d)
    scales = 1.0 / np.arange(1, args.d + 1) ** 0.5
    x = (rng.normal(size=(args.n, args.d)) * scales) @ basis
    y = (rng.normal(size=(args.n, args.d)) * scales * 1.05) @ basis + 0.01
    mu1, s1, mu2, s2 = x.mean(0), np.cov(x, rowvar=False), y.mean(0), np.cov(y, rowvar=False)
    t0 = time.perf_counter()
    ours = frechet_distance_from_moments(mu1, s1, mu2, s2)
    t_ours = time.perf_counter() - t0
    t0 = time.perf_counter()
    ref = scipy_formula(mu1, s1, mu2, s2)
    t_ref = time.perf_counter() - t0
    print(f"d = {args.d}, n = {args.n}: ours {t_ours:.2f} s, scipy sqrtm {t_ref:.2f} s, ratio {t_ref / t_ours:.1f}x; "
          f"values {ours:.9g} vs {ref:.9g} (relative difference {abs(ours - ref) / abs(ref):.1e})")


if __name__ == "__main__":
    main()

"""Fréchet distance, d = 2048, n = 5,000 per set: vatools vs pytorch-fid's and torchmetrics' own functions.

    python benchmarks/frechet_bench.py [--n 5000] [--d 2048] [--repeats 3]

Peers, each its own code where it installs (skipped with the reason where it does not):
  pytorch-fid  ``pytorch_fid.fid_score.calculate_frechet_distance`` (scipy ``sqrtm`` of Σ1 Σ2). Its modules
               import torchvision for the image loader and the Inception network only; where torchvision is
               absent (its wheels pull the CUDA build of torch) a stand-in whose every attribute is an empty
               class lets the pure numpy/scipy function import.
  torchmetrics ``torchmetrics.image.fid._compute_fid`` on float64 tensors (``eigvals`` of Σ1 Σ2), the path
               ``FrechetInceptionDistance.compute`` takes.
Install them with ``pip install --no-deps pytorch-fid torchmetrics lightning-utilities`` beside torch.

``vatools rtol=1e-6`` accepts the trace term's fast eigenvalue path up to a bound of 1e-6 of the term (the
default, 1e-9, takes the second eigenvalue path, or the singular values, beyond it).

Two covariance spectra: features with a decaying spectrum on an orthogonal basis (condition number ~1e4,
like pooled CNN features) and the same on a random Gaussian basis (condition number ~3e9, whose product
Σ1 Σ2 sits near 1/ε, where vatools takes the small singular values from the inverse product). Interleaved
runs, each timed call in its own forked process right after an untimed one of the same case (see
``_compare.compare``), medians of ``--repeats`` with min-max and CPU time; values compared with the 1e-6 goal.
"""

import argparse
import sys
import types

import numpy as np
from _compare import compare, describe, threads_note

from vatools.metrics.frechet import frechet_distance_from_moments


class _StandIn(types.ModuleType):
    """Any attribute is another stand-in module; called or subclassed it acts as an empty class."""

    def __getattr__(self, name):
        if name.startswith("__"):
            raise AttributeError(name)
        return type(name, (), {}) if name[:1].isupper() else _StandIn(f"{self.__name__}.{name}")


def peers():
    found, skipped = {}, {}
    try:
        import torch
        from torchmetrics.image.fid import _compute_fid

        def torchmetrics_fid(m1, s1, m2, s2):
            t = [torch.from_numpy(a) for a in (m1, s1, m2, s2)]
            return float(_compute_fid(*t))
        found["torchmetrics"] = torchmetrics_fid
    except ImportError as e:
        skipped["torchmetrics"] = str(e)
    try:
        try:
            import torchvision  # noqa: F401
        except ImportError:
            sys.modules["torchvision"] = _StandIn("torchvision")
            sys.modules["torchvision.transforms"] = _StandIn("torchvision.transforms")
        from pytorch_fid.fid_score import calculate_frechet_distance
        for name in ("torchvision", "torchvision.transforms"):   # the stand-in served the import only
            if isinstance(sys.modules.get(name), _StandIn):
                del sys.modules[name]
        found["pytorch-fid"] = lambda m1, s1, m2, s2: float(calculate_frechet_distance(m1, s1, m2, s2))
    except ImportError as e:
        skipped["pytorch-fid"] = str(e)
    return found, skipped


def moments(n, d, orthogonal, seed=0):
    rng = np.random.default_rng(seed)
    basis = rng.normal(size=(d, d)) / np.sqrt(d)
    if orthogonal:
        basis = np.linalg.qr(basis)[0]
    scales = 1.0 / np.arange(1, d + 1) ** 0.5
    x = (rng.normal(size=(n, d)) * scales) @ basis
    y = (rng.normal(size=(n, d)) * scales * 1.05) @ basis + 0.01
    return x.mean(0), np.cov(x, rowvar=False), y.mean(0), np.cov(y, rowvar=False)


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--n", type=int, default=5000)
    ap.add_argument("--d", type=int, default=2048)
    ap.add_argument("--repeats", type=int, default=3)
    args = ap.parse_args()
    found, skipped = peers()
    print(f"Fréchet distance, d = {args.d}, n = {args.n}; {threads_note()}")
    for name, why in skipped.items():
        print(f"  {name}: skipped ({why})")
    for label, orthogonal in (("condition ~1e4", True), ("condition ~3e9", False)):
        m = moments(args.n, args.d, orthogonal)
        cases = {"vatools": lambda m=m: frechet_distance_from_moments(*m),
                 "vatools rtol=1e-6": lambda m=m: frechet_distance_from_moments(*m, rtol=1e-6)}
        cases.update({name: (lambda fn=fn, m=m: fn(*m)) for name, fn in found.items()})
        res = compare(cases, repeats=args.repeats, isolate=True)
        ours = res["vatools"]
        print(f"  {label}: vatools {describe(ours)}, value {ours['value']:.10g}")
        fast = res["vatools rtol=1e-6"]
        rel = abs(fast["value"] - ours["value"]) / abs(ours["value"])
        print(f"    {'rtol=1e-6':12s} {describe(fast)}: value {fast['value']:.10g}, relative difference {rel:.1e}")
        for name in found:
            r = res[name]
            rel = abs(r["value"] - ours["value"]) / abs(ours["value"])
            print(f"    {name:12s} {describe(r)}: vatools is {r['median'] / ours['median']:.1f}x faster "
                  f"(CPU {r['cpu_median'] / ours['cpu_median']:.1f}x), with rtol=1e-6 "
                  f"{r['median'] / fast['median']:.1f}x; value {r['value']:.10g}, relative difference {rel:.1e}")


if __name__ == "__main__":
    main()

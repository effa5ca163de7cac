"""The demo's FID/FVD check: does the metric move the right way on the synthetic benchmark?

Two sets of GT future videos from different test samples give the baseline distance; the same videos
blurred and with added noise (a stand-in for a weak generator) must score worse.
"""

from __future__ import annotations

import cv2
import numpy as np

from .schema import load_frame


def degrade(frames: np.ndarray, seed: int = 0) -> np.ndarray:
    """Gaussian blur (sigma 2.5 px) plus noise (sigma 12 grey levels): a blurry, noisy generator."""
    rng = np.random.default_rng(seed)
    out = np.stack([cv2.GaussianBlur(f, (0, 0), 2.5) for f in frames]).astype(np.float32)
    return np.clip(out + rng.normal(0, 12, out.shape), 0, 255).astype(np.uint8)


def video_quality_check(samples, *, clips_per_set: int = 8, device: str = "auto") -> dict:
    """``{"fid": (baseline, degraded), "fvd": (...)}``; raises WeightsError when weights are missing."""
    import warnings

    from .features import fid_inception, i3d_tfhub
    from .metrics.frechet import GaussianStats, frechet_distance

    full = [s for s in samples if len(s.future_frames) >= 8][: 2 * clips_per_set]
    if len(full) < 2 * clips_per_set:
        raise ValueError(f"need {2 * clips_per_set} samples with 8 future frames, have {len(full)}")
    clips = [np.stack([load_frame(f) for f in s.future_frames[:8]]) for s in full]
    set_a, set_b = clips[:clips_per_set], clips[clips_per_set:]
    bad = [degrade(c, i) for i, c in enumerate(set_a)]
    out = {}
    for name, extractor, as_clip in (("fid", fid_inception(device=device), False),
                                     ("fvd", i3d_tfhub(protocol="fvd_tfhub_8f", device=device), True)):
        stats = []
        for group in (set_a, set_b, bad):
            s = GaussianStats()
            for c in group:
                s.update(extractor(c[None] if as_clip else c))
            stats.append(s)
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", RuntimeWarning)  # few samples: n <= d, said in the demo output
            out[name] = (frechet_distance(stats[0], stats[1]), frechet_distance(stats[0], stats[2]))
    return out

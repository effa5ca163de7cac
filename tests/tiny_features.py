"""A tiny, deterministic feature extractor for the FID/FVD/KID wiring tests (the real networks take minutes).

It follows the real extractors' contract: the protocol's own preprocessing (resize mode and size from the
protocol file), then a fixed random projection of a 12 x 12 average-pooled image to 16 features (FID) or of
the clip's mean and mean absolute frame difference to 32 features (FVD), in float64.
"""

from __future__ import annotations

import numpy as np
import torch
import torch.nn.functional as F

from vatools.metrics import protocols
from vatools.metrics.resize import preprocess


class TinyFeatures:
    def __init__(self, protocol: str = "fid_tf1_bilinear", device: str = "cpu", **_):
        self.family = "fvd" if protocol.startswith("fvd") else "fid"
        self.record = protocols.load(self.family, protocol)
        self.protocol = protocol
        self.frames = int(self.record.get("frames", 8))
        self.weights_sha256 = "0" * 63 + ("1" if self.family == "fid" else "2")
        rng = np.random.default_rng(7)
        self.projection = rng.normal(size=(3 * 12 * 12 * (2 if self.family == "fvd" else 1), 16 * (
            2 if self.family == "fvd" else 1)))

    def identity(self) -> dict:
        return {**protocols.identity(self.record), "weights_sha256": self.weights_sha256}

    def _pooled(self, images: np.ndarray) -> np.ndarray:
        x = torch.from_numpy(np.ascontiguousarray(images)).permute(0, 3, 1, 2).float()
        x = F.adaptive_avg_pool2d(preprocess(x, self.record), 12)
        return x.reshape(len(images), -1).double().numpy()

    def __call__(self, batch) -> np.ndarray:
        batch = np.asarray(batch)
        if self.family == "fid":
            return self._pooled(batch) @ self.projection
        out = []
        for clip in batch:
            clip = clip[:self.frames]
            pooled = self._pooled(clip)
            out.append(np.concatenate([pooled.mean(0), np.abs(np.diff(pooled, axis=0)).mean(0)]))
        return np.stack(out) @ self.projection


def register() -> None:
    """Register the tiny extractors in this process as ``tiny_fid`` and ``tiny_fvd``."""
    from vatools import registry

    registry.features.register("tiny_fid", TinyFeatures, source="tests")
    registry.features.register("tiny_fvd", TinyFeatures, source="tests")


TINY_VIDEO_OPTIONS = {"fid_features": "tiny_fid", "fvd_features": "tiny_fvd"}

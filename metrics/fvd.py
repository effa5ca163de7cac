"""FVD features: clip protocols and the I3D feature extractor.

Input contract: ``uint8`` RGB clips ``(B, T, H, W, 3)``. Protocols (``protocols/fvd/*.json``; ``frames``,
``repeat``, ``features`` and the preprocessing fields drive the code):

- ``fvd_tfhub`` (default): the first 16 frames of each clip, each resized (squash, TF1 bilinear) to
  224², scaled to [-1, 1] by ``2x/255 - 1``; features = the 400 Kinetics logits (google-research FVD).
- ``fvd_tfhub_pool1024``: the same clips, 1024-d pooled features instead of logits.
- ``fvd_tfhub_8f``: for 8-frame futures (2 Hz): each of the 8 frames is shown twice (16 network frames),
  since I3D needs at least 9 input frames; not comparable with 16-frame numbers.

Clips shorter than the protocol's length are an error, never padded silently.
"""

from __future__ import annotations

import numpy as np
import torch

from . import protocols
from .errors import MetricError
from .i3d import load_i3d
from .resize import check_preprocessing
from .resize import preprocess as _preprocess

FEATURES = {"logits400": 400, "pool1024": 1024}


def protocol(name: str) -> dict:
    """The record of FVD protocol ``name`` (checked to name implemented steps and features)."""
    record = protocols.load("fvd", name)
    check_preprocessing(record)
    if record.get("features") not in FEATURES:
        raise MetricError(f"protocol {name!r}: features {record.get('features')!r} is not one of {sorted(FEATURES)}")
    return record


def preprocess(clips, protocol_name: str = "fvd_tfhub") -> torch.Tensor:
    """``uint8 (B, T, H, W, 3)`` -> float ``(B, 3, 16, H', W')`` network input under ``protocol_name``."""
    p = protocol(protocol_name)
    x = clips if isinstance(clips, torch.Tensor) else torch.from_numpy(np.ascontiguousarray(clips))
    if x.dtype != torch.uint8 or x.ndim != 5 or x.shape[-1] != 3:
        raise MetricError(f"clips must be uint8 (B, T, H, W, 3) RGB, got {x.dtype} {tuple(x.shape)}")
    frames = p["frames"]
    if x.shape[1] < frames:
        raise MetricError(f"protocol {protocol_name!r} needs clips of at least {frames} frames, got {x.shape[1]}")
    x = x[:, :frames]
    if p.get("repeat", 1) > 1:
        x = x.repeat_interleave(p["repeat"], dim=1)
    B, T = x.shape[:2]
    flat = _preprocess(x.reshape(B * T, *x.shape[2:]).permute(0, 3, 1, 2).float(), p)
    return flat.reshape(B, T, 3, *flat.shape[-2:]).permute(0, 2, 1, 3, 4)


class I3DFeatures:
    """FVD features (400 logits or 1024 pool) of uint8 clips, in batches, on ``device``."""

    def __init__(self, state_dict: dict, *, protocol_name: str = "fvd_tfhub", device: str = "cpu",
                 batch_size: int = 4, weights_sha256: str | None = None):
        self.record = protocol(protocol_name)
        self.protocol = protocol_name
        self.pool = self.record["features"] == "pool1024"
        self.frames = int(self.record["frames"])
        self.device = device
        self.batch_size = batch_size
        self.weights_sha256 = weights_sha256
        self.net = load_i3d(state_dict).to(device)

    def identity(self) -> dict:
        """``{name, version, weights_sha256}``: what these features are."""
        return {**protocols.identity(self.record), "weights_sha256": self.weights_sha256}

    @torch.no_grad()
    def __call__(self, clips) -> np.ndarray:
        """Features ``(B, 400)`` or ``(B, 1024)`` (float64) of uint8 clips ``(B, T, H, W, 3)``."""
        out = []
        for i in range(0, len(clips), self.batch_size):
            x = preprocess(clips[i:i + self.batch_size], self.protocol).to(self.device)
            logits, pooled = self.net(x, features=True)
            out.append((pooled if self.pool else logits).double().cpu().numpy())
        return np.concatenate(out) if out else np.zeros((0, FEATURES[self.record["features"]]))

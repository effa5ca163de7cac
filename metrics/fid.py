"""FID features: preprocessing protocols and the Inception feature extractor.

Input contract: ``uint8`` RGB images ``(B, H, W, 3)`` (any size). Protocols (``protocols/fid/*.json``; each
file's ``resize``, ``size``, ``input_scale`` and ``normalize`` drive :func:`vatools.metrics.resize.preprocess`):

- ``fid_tf1_bilinear`` (default): TF1 bilinear resize to 299², then ``(x - 128) / 128`` — the TF graph's
  own preprocessing, as torch-fidelity and torchmetrics.
- ``fid_pytorch``: ``x / 255``, ``F.interpolate`` bilinear to 299², then ``2x - 1`` — pytorch-fid.
- ``fid_clean``: PIL bicubic resize of each channel as float, then ``(x - 128) / 128`` — clean-fid.

Features are the 2048-d pool outputs, returned as float64 numpy arrays for :class:`GaussianStats`.
"""

from __future__ import annotations

import numpy as np
import torch

from . import protocols
from .errors import MetricError
from .inception import load_fid_inception
from .resize import check_preprocessing
from .resize import preprocess as _preprocess


def protocol(name: str) -> dict:
    """The record of FID protocol ``name`` (checked to name implemented preprocessing steps)."""
    record = protocols.load("fid", name)
    check_preprocessing(record)
    return record


def check_uint8_images(images) -> torch.Tensor:
    """``images`` as a uint8 ``(B, H, W, 3)`` tensor, or an error naming the dtype and shape."""
    arr = images if isinstance(images, torch.Tensor) else torch.from_numpy(np.ascontiguousarray(images))
    if arr.dtype != torch.uint8 or arr.ndim != 4 or arr.shape[-1] != 3:
        raise MetricError(f"images must be uint8 (B, H, W, 3) RGB, got {arr.dtype} {tuple(arr.shape)}")
    return arr


def preprocess(images, protocol_name: str = "fid_tf1_bilinear") -> torch.Tensor:
    """``uint8 (B, H, W, 3)`` -> float ``(B, 3, H', W')`` network input under ``protocol_name``."""
    return _preprocess(check_uint8_images(images).permute(0, 3, 1, 2).float(), protocol(protocol_name))


class InceptionFeatures:
    """2048-d FID features of uint8 images, in batches, on ``device``.

    ``protocol`` and ``weights_sha256`` identify the features (:meth:`identity` is what
    :class:`~vatools.metrics.frechet.GaussianStats` carries).
    """

    def __init__(self, state_dict: dict, *, protocol_name: str = "fid_tf1_bilinear", device: str = "cpu",
                 batch_size: int = 32, weights_sha256: str | None = None):
        self.record = protocol(protocol_name)
        self.protocol = protocol_name
        self.device = device
        self.batch_size = batch_size
        self.weights_sha256 = weights_sha256
        self.net = load_fid_inception(state_dict).to(device)

    def identity(self) -> dict:
        """``{name, version, weights_sha256}``: what these features are."""
        return {**protocols.identity(self.record), "weights_sha256": self.weights_sha256}

    @torch.no_grad()
    def __call__(self, images) -> np.ndarray:
        """2048-d features ``(B, 2048)`` (float64) of uint8 images ``(B, H, W, 3)``."""
        images = check_uint8_images(images)
        out = []
        for i in range(0, len(images), self.batch_size):
            x = preprocess(images[i:i + self.batch_size], self.protocol).to(self.device)
            out.append(self.net(x).double().cpu().numpy())
        return np.concatenate(out) if out else np.zeros((0, 2048))

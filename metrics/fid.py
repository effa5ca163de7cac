"""FID features: preprocessing protocols and the Inception feature extractor.

Input contract: ``uint8`` RGB images ``(B, H, W, 3)`` (any size). Protocols (``protocols/fid_*.json``):

- ``fid_tf1_bilinear`` (default): TF1 bilinear resize to 299², then ``(x - 128) / 128`` — the TF graph's
  own preprocessing, as torch-fidelity and torchmetrics.
- ``fid_pytorch``: ``x / 255``, ``F.interpolate`` bilinear to 299², then ``2x - 1`` — pytorch-fid.
- ``fid_clean``: PIL bicubic resize of each channel as float, then ``(x - 128) / 128`` — clean-fid.

Features are the 2048-d pool outputs, returned as float64 numpy arrays for :class:`GaussianStats`.
"""

from __future__ import annotations

import numpy as np
import torch

from .inception import load_fid_inception
from .protocol_files import load_protocol
from .resize import resize_bicubic_pil, resize_bilinear_tf1, resize_bilinear_torch

PROTOCOLS = ("fid_tf1_bilinear", "fid_pytorch", "fid_clean")
SIZE = (299, 299)


def protocol(name: str) -> dict:
    return load_protocol(name, PROTOCOLS, "FID")


def check_uint8_images(images) -> torch.Tensor:
    arr = images if isinstance(images, torch.Tensor) else torch.from_numpy(np.ascontiguousarray(images))
    if arr.dtype != torch.uint8 or arr.ndim != 4 or arr.shape[-1] != 3:
        raise ValueError(f"images must be uint8 (B, H, W, 3) RGB, got {arr.dtype} {tuple(arr.shape)}")
    return arr


def preprocess(images, protocol_name: str = "fid_tf1_bilinear") -> torch.Tensor:
    """``uint8 (B, H, W, 3)`` -> float ``(B, 3, 299, 299)`` network input under ``protocol_name``."""
    x = check_uint8_images(images).permute(0, 3, 1, 2).float()
    if protocol_name == "fid_tf1_bilinear":
        return (resize_bilinear_tf1(x, SIZE) - 128.0) / 128.0
    if protocol_name == "fid_pytorch":
        return 2.0 * resize_bilinear_torch(x / 255.0, SIZE) - 1.0
    if protocol_name == "fid_clean":
        return (resize_bicubic_pil(x, SIZE) - 128.0) / 128.0
    raise ValueError(f"unknown FID protocol {protocol_name!r}; expected one of {PROTOCOLS}")


class InceptionFeatures:
    """2048-d FID features of uint8 images, in batches, on ``device``."""

    def __init__(self, state_dict: dict, *, protocol_name: str = "fid_tf1_bilinear", device: str = "cpu",
                 batch_size: int = 32, weights_sha256: str | None = None):
        protocol(protocol_name)
        self.protocol = protocol_name
        self.device = device
        self.batch_size = batch_size
        self.weights_sha256 = weights_sha256
        self.net = load_fid_inception(state_dict).to(device)

    @torch.no_grad()
    def __call__(self, images) -> np.ndarray:
        images = check_uint8_images(images)
        out = []
        for i in range(0, len(images), self.batch_size):
            x = preprocess(images[i:i + self.batch_size], self.protocol).to(self.device)
            out.append(self.net(x).double().cpu().numpy())
        return np.concatenate(out) if out else np.zeros((0, 2048))

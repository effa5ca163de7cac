"""Image resizing as the FID/FVD anchors do it (torch, ``(B, C, H, W)`` float tensors)."""

from __future__ import annotations

import numpy as np
import torch
import torch.nn.functional as F


def _tf1_axis(size_in: int, size_out: int, device):
    """TF1 ``resize_bilinear`` (align_corners=False, no half-pixel centres): src = dst * in / out."""
    src = torch.arange(size_out, device=device, dtype=torch.float64) * (size_in / size_out)
    i0 = src.floor().long().clamp(max=size_in - 1)
    i1 = (i0 + 1).clamp(max=size_in - 1)
    return i0, i1, (src - i0).to(torch.float32)


def resize_bilinear_tf1(x: torch.Tensor, size: tuple[int, int]) -> torch.Tensor:
    """Bilinear resize with TensorFlow 1's legacy sampling grid (the FID graph's and the FVD code's resize)."""
    h0, h1, fh = _tf1_axis(x.shape[-2], size[0], x.device)
    w0, w1, fw = _tf1_axis(x.shape[-1], size[1], x.device)
    top = x[..., h0, :] * (1 - fh)[:, None] + x[..., h1, :] * fh[:, None]
    return top[..., w0] * (1 - fw) + top[..., w1] * fw


def resize_bilinear_torch(x: torch.Tensor, size: tuple[int, int]) -> torch.Tensor:
    """pytorch-fid's resize: ``F.interpolate(bilinear, align_corners=False)``."""
    return F.interpolate(x, size=size, mode="bilinear", align_corners=False)


def resize_bicubic_pil(x: torch.Tensor, size: tuple[int, int]) -> torch.Tensor:
    """clean-fid's resize: PIL bicubic on each channel as a float32 image."""
    from PIL import Image

    arr = x.detach().cpu().numpy()
    out = np.empty((*arr.shape[:-2], *size), np.float32)
    for idx in np.ndindex(arr.shape[:-2]):
        img = Image.fromarray(arr[idx].astype(np.float32), mode="F")
        out[idx] = np.asarray(img.resize((size[1], size[0]), resample=Image.BICUBIC))
    return torch.from_numpy(out).to(x.device)

"""Image preprocessing as the FID/FVD anchors do it (torch, ``(B, C, H, W)`` float tensors).

A protocol file (``protocols/fid/*.json``, ``protocols/fvd/*.json``) names the steps and this module maps each
name to code, as clean-fid maps a mode to resizer parameters: ``input_scale`` (``byte``: the uint8 values as
floats in [0, 255]; ``unit``: divided by 255 first), ``resize`` (:data:`RESIZERS`) to ``size`` = [H, W], then
``normalize`` (:data:`NORMALIZERS`, written as the formula it applies).
"""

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
        out[idx] = np.asarray(img.resize((size[1], size[0]), resample=Image.Resampling.BICUBIC))
    return torch.from_numpy(out).to(x.device)


#: resize name in a protocol file -> function ``(x, (H, W)) -> x``
RESIZERS = {"bilinear_tf1": resize_bilinear_tf1, "bilinear_torch": resize_bilinear_torch,
            "bicubic_pil": resize_bicubic_pil}
#: input scaling before the resize
INPUT_SCALES = {"byte": lambda x: x, "unit": lambda x: x / 255.0}
#: the network-input normalisation after the resize, keyed by the formula (float32 arithmetic as written)
NORMALIZERS = {"(x - 128) / 128": lambda x: (x - 128.0) / 128.0,
               "2x - 1": lambda x: 2.0 * x - 1.0,
               "2x/255 - 1": lambda x: x * (2.0 / 255.0) - 1.0}


def check_preprocessing(record: dict) -> None:
    """Raise when a protocol record names a preprocessing step this module does not implement."""
    from .errors import MetricError

    for key, table in (("resize", RESIZERS), ("input_scale", INPUT_SCALES), ("normalize", NORMALIZERS)):
        if record.get(key) not in table:
            raise MetricError(f"protocol {record.get('name')!r}: {key} {record.get(key)!r} is not one of "
                              f"{sorted(table)}")
    size = record.get("size")
    if not (isinstance(size, list) and len(size) == 2 and all(isinstance(v, int) and v > 0 for v in size)):
        raise MetricError(f"protocol {record.get('name')!r}: size must be [H, W] positive integers, got {size!r}")


def preprocess(x: torch.Tensor, record: dict) -> torch.Tensor:
    """Float ``(B, C, H, W)`` pixel values in [0, 255] -> the network input under protocol ``record``."""
    check_preprocessing(record)
    x = INPUT_SCALES[record["input_scale"]](x)
    x = RESIZERS[record["resize"]](x, tuple(record["size"]))
    return NORMALIZERS[record["normalize"]](x)

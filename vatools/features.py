"""Feature-extractor plugins (entry-point group ``vatools.features``): FID Inception and FVD I3D.

Each factory loads the imported, sha256-verified weights (:mod:`vatools.weights`) and returns a callable
extractor whose ``protocol`` and ``weights_sha256`` are recorded in every result.
"""

from __future__ import annotations

import logging

log = logging.getLogger("vatools.features")


def resolve_device(device: str = "auto") -> str:
    """``auto`` -> ``cuda`` when available, else ``cpu`` (logged)."""
    if device != "auto":
        return device
    try:
        import torch

        chosen = "cuda" if torch.cuda.is_available() else "cpu"
    except ImportError:
        chosen = "cpu"
    log.info("feature extraction on %s", chosen)
    return chosen


def fid_inception(protocol: str = "fid_tf1_bilinear", device: str = "auto", batch_size: int = 32):
    """FID features: ``uint8 (B, H, W, 3)`` -> ``(B, 2048)``."""
    from vatools.metrics.fid import InceptionFeatures

    from .weights import load_state_dict

    state, sha = load_state_dict("fid_inception")
    return InceptionFeatures(state, protocol_name=protocol, device=resolve_device(device), batch_size=batch_size,
                             weights_sha256=sha)


def i3d_tfhub(protocol: str = "fvd_tfhub", device: str = "auto", batch_size: int = 4):
    """FVD features: ``uint8 (B, T, H, W, 3)`` -> ``(B, 400)`` logits (or 1024 pool)."""
    from vatools.metrics.fvd import I3DFeatures

    from .weights import load_state_dict

    state, sha = load_state_dict("i3d_tfhub")
    return I3DFeatures(state, protocol_name=protocol, device=resolve_device(device), batch_size=batch_size,
                       weights_sha256=sha)

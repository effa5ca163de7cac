"""Visual-odometry backends by name: ``opencv`` (CPU, always available), ``dpvo`` (CUDA, optional), ``files``.

:data:`BACKENDS` maps each name to the module and class that implement it; a backend's module is imported
only when it is asked for, so the interface (:mod:`.base`) never imports its implementations.
"""

from __future__ import annotations

import importlib

from vatools.metrics.errors import MetricError

from .base import VisualOdometry, VOResult, VOUnavailable

#: backend name -> (module of this package, class)
BACKENDS = {"opencv": ("opencv_vo", "OpenCVVO"), "dpvo": ("dpvo", "DPVOBackend"), "files": ("files", "FilesBackend")}

__all__ = ["BACKENDS", "VOResult", "VOUnavailable", "VisualOdometry", "get_backend"]


def get_backend(name: str, **options) -> VisualOdometry:
    """A backend by name (:data:`BACKENDS`); ``files`` needs ``directory=``."""
    if name not in BACKENDS:
        raise MetricError(f"unknown visual-odometry backend {name!r}; expected one of {', '.join(BACKENDS)}")
    module, cls = BACKENDS[name]
    return getattr(importlib.import_module(f"{__name__}.{module}"), cls)(**options)

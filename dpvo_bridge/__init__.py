"""Video-action consistency (installed as ``vatools.dpvo_bridge``): trajectory alignment and visual odometry.

A leaf package like ``vatools.metrics``: numpy/scipy/OpenCV only, nothing else of vatools.

Exported lazily: ``umeyama``, ``fit``, ``apply`` (Umeyama / Sim(2) / Sim(3) alignment, :mod:`.align`) and
``consistency_error``, ``ConsistencyAccumulator`` (:mod:`.consistency`).
"""

from __future__ import annotations

import importlib

#: exported name -> the submodule defining it
_EXPORTS = {"umeyama": "align", "fit": "align", "apply": "align", "UmeyamaResult": "align",
            "consistency_error": "consistency", "ConsistencyAccumulator": "consistency",
            "ConsistencyResult": "consistency"}
__all__ = sorted(_EXPORTS)


def __getattr__(name: str):
    if name not in _EXPORTS:
        raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
    return getattr(importlib.import_module(f"{__name__}.{_EXPORTS[name]}"), name)


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(_EXPORTS))

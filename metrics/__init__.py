"""Metrics (installed as ``vatools.metrics``): pure functions on arrays plus mergeable accumulators.

This package is a leaf: it imports numpy/scipy/shapely (torch only in the FID/FVD modules) and nothing
else of vatools, so its functions can be copied into or imported from any other project.

The main functions are exported lazily (``from vatools.metrics import open_loop_metrics`` imports only
:mod:`.planning`): ``open_loop_metrics``, ``per_sample_metrics``, ``PlanningConventions``, ``Agents``,
``OpenLoopAccumulator``, ``open_loop_metrics_by_preset`` (several presets sharing their common work),
``update_accumulators`` (open-loop planning); ``GaussianStats``, ``frechet_distance``, ``kid`` (FID/FVD
statistics); ``pdms`` (the NAVSIM PDM Score package); ``protocols``.
"""

from __future__ import annotations

import importlib

#: exported name -> the submodule defining it (None: the name is the submodule itself)
_EXPORTS = {"open_loop_metrics": "planning", "per_sample_metrics": "planning", "PlanningConventions": "planning",
            "Agents": "planning", "OpenLoopAccumulator": "planning", "OpenLoopResult": "planning",
            "open_loop_metrics_by_preset": "planning", "update_accumulators": "planning",
            "GaussianStats": "frechet", "frechet_distance": "frechet", "kid": "frechet", "pdms": None,
            "protocols": None}
__all__ = sorted(_EXPORTS)


def __getattr__(name: str):
    if name not in _EXPORTS:
        raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
    module = importlib.import_module(f"{__name__}.{_EXPORTS[name] or name}")
    return module if _EXPORTS[name] is None else getattr(module, name)


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(_EXPORTS))

"""Metric families (entry-point group ``vatools.metric_families``): planning, PDMS, consistency, video quality.

See :mod:`.base` for the interface. :func:`create_families` instantiates the registered families a run asks
for, in a stable order (the built-ins first, as :data:`BUILTIN_ORDER`, then the others by name).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence

from vatools.errors import ConfigError

from .base import Column, FamilyResult, MetricFamily, ScoringContext, TableLayout, metric_info

BUILTIN_ORDER = ("planning", "pdms", "consistency", "video")
#: older ``--metrics`` names of the video family's metrics
ALIASES = {"fid": "video", "fvd": "video", "kid": "video"}

__all__ = ["ALIASES", "BUILTIN_ORDER", "Column", "FamilyResult", "MetricFamily", "ScoringContext", "TableLayout",
           "create_families", "family_names", "metric_info"]


def family_names() -> list[str]:
    """Every registered family name, built-ins first."""
    from vatools.registry import metric_families

    names = metric_families.names()
    return [n for n in BUILTIN_ORDER if n in names] + sorted(n for n in names if n not in BUILTIN_ORDER)


def resolve_names(requested: Sequence[str] | str | None) -> list[str]:
    """Family names from a ``--metrics`` selection (None or ``"all"``: every family; aliases accepted)."""
    known = family_names()
    if requested is None or requested == "all" or list(requested) == ["all"]:
        return known
    if isinstance(requested, str):
        requested = [m.strip() for m in requested.split(",") if m.strip()]
    chosen = []
    for name in requested:
        name = ALIASES.get(name, name)
        if name not in known:
            import difflib

            close = difflib.get_close_matches(name, known, n=2)
            hint = f"; did you mean {' or '.join(map(repr, close))}?" if close else ""
            raise ConfigError(f"unknown metric family {name!r}{hint} (registered: {', '.join(known)})")
        if name not in chosen:
            chosen.append(name)
    return [n for n in known if n in chosen]


def create_families(names: Sequence[str] | str | None = None,
                    options: Mapping[str, object] | None = None) -> list[MetricFamily]:
    """Instances of the chosen families with their options (``{family name: Options or mapping}``)."""
    from vatools.registry import metric_families

    options = dict(options or {})
    chosen = resolve_names(names)
    unknown = sorted(set(options) - set(family_names()))
    if unknown:
        raise ConfigError(f"options given for unknown metric families {unknown}")
    out = []
    for name in chosen:
        cls = metric_families.get(name)
        if not (isinstance(cls, type) and issubclass(cls, MetricFamily)):
            raise ConfigError(f"metric family {name!r} ({cls!r}) is not a vatools.families.MetricFamily subclass")
        out.append(cls(options.get(name)))
    return out

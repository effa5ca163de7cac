"""The named, versioned protocol files shipped in ``vatools.metrics/protocols/``."""

from __future__ import annotations

import json
from importlib import resources


def load_protocol(name: str, known: tuple[str, ...], family: str, subdir: str = "") -> dict:
    """The JSON record of protocol ``name`` (one of ``known``) of ``family`` (for the error message)."""
    if name not in known:
        raise ValueError(f"unknown {family} protocol {name!r}; expected one of {known}")
    parts = ("protocols", subdir, f"{name}.json") if subdir else ("protocols", f"{name}.json")
    return json.loads(resources.files("vatools.metrics").joinpath(*parts).read_text())

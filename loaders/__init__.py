"""Standalone dataset loaders (installed as ``vatools.loaders``).

Each loader yields :class:`vatools.schema.Sample` objects in the anchor's ego frame (x forward, y left),
knows its splits, and reports missing or corrupt files per token (``on_error="raise"|"skip"``).
"""

from .base import LoadFailure, SampleIndex

__all__ = ["LoadFailure", "SampleIndex"]

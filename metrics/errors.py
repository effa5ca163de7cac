"""Errors of the metric leaves (shared with :mod:`vatools.dpvo_bridge`).

Both are :class:`ValueError` subclasses, so code that only knows the standard library still catches them;
the CLI reports them as one line (a programming error elsewhere keeps its traceback).
"""

from __future__ import annotations


class MetricError(ValueError):
    """Inputs a metric cannot score: wrong shapes, non-finite values, unknown names, mismatched settings."""


class ProtocolMismatchError(MetricError):
    """Two results (statistics, accumulators) of different protocols were combined or compared."""

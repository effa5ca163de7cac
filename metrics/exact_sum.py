"""Exact, order-independent sums of floats, so that sharded metric accumulators merge to the very same result.

A finite double is an integer multiple of 2**-1074; :func:`scaled` returns that integer, Python integers add
exactly, and :func:`mean` rounds the exact quotient once. Any split of the samples into shards, on any
executor, in any order, therefore gives bit-identical means (a float running sum would differ in the last
bits). The cost is a Python-level loop over the values, about a microsecond each.
"""

from __future__ import annotations

from fractions import Fraction

import numpy as np
from numpy.typing import ArrayLike

from .errors import MetricError

EXPONENT = 1074


def scaled(values: ArrayLike) -> int:
    """The exact sum of ``values`` in units of 2**-1074."""
    total = 0
    for x in np.asarray(values, np.float64).ravel().tolist():
        if x != x or x in (float("inf"), float("-inf")):
            raise MetricError("exact sums need finite values")
        n, d = x.as_integer_ratio()
        total += n << (EXPONENT + 1 - d.bit_length())
    return total


def mean(total: int, count: int) -> float:
    """``total`` (units of 2**-1074) / ``count``, correctly rounded; NaN for no values.

    Example:
        >>> mean(scaled([0.1] * 10), 10), sum([0.1] * 10) / 10       # a float running sum drifts
        (0.1, 0.09999999999999999)
    """
    return float(Fraction(total, count << EXPONENT)) if count else float("nan")

"""Exact, order-independent sums of floats, so that sharded metric accumulators merge to the very same result.

A finite double is an integer multiple of 2**-1074; :func:`scaled` returns that integer, Python integers add
exactly, and :func:`mean` rounds the exact quotient once. Any split of the samples into shards, on any
executor, in any order, therefore gives bit-identical means (a float running sum would differ in the last
bits). :func:`scaled` splits each value into its binary exponent and 53-bit integer mantissa (``np.frexp``),
the mantissa into three pieces of at most 18 bits, and sums each piece per exponent with ``np.bincount``:
the float64 sums stay exact integers (below 2^53 for up to 2^35 values), and one Python integer per
distinct exponent (a few dozen) combines them. Linear in the number of values, no Python loop over them.
"""

from __future__ import annotations

from fractions import Fraction

import numpy as np
from numpy.typing import ArrayLike

from .errors import MetricError

EXPONENT = 1074


def scaled(values: ArrayLike) -> int:
    """The exact sum of ``values`` in units of 2**-1074.

    Example:
        >>> scaled([2.0 ** -1074, -0.5]) == 1 - (1 << 1073)
        True
    """
    x = np.asarray(values, np.float64).ravel()
    if not np.isfinite(x).all():
        raise MetricError("exact sums need finite values")
    x = x[x != 0]
    if x.size == 0:
        return 0
    total = 0
    for start in range(0, x.size, CHUNK):
        total += _scaled_chunk(x[start:start + CHUNK])
    return total


#: values per bincount pass: 18-bit pieces of 2^30 values sum below 2^48, exact in float64
CHUNK = 1 << 30


def _scaled_chunk(x: np.ndarray) -> int:
    mantissa, exponent = np.frexp(x)                      # x = m 2^e, 0.5 <= |m| < 1, -1073 <= e <= 1024
    ints = (np.abs(mantissa) * 2.0 ** 53).astype(np.int64)   # exact: an integer below 2^53
    sign = np.sign(mantissa)
    index = exponent + 1073
    bins = 1024 + 1073 + 1
    pieces = [np.bincount(index, weights=sign * ((ints >> shift) & 0x3FFFF), minlength=bins)
              for shift in (0, 18, 36)]
    total = 0
    for i in np.flatnonzero(np.bincount(index, minlength=bins)):
        group = int(pieces[0][i]) + (int(pieces[1][i]) << 18) + (int(pieces[2][i]) << 36)   # units of 2^(e-53)
        shift = int(i) - 1073 - 53 + EXPONENT             # to units of 2^-1074
        total += group << shift if shift >= 0 else group >> -shift   # subnormals: exact, trailing zero bits
    return total


def mean(total: int, count: int) -> float:
    """``total`` (units of 2**-1074) / ``count``, correctly rounded; NaN for no values.

    Example:
        >>> mean(scaled([0.1] * 10), 10), sum([0.1] * 10) / 10       # a float running sum drifts
        (0.1, 0.09999999999999999)
    """
    return float(Fraction(total, count << EXPONENT)) if count else float("nan")

"""Exact sums: the vectorised mantissa/exponent split against the definition, value by value."""

from fractions import Fraction

import numpy as np
import pytest

from vatools.metrics import exact_sum
from vatools.metrics.errors import MetricError


def definition(values) -> int:
    """Σ x · 2^1074 with Python's exact rationals: every finite double is an integer in these units."""
    total = sum((Fraction(float(x)) for x in np.asarray(values, np.float64).ravel()), Fraction(0))
    scaled = total * (1 << exact_sum.EXPONENT)
    assert scaled.denominator == 1
    return int(scaled)


@pytest.mark.parametrize("values", [
    [],
    [0.0, -0.0],
    [5e-324, -5e-324, 2.2250738585072014e-308, 1e-310, 1.0, 3.0],           # subnormals and the smallest normal
    [1.7976931348623157e308, -1.7976931348623157e308, 1.7976931348623157e308],   # the largest double, cancelling
    [0.1] * 10,
    np.random.default_rng(0).normal(size=5000) * np.random.default_rng(1).choice([1e-300, 1.0, 1e300], 5000),
])
def test_scaled_equals_the_definition(values):
    assert exact_sum.scaled(values) == definition(values)


def test_order_and_sharding_do_not_matter():
    x = np.random.default_rng(2).normal(size=20000) * 1e3
    whole = exact_sum.scaled(x)
    assert exact_sum.scaled(x[::-1]) == whole
    assert sum(exact_sum.scaled(x[i:i + 777]) for i in range(0, len(x), 777)) == whole
    assert exact_sum.mean(whole, len(x)) == float(Fraction(definition(x), len(x) << exact_sum.EXPONENT))


def test_non_finite_is_refused():
    with pytest.raises(MetricError, match="finite"):
        exact_sum.scaled([1.0, np.nan])

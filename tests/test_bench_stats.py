"""The benchmarks' one statistical claim: the median's distribution-free interval
(bench.common.median_ci), which bench_recording's verdict on the 10 % goal rests on."""

from __future__ import annotations

import math
import random

import pytest

from bench.common import CI_MIN_VALUES, median_ci


@pytest.mark.parametrize("n,lo,hi", [(14, 3, 12), (30, 10, 21), (40, 14, 27)])
def test_the_interval_is_the_sign_test_s_order_statistics(n, lo, hi):
    """Known values: for 14 values the 3rd and 12th (P(Binomial(14, 1/2) <= 2) = 0.0065,
    <= 3 is 0.0287, past the 0.025 a 95 % interval allows each side)."""
    assert median_ci([float(i) for i in range(n, 0, -1)]) == ((n + 1) / 2, lo, hi)


def test_too_few_values_give_the_whole_range_and_none_is_refused():
    assert median_ci([2.0, 1.0, 3.0]) == (2.0, 1.0, 3.0)
    for bad in ([], [1.0, float("nan"), 2.0]):
        with pytest.raises(ValueError):
            median_ci(bad)


def test_the_interval_covers_the_true_median_at_least_as_often_as_it_says():
    """Drawn from a skewed distribution (no symmetry assumed): the true median
    (ln 2 for Exp(1)) inside the 95 % interval in at least 93 % of 2000 samples of 30."""
    rng = random.Random(13)
    inside = 0
    for _ in range(2000):
        _, lo, hi = median_ci([rng.expovariate(1.0) for _ in range(30)])
        inside += lo <= math.log(2) <= hi
    assert inside / 2000 >= 0.93


def test_the_fewest_values_with_a_95_percent_interval():
    """Below CI_MIN_VALUES the interval is the whole range and covers the median less
    often than 95 % (bench_recording then gives no verdict on the goal)."""
    assert median_ci([float(i) for i in range(CI_MIN_VALUES)])[1:] == (0.0, CI_MIN_VALUES - 1)
    assert 1 - 2 / 2 ** CI_MIN_VALUES >= 0.95 > 1 - 2 / 2 ** (CI_MIN_VALUES - 1)

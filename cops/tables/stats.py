"""Seed statistics for a table entry: mean, sample std, and Welch's t-test against a baseline."""

from __future__ import annotations

import math
from collections.abc import Sequence

__all__ = ["MIN_SEEDS_FOR_TEST", "mean_std", "welch_p"]

#: Seeds per side below which no significance test is run (the issue's rule: 3 or more).
MIN_SEEDS_FOR_TEST = 3


def mean_std(values: Sequence[float]) -> tuple[float | None, float | None]:
    """(mean, sample std with ddof=1); std is None below two values, both None when empty."""
    n = len(values)
    if n == 0:
        return None, None
    mean = math.fsum(values) / n
    if n < 2:
        return mean, None
    var = math.fsum((v - mean) ** 2 for v in values) / (n - 1)
    return mean, math.sqrt(var)


def welch_p(a: Sequence[float], b: Sequence[float]) -> float | None:
    """Two-sided p-value of Welch's unequal-variance t-test of ``a`` against ``b``.

    None when either side has fewer than ``MIN_SEEDS_FOR_TEST`` values. When both sides have
    zero variance the test is undefined: p = 1 for equal means (no evidence of a difference),
    p = 0 for different ones (every seed agrees on a different value).
    """
    if len(a) < MIN_SEEDS_FOR_TEST or len(b) < MIN_SEEDS_FOR_TEST:
        return None
    mean_a, std_a = mean_std(a)
    mean_b, std_b = mean_std(b)
    assert mean_a is not None and mean_b is not None and std_a is not None and std_b is not None
    if std_a == 0.0 and std_b == 0.0:
        return 1.0 if mean_a == mean_b else 0.0
    from scipy import stats

    result = stats.ttest_ind(list(a), list(b), equal_var=False)
    p = float(result.pvalue)
    return None if math.isnan(p) else p

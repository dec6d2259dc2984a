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

    t = (mean_a - mean_b) / sqrt(var_a / n_a + var_b / n_b), with the Welch-Satterthwaite
    degrees of freedom; the same p as ``scipy.stats.ttest_ind(a, b, equal_var=False)``.
    None when either side has fewer than ``MIN_SEEDS_FOR_TEST`` values. Variances within float
    noise of zero count as zero (seeds that agree to the last digit); when both are zero the
    test is undefined: p = 1 for equal means, p = 0 for different ones.
    """
    if len(a) < MIN_SEEDS_FOR_TEST or len(b) < MIN_SEEDS_FOR_TEST:
        return None
    mean_a, std_a = mean_std(a)
    mean_b, std_b = mean_std(b)
    assert mean_a is not None and mean_b is not None and std_a is not None and std_b is not None
    noise = 1e-12 * max(1.0, abs(mean_a), abs(mean_b))
    se_a = (std_a if std_a > noise else 0.0) ** 2 / len(a)  # squared standard errors
    se_b = (std_b if std_b > noise else 0.0) ** 2 / len(b)
    if se_a + se_b == 0.0:
        return 1.0 if abs(mean_a - mean_b) <= noise else 0.0
    t = (mean_a - mean_b) / math.sqrt(se_a + se_b)
    df = (se_a + se_b) ** 2 / (se_a**2 / (len(a) - 1) + se_b**2 / (len(b) - 1))
    from scipy import stats

    return float(2.0 * stats.t.sf(abs(t), df))

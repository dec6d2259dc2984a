"""Seed statistics for a table entry: mean, sample std, and Welch's t-test against a baseline;
and the one-way ANOVA of a grid's trials split by one axis (``one_way_anova``)."""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

__all__ = ["MIN_SEEDS_FOR_TEST", "OneWay", "mean_std", "one_way_anova", "welch_p"]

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


@dataclass(frozen=True)
class OneWay:
    """A one-way ANOVA of values split into groups (``one_way_anova``).

    Attributes:
        eta_squared: SS_between / SS_total, the share of the values' variance that the split
            explains; None when it is undefined (fewer than two groups, or all values equal).
        shares: each group's part of it, n_g * (mean_g - mean)^2 / SS_total (they sum to
            ``eta_squared``); None where ``eta_squared`` is.
        f: F = (SS_between / (k - 1)) / (SS_within / (N - k)); ``inf`` when the groups have
            no spread of their own; None without a residual degree of freedom (N = k) or
            where ``eta_squared`` is None.
        p: P(F' >= F) under F(k - 1, N - k), ``scipy.stats.f_oneway``'s p; None where ``f``
            is.
    """

    eta_squared: float | None
    shares: tuple[float, ...] | None
    f: float | None
    p: float | None
    df_between: int
    df_within: int


def one_way_anova(groups: Sequence[Sequence[float]]) -> OneWay:
    """One-way ANOVA of ``groups``, each a non-empty sequence of replicate values.

    The usual decomposition SS_total = SS_between + SS_within about the grand mean, with
    SS_between = sum_g n_g (mean_g - mean)^2. A total within float noise of zero (every value
    the same to the last digits) counts as zero: nothing to explain, so no share is made up.
    """
    if any(len(g) == 0 for g in groups):
        raise ValueError("one_way_anova: every group needs at least one value")
    kept = [list(map(float, g)) for g in groups]
    values = [v for g in kept for v in g]
    n, k = len(values), len(kept)
    df_between, df_within = max(k - 1, 0), max(n - k, 0)
    undefined = OneWay(None, None, None, None, df_between, df_within)
    if k < 2:
        return undefined
    mean = math.fsum(values) / n
    ss_total = math.fsum((v - mean) ** 2 for v in values)
    noise = (1e-12 * max(1.0, abs(mean))) ** 2 * n
    if ss_total <= noise:
        return undefined
    means = [math.fsum(g) / len(g) for g in kept]
    parts = [len(g) * (m - mean) ** 2 for g, m in zip(kept, means, strict=True)]
    ss_between = math.fsum(parts)
    ss_within = math.fsum((v - m) ** 2 for g, m in zip(kept, means, strict=True) for v in g)
    eta = min(ss_between / ss_total, 1.0)
    shares = tuple(part / ss_total for part in parts)
    if df_within == 0:
        return OneWay(eta, shares, None, None, df_between, df_within)
    if ss_within <= noise:
        return OneWay(eta, shares, math.inf, 0.0, df_between, df_within)
    f = (ss_between / df_between) / (ss_within / df_within)
    from scipy import stats

    return OneWay(
        eta, shares, f, float(stats.f.sf(f, df_between, df_within)), df_between, df_within
    )

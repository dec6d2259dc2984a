"""Seed statistics: Welch's t-test matches scipy's reference, and its edge cases; the one-way
ANOVA matches a naive numpy decomposition and scipy's F test."""

from __future__ import annotations

import warnings

import numpy as np
import pytest
from scipy import stats

from cops.tables.stats import mean_std, one_way_anova, welch_p


@pytest.mark.parametrize("seed", range(5))
def test_welch_matches_scipy(seed: int) -> None:
    rng = np.random.default_rng(seed)
    a = rng.normal(2.40, 0.02, size=3 + seed).tolist()
    b = rng.normal(2.43, 0.05, size=4).tolist()
    expected = stats.ttest_ind(a, b, equal_var=False).pvalue
    assert welch_p(a, b) == pytest.approx(expected, rel=1e-9)


def test_welch_edge_cases() -> None:
    assert welch_p([1.0, 2.0], [1.0, 2.0, 3.0]) is None  # fewer than 3 seeds on one side
    assert welch_p([2.45] * 3, [2.45] * 3) == 1.0  # identical, zero variance
    assert welch_p([2.45] * 3, [2.46] * 3) == 0.0  # every seed agrees on a different value
    # One side constant to float noise: still a proper test, no precision warning.
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        p = welch_p([2.45, 2.45, 2.45], [2.50, 2.52, 2.54])
    # By hand: t = 0.07 / sqrt(0.02**2 / 3), df = 2 (all the variance on one side).
    assert p == pytest.approx(2 * stats.t.sf(0.07 / (0.02 / 3**0.5), 2), rel=1e-6)


def test_mean_std() -> None:
    assert mean_std([]) == (None, None)
    assert mean_std([2.0]) == (2.0, None)
    mean, std = mean_std([1.0, 2.0, 3.0])
    assert mean == 2.0 and std == pytest.approx(1.0)  # ddof=1


@pytest.mark.parametrize("seed", range(5))
def test_one_way_anova_matches_numpy_and_scipy(seed: int) -> None:
    rng = np.random.default_rng(seed)
    groups = [rng.normal(2.0 + 0.1 * g, 0.05, size=1 + (g + seed) % 3).tolist() for g in range(4)]
    values = np.concatenate(groups)
    ss_total = ((values - values.mean()) ** 2).sum()
    parts = [len(g) * (np.mean(g) - values.mean()) ** 2 for g in groups]
    got = one_way_anova(groups)
    assert got.eta_squared == pytest.approx(sum(parts) / ss_total, rel=1e-12)
    assert got.shares == pytest.approx([p / ss_total for p in parts], rel=1e-12)
    reference = stats.f_oneway(*groups)
    assert got.f == pytest.approx(reference.statistic, rel=1e-9)
    assert got.p == pytest.approx(reference.pvalue, rel=1e-9)
    assert (got.df_between, got.df_within) == (3, len(values) - 4)


def test_one_way_anova_edge_cases() -> None:
    one = one_way_anova([[1.0, 2.0, 3.0]])  # one group: nothing to split
    assert one.eta_squared is None and one.shares is None and one.f is None
    same = one_way_anova([[2.45, 2.45], [2.45]])  # nothing varies: no share made up
    assert same.eta_squared is None and same.p is None
    exact = one_way_anova([[1.0, 1.0], [3.0, 3.0]])  # no spread within the groups
    assert exact.eta_squared == 1.0 and exact.f == float("inf") and exact.p == 0.0
    single = one_way_anova([[1.0], [2.0], [4.0]])  # one value per group: no residual
    assert single.eta_squared == 1.0 and single.f is None and single.p is None
    with pytest.raises(ValueError, match="at least one value"):
        one_way_anova([[1.0], []])

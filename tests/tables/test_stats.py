"""Seed statistics: Welch's t-test matches scipy's reference, and its edge cases."""

from __future__ import annotations

import warnings

import numpy as np
import pytest
from scipy import stats

from cops.tables.stats import mean_std, welch_p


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

"""Experiment statistics: the bootstrap interval of a median and paired comparisons."""

import numpy as np
import pytest

from vpm_taichi.stats import median_ci, paired_difference_ci, paired_wins


def test_median_ci_covers_the_true_median_at_its_level():
    """For samples of 25 from N(0, 1), the 95% bootstrap interval of the median holds the true
    median 0 in roughly 95% of repetitions (percentile bootstrap: slightly under)."""
    rng = np.random.default_rng(1)
    hits = [lo <= 0.0 <= hi for _, lo, hi in (median_ci(rng.normal(size=25), resamples=2000,
                                                      seed=k) for k in range(200))]  # fmt: skip
    assert 0.88 <= np.mean(hits) <= 0.99


def test_median_ci_brackets_the_median_and_narrows_with_more_samples():
    rng = np.random.default_rng(2)
    few, many = rng.normal(size=10), rng.normal(size=400)
    m, lo, hi = median_ci(few)
    assert lo <= m <= hi and m == np.median(few)
    _, lo2, hi2 = median_ci(many)
    assert hi2 - lo2 < 0.5 * (hi - lo)


def test_paired_wins_counts_strict_improvements_seed_by_seed():
    assert paired_wins([1.0, 2.0, 3.0, 4.0], [2.0, 2.0, 1.0, 5.0]) == (2, 4)
    with pytest.raises(ValueError, match="same seeds"):
        paired_wins([1.0], [1.0, 2.0])


def test_paired_difference_is_the_median_of_per_seed_differences():
    e, b = np.array([1.0, 5.0, 2.0]), np.array([2.0, 1.0, 4.0])
    assert paired_difference_ci(e, b)[0] == pytest.approx(-1.0)

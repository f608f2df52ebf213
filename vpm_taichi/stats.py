"""Statistics of an experiment as a referee reads it: medians with distribution-free
confidence intervals (order statistics; none from fewer than 6 samples), and comparisons
paired by seed (the same launch, operator and noise draws)."""

from __future__ import annotations

import functools
import math
from collections.abc import Mapping

import numpy as np


def min_samples_for_ci(level: float = 0.95) -> int:
    """The fewest samples of which any interval holds the median with probability ≥ `level`
    whatever the distribution: [min, max] of n holds it with 1 − 2^(1−n) (6 at 95%)."""
    return math.ceil(1.0 - math.log2(1.0 - level) - 1e-12)


def median_ci(values: np.ndarray, level: float = 0.95) -> tuple[float, float, float]:
    """(median, low, high): the distribution-free interval of the median from the order
    statistics, [X_(j), X_(n+1−j)] with j the largest rank whose coverage
    1 − 2·P(Bin(n, ½) ≤ j − 1) is at least `level` (for any continuous distribution: 96.9%
    at n = 6, 95.9% at 20). The percentile bootstrap used before fell short: 87.5% at n = 7,
    ~93% at 20. With fewer samples than `min_samples_for_ci(level)` no interval reaches the
    level: low and high are NaN. Callers remove NaN values first."""
    v = np.sort(np.asarray(values, float))
    n = v.size
    if n == 0:
        return (float("nan"),) * 3
    med = float(np.median(v))
    if n < min_samples_for_ci(level):
        return med, float("nan"), float("nan")
    j = rank_for_ci(n, level)
    return med, float(v[j - 1]), float(v[n - j])


@functools.cache
def rank_for_ci(n: int, level: float = 0.95) -> int:
    """The largest j ≥ 1 with 1 − 2·P(Bin(n, ½) ≤ j − 1) ≥ `level` (n ≥ min_samples_for_ci)."""
    from scipy.stats import binom

    j = 1
    while j < n // 2 and 1.0 - 2.0 * binom.cdf(j, n, 0.5) >= level:
        j += 1
    return j


def ci_coverage(n: int, level: float = 0.95) -> float:
    """The exact coverage of `median_ci`'s interval for n samples."""
    from scipy.stats import binom

    return 1.0 - 2.0 * float(binom.cdf(rank_for_ci(n, level) - 1, n, 0.5))


def paired_by_seed(
    errors: Mapping[int, float], baseline: Mapping[int, float]
) -> tuple[np.ndarray, np.ndarray]:
    """The two {seed: final error} maps as arrays over the seeds both flew to a final error
    (a run ended by a fault, or a flight with none, leaves its seed out), in seed order."""
    seeds = sorted(
        s
        for s in errors
        if s in baseline and math.isfinite(errors[s]) and math.isfinite(baseline[s])
    )
    return (
        np.array([errors[s] for s in seeds], float),
        np.array([baseline[s] for s in seeds], float),
    )


def paired_wins(errors: np.ndarray, baseline: np.ndarray) -> tuple[int, int]:
    """(k, n): on how many of n seeds `errors` is lower than `baseline` (same seeds, in
    order); ties count as not better."""
    e, b = np.asarray(errors, float), np.asarray(baseline, float)
    if e.shape != b.shape:
        raise ValueError(f"paired comparison needs the same seeds: {e.shape} vs {b.shape}")
    return int(np.sum(e < b)), int(e.size)


def paired_difference_ci(
    errors: np.ndarray, baseline: np.ndarray, level: float = 0.95
) -> tuple[float, float, float]:
    """The median of the per-seed differences errors − baseline, with its `median_ci`."""
    return median_ci(np.asarray(errors, float) - np.asarray(baseline, float), level)
